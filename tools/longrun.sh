#!/usr/bin/env bash
# Carry a long study (hours to days of computing) from one machine or session to the next.
#
#   tools/longrun.sh save    STUDY_DIR CARRY_DIR   # after the study stopped (SIGTERM or Ctrl-C)
#   WROTE=<commit> tools/longrun.sh save ...       # when another build wrote the checkpoint
#   tools/longrun.sh restore CARRY_DIR STUDY_DIR   # then run the same `granflow study` command
#                                                   # (refused where STUDY_DIR has gone further;
#                                                   # FORCE=1 restores over it)
#
# `save` keeps what a resume and the report need and is small enough to commit: the study's
# identity (study.toml) and, per stage, the checkpoint (zstd), the configuration, the status, the
# changes of its Verlet list made on resuming (neighbor_changes.csv), the
# thermo journal (energy.csv) and the flow guard's journal (flow_state.csv, with every frame's
# kinetic energy, v_x, delta and species centroids y_G, the series the centroid fit needs). The
# recordings (GBs) stay behind: replay can redo the analyses of the frames recorded after the
# last restore only. MANIFEST says which granflow wrote the checkpoint; resume with a build whose
# checkpoint format and engine bits version are the same (it refuses otherwise, by name).
set -euo pipefail
cmd=${1:?save or restore}; src=${2:?from}; dst=${3:?to}
case "$cmd" in
save)
    [ -f "$src/study.toml" ] || { echo "no study.toml in $src" >&2; exit 2; }
    rm -rf "$dst"; mkdir -p "$dst"
    cp "$src/study.toml" "$dst/"
    for st in "$src"/*/[0-9][0-9]-*/; do
        rel=${st#"$src"/}; rel=${rel%/}
        mkdir -p "$dst/$rel/checkpoint"
        [ -f "$st/checkpoint/state.bin" ] && zstd -q -19 -f "$st/checkpoint/state.bin" -o "$dst/$rel/checkpoint/state.bin.zst"
        [ -f "$st/checkpoint/config.toml" ] && cp "$st/checkpoint/config.toml" "$dst/$rel/checkpoint/"
        for f in config.toml status.json flow_state.json neighbor_changes.csv; do
            [ -f "$st/$f" ] && cp "$st/$f" "$dst/$rel/"
        done
        for f in energy.csv flow_state.csv; do
            [ -f "$st/$f" ] && zstd -q -19 -f "$st/$f" -o "$dst/$rel/$f.zst"
        done
        last=$(tail -n 1 "$st/energy.csv" 2>/dev/null | cut -d, -f2 || true)
        echo "$rel: t = ${last:-?}" >> "$dst/MANIFEST"
    done
    {
        echo "saved $(date -u +%FT%TZ) from $src"
        # the build that wrote the checkpoint: WROTE=<commit> when it is not this checkout's
        echo "granflow ${WROTE:-$(git -C "$(dirname "$0")/.." rev-parse --short HEAD 2>/dev/null || echo '?')}"
    } >> "$dst/MANIFEST"
    du -sh "$dst"
    ;;
restore)
    [ -f "$src/study.toml" ] || { echo "no study.toml in $src" >&2; exit 2; }
    # never under a study that a granflow is running (its lock, src/support/dirlock.rs; a build
    # before b0dccb8 takes none)
    if [ -f "$dst/.granflow.lock" ] && command -v flock > /dev/null \
        && ! flock -n "$dst/.granflow.lock" true; then
        echo "$dst is being written by granflow (pid $(cat "$dst/.granflow.lock")): stop it first" >&2
        exit 3
    fi
    # a study directory that has gone further than the carry (the machine kept it, and its runs
    # went on after the save) is not rolled back, unless FORCE=1
    if [ -f "$src/MANIFEST" ] && [ "${FORCE:-0}" != 1 ]; then
        while read -r rel _ _ carried; do
            rel=${rel%:}
            [ -f "$dst/$rel/energy.csv" ] || continue
            # the time of the last whole row (a live journal may end in a partial line)
            here=$(awk -F, 'NF >= 3 && $2 ~ /^[0-9.eE+-]+$/ { t = $2 } END { print t + 0 }' \
                "$dst/$rel/energy.csv")
            if awk -v a="$here" -v b="$carried" 'BEGIN { exit !(a + 0 > b + 0) }'; then
                echo "$dst/$rel has reached t = $here, beyond the carry's t = $carried:" \
                    "continue it as it is (or FORCE=1 to restore over it)" >&2
                exit 3
            fi
        done < <(grep -E '^[^ ]+: t = ' "$src/MANIFEST")
    fi
    mkdir -p "$dst"
    cp "$src/study.toml" "$dst/"
    (cd "$src" && find . -type f ! -name MANIFEST) | while read -r f; do
        f=${f#./}
        mkdir -p "$dst/$(dirname "$f")"
        case "$f" in
        *.zst) zstd -q -d -f "$src/$f" -o "$dst/${f%.zst}" ;;
        *) cp "$src/$f" "$dst/$f" ;;
        esac
    done
    echo "restored into $dst; now run the same granflow study command with --out $dst"
    ;;
*) echo "save or restore" >&2; exit 2 ;;
esac

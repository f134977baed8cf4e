#!/usr/bin/env bash
# Keep long studies safe while they run: every PERIOD seconds, stop each (SIGTERM: it writes its
# checkpoint and closes its recording), save its carry into examples/longruns/NAME with
# tools/longrun.sh, start it again with the same command, and commit only examples/longruns.
#
#   bash tools/longrun_autosave.sh RUNS_FILE [PERIOD_S]       # PERIOD_S: default 3000
#   bash tools/longrun_autosave.sh RUNS_FILE 0                # one save-and-restart, now
#
# RUNS_FILE has one run per line (blank lines, and lines whose first word starts with #, are
# skipped; a # later in a line is not a comment):
#   NAME  BINARY  COMMIT  [cpu=LIST]  granflow-arguments...
# NAME is the carry's name (examples/longruns/NAME); the arguments must hold `--out STUDY_DIR`,
# an absolute path (the save runs in the checkout, the run in BINARY's parent's parent, where it
# was first started: a study's base cache path is relative to it);
# BINARY is a copy of the release binary outside target/ (a rebuild must not replace it under a
# running study); COMMIT is the commit it was built from (the carry's MANIFEST names it). For
# example:
#   EV2-full  /work/longruns/bin/granflow-1b9b197  1b9b197  study EV2 --box 10 --only dynamics --sample-every 5000 --threads 1 --out /work/longruns/study-EV2-full --quiet
# The runs start at nice 19 (tools/lowprio.sh, which must lie beside this script), each with
# its log in the binary's parent directory (NAME.log).
# `cpu=LIST` (taskset's list, e.g. `cpu=0` or `cpu=1`) pins a run to those cores: three runs on
# two cores then share as chosen (the longest alone on one core) instead of a third each.
# Stop this script (kill it) before stopping the runs for the last save of a session.
set -euo pipefail
runs=${1:?RUNS_FILE}; period=${2:-3000}
# the checkout whose examples/longruns receives the carries (run a copy of this script from
# elsewhere, so that editing the checkout does not change it under bash, with GRANFLOW_REPO set)
repo=${GRANFLOW_REPO:-$(cd "$(dirname "$0")/.." && pwd)}
# the runs start through lowprio.sh beside this script (nice 19 in an autogroup of their own at
# nice 19: plain nice does not yield the cores to another session's builds)
lowprio=$(cd "$(dirname "$0")" && pwd)/lowprio.sh
[ -f "$lowprio" ] || { echo "autosave: no $lowprio (copy it beside this script)" >&2; exit 2; }

# the processes whose command line writes into `dir` (none: empty); usually one study, but a
# child of it between fork and exec carries the same line, so each is stopped and waited for
pids_of() { pgrep -f -- "--out $1( |\$)" || true; }

# whether process `pid` still runs (an ended one whose parent has not reaped it yet, a zombie,
# does not)
alive() { kill -0 "$1" 2>/dev/null && ! grep -qE '^[0-9]+ \(.*\) Z' "/proc/$1/stat" 2>/dev/null; }

cycle() {
    while read -r name bin commit args; do
        [ -z "$name" ] || [ "${name:0:1}" = "#" ] && continue
        pin=()
        if [[ $args =~ ^cpu=([0-9,:-]+)[[:space:]]+(.*)$ ]]; then
            pin=(taskset -c "${BASH_REMATCH[1]}")
            args=${BASH_REMATCH[2]}
            # a list this machine cannot pin to would leave the run stopped: leave it running
            if ! "${pin[@]}" true 2>/dev/null; then
                echo "autosave: $name: taskset -c ${BASH_REMATCH[1]} fails here; left alone" >&2
                continue
            fi
        fi
        out=$(sed -nE 's/.*--out ([^ ]+).*/\1/p' <<< "$args")
        if [ -z "$out" ]; then
            echo "autosave: $name has no --out STUDY_DIR; left alone" >&2
            continue
        fi
        for pid in $(pids_of "$out"); do
            kill -TERM "$pid" 2>/dev/null || true # it may have ended since pgrep
            while alive "$pid"; do sleep 1; done
        done
        # into a new folder first: a save that fails (no zstd, a full disk) leaves the carry
        # as it was, and nothing of it is committed
        if (cd "$repo" && WROTE=$commit bash tools/longrun.sh save "$out" "examples/longruns/.$name.new" \
            && rm -rf "examples/longruns/$name" && mv "examples/longruns/.$name.new" "examples/longruns/$name"); then
            :
        else
            rm -rf "$repo/examples/longruns/.$name.new"
            echo "autosave: the save of $name failed; its carry is left as it was, the run restarted" >&2
        fi
        log="$(dirname "$(dirname "$bin")")/$name.log"
        # shellcheck disable=SC2086  # the arguments are meant to split
        (cd "$(dirname "$(dirname "$bin")")" && exec nohup bash "$lowprio" ${pin[@]+"${pin[@]}"} "$bin" $args >> "$log" 2>&1 < /dev/null) &
    done < "$runs"
    (cd "$repo" && git add examples/longruns \
        && git commit -q -m "longruns: autosave $(date -u +%H:%M) UTC" -- examples/longruns) || true
    echo "autosave $(date -u +%FT%TZ)"
}

if [ "$period" = 0 ]; then
    cycle
    exit 0
fi
while true; do
    sleep "$period"
    cycle
done

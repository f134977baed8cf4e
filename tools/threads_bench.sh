#!/usr/bin/env bash
# Threads that never cost (issue 15 item 4), in one sitting. Two parts, one CSV row per bench:
#  quiet: the flowing states of the default chute in boxes of L x L (L = 5, 7, 10, 14, 20, 28: 200 to
#         6 272 spheres, made once by `granflow run` into WORK/run-L*), each timed on one thread,
#         on two threads with every step on both (`--whole-pool`) and on two threads as users get
#         them (the block chooser): where a second thread pays; the same for the spheres and
#         dumbbells decks (what the chooser's probes cost where the pool is faster);
#  busy:  one core held by a spinning shell loop; the spheres and dumbbells decks and the
#         L = 10 state (the default run's size) on 1, 2 and 3 threads (the chooser).
# Every bench prints the steps its contact pass ran on one block and on the pool.
# Usage: bash tools/threads_bench.sh [STEPS] [REPEATS] [WORK]   (needs a release build; GF=BIN)
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS=${1:-3000}
REPS=${2:-3}
WORK=$(realpath -m "${3:-runs/threads-bench}")
GF=$(realpath "${GF:-target/release/granflow}")
mkdir -p "$WORK"
for L in 5 7 10 14 20 28; do
  [ -f "$WORK/run-L$L/checkpoint/state.bin" ] && continue
  n=$(( 800 * L * L / 100 ))
  [ -f "$WORK/default/config.toml" ] || "$GF" run --threads 1 --out "$WORK/default" --quiet >/dev/null 2>&1
  sed -e "s/^lx = .*/lx = $L.0/" -e "s/^lz = .*/lz = $L.0/" -e "s/^count = .*/count = $n/" \
      -e "s#^base_cache = .*#base_cache = \"$WORK/cache\"#" -e "s/^duration = .*/duration = 4.0/" \
      "$WORK/default/config.toml" > "$WORK/L$L.toml"
  rm -rf "$WORK/run-L$L"
  "$GF" run --config "$WORK/L$L.toml" --threads 1 --out "$WORK/run-L$L" --quiet >/dev/null 2>&1
done
row() { # part, label, threads, json
  python3 -c "import json,sys; d=json.loads(sys.argv[4]); print('%s,%s,%s,%d,%d,%.3f,%.0f,%d,%d' % (sys.argv[1], sys.argv[2], sys.argv[3], d['bodies'], d['steps'], d['wall_s'], d['body_steps_per_s'], d['steps_on_one_block'], d['steps_on_pool']))" "$@"
}
bench() { (cd "$WORK" && "$GF" bench --steps "$STEPS" --warmup 200 "$@" 2>/dev/null | tail -1); }
echo "part,system,threads,bodies,steps,wall_s,body_steps_per_s,steps_on_one_block,steps_on_pool"
for rep in $(seq 1 "$REPS"); do
  for sys in L5 L7 L10 L14 L20 L28 spheres dumbbells; do
    case $sys in L*) src=(--from "$WORK/run-$sys");; *) src=(--deck "$sys");; esac
    row quiet "$sys" 1 "$(bench "${src[@]}" --threads 1)"
    row quiet "$sys" 2-whole-pool "$(bench "${src[@]}" --threads 2 --whole-pool)"
    row quiet "$sys" 2 "$(bench "${src[@]}" --threads 2)"
  done
done
(while :; do :; done) &
BUSY=$!
trap 'kill $BUSY 2>/dev/null' EXIT
for rep in $(seq 1 "$REPS"); do
  for t in 1 2 3; do
    row busy L10 "$t" "$(bench --from "$WORK/run-L10" --threads "$t")"
    row busy spheres "$t" "$(bench --deck spheres --threads "$t")"
    row busy dumbbells "$t" "$(bench --deck dumbbells --threads "$t")"
  done
done

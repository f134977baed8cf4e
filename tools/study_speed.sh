#!/usr/bin/env bash
# The study's own speed (issue 15 item 5): the state of a running stage (its checkpoint) timed as
# it is (the 10 x 10 box) and tiled 2 x 2 (the paper's 20 x 20 box), on 1 and 2 threads, for
# STEPS steps after 1000 untimed ones. One CSV row per bench. The whole case's wall time follows
# from its stages' durations (src/study/protocol.rs) at these rates.
# Usage: bash tools/study_speed.sh STEPS LABEL=RUN_DIR...   (GF=BIN, default the release build)
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS=$1; shift
GF=$(realpath "${GF:-target/release/granflow}")
TMP=$(mktemp -d)
echo "case,tile,threads,bodies,steps,wall_s,body_steps_per_s,steps_on_pool"
for arg in "$@"; do
  label=${arg%%=*}; dir=${arg#*=}
  for tile in 1 2; do
    for t in 1 2; do
      [ "$tile" = 2 ] && [ "$t" = 1 ] && continue
      line=$(cd "$TMP" && "$GF" bench --from "$dir" --tile "$tile" --threads "$t" --steps "$STEPS" --warmup 1000 2>/dev/null | tail -1)
      python3 -c "import json,sys; d=json.loads(sys.argv[1]); print('$label,$tile,$t,%d,%d,%.2f,%.0f,%d' % (d['bodies'], d['steps'], d['wall_s'], d['body_steps_per_s'], d['steps_on_pool']))" "$line"
    done
  done
done
rm -rf "$TMP"

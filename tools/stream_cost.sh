#!/usr/bin/env bash
# What the stream costs (issue 14 item 6): `granflow bench` of a deck on one thread, plain, with
# --record (a frame every 100 steps, the recorder and the five analyses) and with
# --record --live (no client), interleaved, REPEATS times each, in one sitting. Prints one CSV row
# per bench, with the bench's own phase times and the solver thread's time off its core, then
# the medians and the medians of the ratios to the plain bench of the same repeat. Run it alone on the machine.
# Usage: bash tools/stream_cost.sh [BIN] [DECK] [STEPS] [REPEATS]
set -euo pipefail
BIN=$(realpath "${1:-target/release/granflow}")
DECK=${2:-spheres}
STEPS=${3:-10000}
REPS=${4:-4}
TMP=$(mktemp -d)
cd "$TMP"
# the first bench in a fresh directory writes the built-in states once; not timed
"$BIN" bench --deck "$DECK" --steps 1 --warmup 0 --threads 1 > /dev/null 2>&1
row() {
  python3 - "$1" "$2" "$3" <<'EOF'
import json, sys
kind, rep, line = sys.argv[1], sys.argv[2], sys.argv[3]
d = json.loads(line)
off = d["wall_s"] - d["finish_s"] - d["solver_cpu_s"]
print("%s,%s,%.4f,%.0f,%.0f,%.4f,%.4f,%.4f,%.4f,%.4f,%d" % (
    kind, rep, d["wall_s"], d["body_steps_per_s"], d["steady_body_steps_per_s"],
    d["contacts_s"], d["output_s"], d["finish_s"], d["publish_wait_s"], off,
    d["solver_preemptions"]))
EOF
}
echo "kind,rep,wall_s,body_steps_per_s,steady_body_steps_per_s,contacts_s,output_s,finish_s,publish_wait_s,off_core_s,preemptions" | tee rows.csv
for rep in $(seq 1 "$REPS"); do
  for kind in plain record live; do
    rm -rf out
    case $kind in
      plain) args=() ;;
      record) args=(--record out) ;;
      live) args=(--record out --live 127.0.0.1:0) ;;
    esac
    line=$("$BIN" bench --deck "$DECK" --threads 1 --steps "$STEPS" "${args[@]}" 2>/dev/null | tail -1)
    row "$kind" "$rep" "$line" | tee -a rows.csv
  done
done
python3 - <<'EOF'
import csv, statistics
rows = list(csv.DictReader(open("rows.csv")))
med = {}
for kind in ("plain", "record", "live"):
    v = [float(r["body_steps_per_s"]) for r in rows if r["kind"] == kind]
    med[kind] = statistics.median(v)
rate = {(r["kind"], r["rep"]): float(r["body_steps_per_s"]) for r in rows}
reps = sorted({r["rep"] for r in rows})
for kind in ("plain", "record", "live"):
    paired = statistics.median(rate[(kind, k)] / rate[("plain", k)] for k in reps)
    print("median %-6s %.2f M body-steps/s (%+.1f %% against plain; median of the %d paired ratios %+.1f %%)" % (
        kind, med[kind] / 1e6, 100 * (med[kind] / med["plain"] - 1), len(reps), 100 * (paired - 1)))
EOF
rm -rf "$TMP"

#!/usr/bin/env bash
# Same bits, same speed: prints the md5 of a three-species run's final checkpoint state, the md5
# of the default run's messages (all but the header), and callgrind instruction counts of the
# two bench decks, in all and per step. Run it with two builds and compare (issue 13 item 8); build
# both with the same profile (the counts depend on how code is placed in codegen units).
#   bash tools/bits/check.sh path/to/granflow OUTDIR
set -euo pipefail
bin=$(realpath "$1"); out=$2
here=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$out"; out=$(realpath "$out")
cd "$out"
rm -rf three default cache runs
# a relative cache path, so that the configuration inside the checkpoint is the same in any OUTDIR
sed 's|^\[chute\]|[chute]\nbase_cache = "cache"|' "$here/three_species.toml" > three.toml
"$bin" run --config three.toml --threads 1 --out three --quiet > three.log 2>&1
"$bin" run --threads 1 --out default --quiet > default.log 2>&1
echo "three-species checkpoint: $(md5sum < three/checkpoint/state.bin | cut -c1-32)"
echo "default run frames:       $(python3 "$here/frames_md5.py" default/trajectory.mcap)"
# instructions per step: 300 steps minus the start-up and 1 step, over 299. The first bench in a
# fresh directory also decodes the built-in LAMMPS data into runs/cache/bench-data (75 M
# instructions, measured), so one uncounted bench writes them before any count.
"$bin" bench --deck spheres --steps 1 --warmup 0 --threads 1 > /dev/null 2>&1
count() { valgrind --tool=callgrind --callgrind-out-file=cg.out "$bin" bench --deck "$1" \
    --steps "$2" --warmup 0 --threads 1 > /dev/null 2> cg.log
  grep -o 'Collected : [0-9]*' cg.log | cut -d' ' -f3; }
for deck in spheres dumbbells; do
  n300=$(count $deck 300); n1=$(count $deck 1)
  echo "callgrind $deck: $n300 instructions for 300 steps, $n1 for 1; $(( (n300 - n1) / 299 )) per step"
done

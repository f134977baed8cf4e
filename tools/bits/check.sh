#!/usr/bin/env bash
# Same bits, same speed: prints the md5 of a three-species run's final checkpoint state, the md5
# of the default run's messages (all but the header), and callgrind instruction counts of the
# two bench decks. Run it with two builds and compare (issue 13 item 8).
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
for deck in spheres dumbbells; do
  valgrind --tool=callgrind --callgrind-out-file=cg.$deck.out "$bin" bench --deck $deck \
    --steps 300 --warmup 0 --threads 1 > /dev/null 2> cg.$deck.log
  echo "callgrind $deck (300 steps): $(grep -o 'Collected : [0-9]*' cg.$deck.log | cut -d' ' -f3) instructions"
done

#!/usr/bin/env bash
# Cost against system size (issue 15 item 3), in one sitting: the bench decks repeated K x K along
# x and z, granflow (`bench --tile K`, one thread) for K = 1, 2, 4, 8 and LAMMPS (in.bench with
# `replicate K 1 K`, one rank) for K = 1, 2, 4. Each bench runs about the same number of
# body-steps (STEPS at K = 1, STEPS / K^2 steps at K, at least 50). Prints one CSV row per bench:
# body-steps/s, memory per sphere (granflow: the process's peak RSS; LAMMPS: its "Per MPI rank
# memory allocation", which counts its own arrays only) and, for granflow, the time of one
# neighbour build. Needs `apt-get install -y lammps zstd` and a release build.
# Usage: bash tools/tile_bench.sh [STEPS] [REPEATS] [DECKS]
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS=${1:-4000}
REPS=${2:-3}
DECKS=${3:-"spheres dumbbells"}
GF=$(realpath "${GF:-target/release/granflow}")
ROOT=$(pwd)
TMP=$(mktemp -d)
DATA="$TMP/data"
mkdir -p "$DATA"
for f in tools/lammps/data/*.data.zst; do zstd -q -d -o "$DATA/$(basename "$f" .zst)" "$f"; done
printf "engine,deck,tile,rep,spheres,steps,wall_s,body_steps_per_s,bytes_per_sphere,neighbor_s_per_build\n"
for rep in $(seq 1 "$REPS"); do
  for deck in $DECKS; do
    for k in 1 2 4 8; do
      n=$(( STEPS / (k * k) )); [ "$n" -lt 50 ] && n=50
      line=$(cd "$TMP" && "$GF" bench --deck "$deck" --threads 1 --tile "$k" --steps "$n" --warmup 50 --data "$DATA" 2>/dev/null | tail -1)
      python3 -c "import json,sys; d=json.loads(sys.argv[1]); print('granflow,%s,%d,$rep,%d,%d,%.3f,%.0f,%.0f,%s' % (d['deck'], d['tile'], d['all_spheres'], d['steps'], d['wall_s'], d['body_steps_per_s'], d['bytes_per_sphere'], d['neighbor_s_per_build']))" "$line"
      [ "$k" -gt 4 ] && continue
      (cd "$ROOT" && lmp -in tools/lammps/in.bench -var shape "$deck" -var data "$DATA/${deck}_poured.data" \
        -var nrun "$n" -var tile "$k" -log "$TMP/lmp.log" -screen none)
      loop=$(grep -m1 "^Loop time" "$TMP/lmp.log" | awk '{print $4}')
      atoms=$(grep -m1 "^Loop time" "$TMP/lmp.log" | awk '{print $(NF-1)}')
      mem=$(grep -m1 "Per MPI rank memory" "$TMP/lmp.log" | awk '{print $(NF-1)}')
      nb=$([ "$deck" = spheres ] && echo 11760 || echo 5880)
      python3 -c "print('lammps,$deck,$k,$rep,$atoms,$n,%.3f,%.0f,%.0f,' % ($loop, $nb*$k*$k*$n/$loop, $mem*2**20/$atoms))"
    done
  done
done
rm -rf "$TMP"

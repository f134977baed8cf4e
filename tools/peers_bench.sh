#!/usr/bin/env bash
# Side-by-side throughput of granflow and LAMMPS on the same states, in one sitting.
# Needs: `apt-get install -y lammps zstd` (OpenMPI comes with LAMMPS) and a release build of
# granflow. The states are the repository's tools/lammps/data/*.data.zst, the LAMMPS deck is
# tools/lammps/in.bench. Run it alone on the machine.
# Usage: bash tools/peers_bench.sh [STEPS] [REPEATS]
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS=${1:-5000}
REPS=${2:-3}
GF=$(realpath "${GF:-target/release/granflow}")
MPI="mpirun --allow-run-as-root --bind-to core"
TMP=$(mktemp -d)
DATA="$TMP/data"
mkdir -p "$DATA"
for f in tools/lammps/data/*.data.zst; do zstd -q -d -o "$DATA/$(basename "$f" .zst)" "$f"; done
printf "engine,deck,procs,rep,steps,wall_s,body_steps_per_s\n"
for rep in $(seq 1 "$REPS"); do
  for np in 1 2; do
    for deck in spheres dumbbells; do
      # LAMMPS: granflow's deck, started from the timed state, STEPS steps ("Loop time"), with
      # its deck's skin 0.2 and with granflow's default 0.1 (engine "lammps-skin0.1")
      for skin in 0.2 0.1; do
        $MPI -np "$np" lmp -in tools/lammps/in.bench -var shape "$deck" -var data "$DATA/${deck}_poured.data" \
          -var nrun "$STEPS" -var skin "$skin" -log "$TMP/lmp.log" -screen none
        loop=$(grep -m1 "^Loop time" "$TMP/lmp.log" | awk '{print $4}')
        nb=$([ "$deck" = spheres ] && echo 11760 || echo 5880)
        eng=$([ "$skin" = 0.2 ] && echo lammps || echo lammps-skin0.1)
        python3 -c "print('$eng,$deck,$np,$rep,$STEPS,%.3f,%.0f' % ($loop, $nb*$STEPS/$loop))"
      done
      # granflow: the same state, the same contact parameters, STEPS steps after 200 warm-up steps,
      # its own list (skin 0.1, the flow rule: `neighbor`'s defaults)
      line=$($GF bench --deck "$deck" --threads "$np" --steps "$STEPS" --warmup 200 --data "$DATA" 2>/dev/null | tail -1)
      python3 -c "import json,sys; d=json.loads(sys.argv[1]); print('granflow,%s,%d,$rep,%d,%.3f,%.0f' % (d['deck'], d['threads'], d['steps'], d['wall_s'], d['body_steps_per_s']))" "$line"
    done
  done
done
rm -rf "$TMP"

#!/bin/bash
# One job of a granflow sweep per Slurm array task:
#   n=$(granflow sweep FILE.toml --print | wc -l)
#   sbatch --array=1-$n tools/slurm_sweep.sh FILE.toml [SWEEP_DIR]
# Task k runs line k of `granflow sweep FILE --print` (line numbers are job numbers; a complete
# job's line is `true`, a started one resumes). Resubmit the same array to finish interrupted jobs.
#SBATCH --job-name=granflow-sweep
#SBATCH --cpus-per-task=1
#SBATCH --time=24:00:00
#SBATCH --output=slurm-%A_%a.out
set -euo pipefail
file=${1:?usage: slurm_sweep.sh FILE.toml [SWEEP_DIR]}
granflow=${GRANFLOW:-granflow}
args=("$file" --print --threads-per-run "${SLURM_CPUS_PER_TASK:-1}")
if [ -n "${2:-}" ]; then args+=(--out "$2"); fi
line=$("$granflow" sweep "${args[@]}" | sed -n "${SLURM_ARRAY_TASK_ID:?not in a Slurm array}p")
if [ -z "$line" ]; then
  echo "no job $SLURM_ARRAY_TASK_ID in $file" >&2
  exit 1
fi
echo "$line"
eval "$line"

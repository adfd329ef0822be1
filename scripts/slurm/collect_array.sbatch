#!/usr/bin/env bash
# A Slurm job array that collects one run's cells into ONE store on a shared filesystem: each
# array task runs a slice of the cells (cell j goes to task j mod N), and rerunning a task (or the
# whole array after a failure) runs only the cells it still lacks.
#
#   RUN=/shared/runs/r1 sbatch --array=0-15 scripts/slurm/collect_array.sbatch
#   sbatch --dependency=afterok:<array job id> --export=RUN=/shared/runs/r1 scripts/slurm/gather.sbatch
#
# Without Slurm the same commands run in a shell loop (tests/collect/run_slices_06.sh does this):
#   for i in 0 1 2 3; do build/examples/06_arena_collect --out "$RUN" --slice "$i/4"; done
#SBATCH --job-name=failbank-collect
#SBATCH --cpus-per-task=1
#SBATCH --time=02:00:00
#SBATCH --output=%x-%A_%a.out
set -euo pipefail
: "${RUN:?set RUN to the run folder on the shared filesystem}"
BUILD=${BUILD:-build}
exec "$BUILD/examples/06_arena_collect" --out "$RUN" --threads 1 --offsets "${OFFSETS:-50}" \
     --slice "${SLURM_ARRAY_TASK_ID}/${SLURM_ARRAY_TASK_COUNT}"

#!/usr/bin/env bash
# The final step after collect_array.sbatch: check that every cell has a passing result (exit 1
# naming the missing ones otherwise), then Stage 2-3 on the one store: derive, admit, merge.
#SBATCH --job-name=failbank-gather
#SBATCH --cpus-per-task=2
#SBATCH --time=00:30:00
#SBATCH --output=%x-%j.out
set -euo pipefail
: "${RUN:?set RUN to the run folder on the shared filesystem}"
BUILD=${BUILD:-build}
"$BUILD/examples/06_arena_collect" --out "$RUN" --offsets "${OFFSETS:-50}" --gather
"$BUILD/tools/failbank" derive "$RUN/store" --out "$RUN/derived"
"$BUILD/tools/failbank" admit "$RUN/derived" "$RUN/admitted" --fold offset_0
"$BUILD/tools/failbank" merge --out "$RUN/bank" --round "r1=$RUN/admitted"
"$BUILD/tools/failbank" inspect "$RUN/bank"

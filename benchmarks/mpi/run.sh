#!/usr/bin/env bash
# The MPI runner's scaling on this machine: medians of REPS runs of mpi_scaling at 1 and 2 ranks.
#   bash benchmarks/mpi/run.sh BUILD_DIR [REPS]
set -euo pipefail
build=$1; reps=${2:-3}
bin="$(realpath "$build")/benchmarks/mpi/mpi_scaling"
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), load $(cut -d' ' -f1-3 /proc/loadavg)"
median() { sort -g | awk '{a[NR]=$1} END {print (NR%2 ? a[(NR+1)/2] : (a[NR/2]+a[NR/2+1])/2)}'; }
for mode in "arena 100" "trivial 20000"; do
  set -- $mode
  for np in 1 2; do
    vals=()
    for r in $(seq "$reps"); do
      store=$(mktemp -d)
      line=$(mpirun --bind-to none -np "$np" "$bin" "$1" "$2" "$store")
      rm -rf "$store"
      vals+=("$(sed -E 's/.*cells_per_s=([0-9.]+).*/\1/' <<< "$line")")
    done
    m=$(printf '%s\n' "${vals[@]}" | median)
    echo "$1 cells=$2 ranks=$np cells_per_s median=$m (runs: ${vals[*]})"
  done
done

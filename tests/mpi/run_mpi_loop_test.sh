#!/usr/bin/env bash
# ctest examples.14_mpi_loop: MPIEXEC LOOP_PROGRAM MPI_COLLECT WORKDIR. Two rounds (round 2 collects
# with round 1's adapter, loaded by every rank) and the evaluation, at 1 process and at 2 and 4
# ranks: banks, adapters and evaluation tables must be identical.
set -uo pipefail
mpiexec=$1; prog=$2; drv=$3; work=$4
rm -rf "$work"; mkdir -p "$work"
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_rmaps_base_oversubscribe=1
mpirun=("$mpiexec" --oversubscribe --bind-to none)
fail() { echo "FAIL: $*"; exit 1; }
args=(--rounds 2 --offsets 6 --eval-offsets 3 --base "$work/base")
"$prog" --serial --out "$work/serial" "${args[@]}" || fail "the single-process run"
for n in 2 4; do
  "${mpirun[@]}" -np "$n" "$prog" --out "$work/np$n" "${args[@]}" || fail "mpirun -np $n"
  "$drv" compare-loop "$work/serial" "$work/np$n" --rounds 2 || fail "np$n differs from the single-process run"
done
echo "== the same command again resumes: nothing runs twice"
"${mpirun[@]}" -np 2 "$prog" --out "$work/np2" "${args[@]}" > "$work/rerun.log" || fail "the rerun"
grep -q "collect \.\.\." "$work/rerun.log" && fail "the rerun collected again"
"$drv" compare-loop "$work/serial" "$work/np2" --rounds 2 || fail "after the rerun"
echo "examples.14_mpi_loop: all checks passed"

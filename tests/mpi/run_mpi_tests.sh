#!/usr/bin/env bash
# ctest mpi.runner: MPIEXEC DRIVER WORKDIR. Every check prints what it compares; any failure exits 1.
set -uo pipefail
mpiexec=$1; drv=$2; work=$3
rm -rf "$work"; mkdir -p "$work"
# Root in CI containers, 2 cores here: let Open MPI run as root and put 4 ranks on 2 cores.
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_rmaps_base_oversubscribe=1
mpirun=("$mpiexec" --oversubscribe --bind-to none)
fail() { echo "FAIL: $*"; exit 1; }

echo "== single-process reference"
"$drv" collect --serial --out "$work/serial" || fail "serial collection"
for n in 1 2 4; do
  echo "== mpirun -np $n"
  "${mpirun[@]}" -np "$n" "$drv" collect --out "$work/np$n" || fail "mpirun -np $n"
  "$drv" compare "$work/serial" "$work/np$n" || fail "np$n differs from the single-process run"
  "$drv" check "$work/np$n" || fail "np$n check"
done

echo "== rank 1 killed halfway through its 2nd cell, then the same command again"
"${mpirun[@]}" -np 2 "$drv" collect --out "$work/kill" --kill-rank 1 --kill-cell 1 && fail "the killed run exited 0"
done_before=$(find "$work/kill/cells" -name result.json 2>/dev/null | wc -l)
echo "   after the kill: $done_before of 12 cells have a result"
[ "$done_before" -lt 12 ] || fail "the kill happened after every cell was done"
"${mpirun[@]}" -np 2 "$drv" collect --out "$work/kill" || fail "the rerun after the kill"
"$drv" check "$work/kill" || fail "after the rerun: lost or duplicated cells"
"$drv" compare "$work/serial" "$work/kill" || fail "the resumed run differs from the single-process run"

echo "== a cell committed but its result file never written (killed in between): the rerun adopts it"
first=$(ls "$work/np2/cells" | head -1)
rm "$work/np2/cells/$first/result.json"
"${mpirun[@]}" -np 2 "$drv" collect --out "$work/np2" || fail "the rerun with a missing result"
"$drv" check "$work/np2" || fail "the orphaned episode was collected again (duplicate) or lost"
"$drv" compare "$work/serial" "$work/np2" || fail "after adoption"

echo "== Slurm-style slices 0/3, 1/3, 2/3 (no MPI), one of them run twice"
for i in 0 1 2; do "$drv" collect --slice "$i/3" --out "$work/slices" || fail "slice $i/3"; done
"$drv" collect --slice 1/3 --out "$work/slices" || fail "slice 1/3 rerun"
"$drv" check "$work/slices" || fail "slices check"
"$drv" compare "$work/serial" "$work/slices" || fail "slices differ from the single-process run"
echo "mpi.runner: all checks passed"

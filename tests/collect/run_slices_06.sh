#!/usr/bin/env bash
# ctest examples.06_arena_collect.slices: PROGRAM WORKDIR. The Slurm recipe's commands without
# Slurm: two slices into one store, --gather refuses while a slice is missing, then reports all.
set -uo pipefail
prog=$1; work=$2
rm -rf "$work"
fail() { echo "FAIL: $*"; exit 1; }
"$prog" --out "$work" --offsets 2 --no-durable --slice 0/2 || fail "slice 0/2"
"$prog" --out "$work" --offsets 2 --no-durable --gather && fail "--gather passed with slice 1/2 missing"
"$prog" --out "$work" --offsets 2 --no-durable --slice 1/2 || fail "slice 1/2"
"$prog" --out "$work" --offsets 2 --no-durable --slice 1/2 || fail "slice 1/2 rerun (resume)"
n=$(find "$work/store/episodes" -name COMPLETE | wc -l)
[ "$n" -eq 10 ] || fail "$n committed episodes for 10 cells"
"$prog" --out "$work" --offsets 2 --gather || fail "--gather after both slices"
"$prog" --out "$work" --offsets 2 --slice 2/2 && fail "slice 2/2 accepted"
echo "slices: ok (10 cells, 10 episodes, the rerun ran nothing)"

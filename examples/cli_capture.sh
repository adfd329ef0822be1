#!/usr/bin/env bash
# Captures what every built example prints for --help (and each subcommand's --help) and for
# command lines CLI11 refuses (a value out of range, not a member, a missing required option, an
# unknown flag, a wrong count, excluded options), with the exit code of each: stdout, stderr and
# the code into OUT/<example>.<case>. Two trees' captures must be identical when only the way the
# examples reach CLI11 changed (examples/cli.hpp):
#   bash examples/cli_capture.sh build-old/examples /tmp/cli-old
#   bash examples/cli_capture.sh build-new/examples /tmp/cli-new
#   diff -r /tmp/cli-old /tmp/cli-new && echo identical
# Every case fails while parsing, before the example does any work (a 20 s timeout guards that).
set -u
bin_dir=$(cd "$1" && pwd)
out=$2
mkdir -p "$out"
n=0
run() {  # run NAME CASE ARGS...: the binary is called as ./NAME from its directory (CLI11 prints argv[0])
  local name=$1 case=$2
  shift 2
  [[ -x "$bin_dir/$name" ]] || return 0
  (cd "$bin_dir" && timeout 20 "./$name" "$@" >"$out/$name.$case.out" 2>"$out/$name.$case.err"
   echo $? >"$out/$name.$case.rc")
  n=$((n + 1))
}
for exe in "$bin_dir"/[0-9][0-9]_*; do
  [[ -x "$exe" && -f "$exe" ]] || continue
  name=$(basename "$exe")
  run "$name" help --help
  run "$name" unknown --no-such-flag
done
run 00_demo threads0 --threads 0
run 00_demo notanumber --rounds x
run 05_arena_expert level9 --level 9
run 06_arena_collect norequired --offsets 3
run 06_arena_collect offsets0 --out /nonexistent/x --offsets 0
run 06_arena_collect execute --out /nonexistent/x --execute bogus
run 06_arena_collect excludes --out /nonexistent/x --gather --slice 1/2
run 07_arena_base_policy levels --out /nonexistent/x --demo-levels 9
run 07_arena_base_policy physics --out /nonexistent/x --physics bogus
run 08_bank_ablations variants --variants bogus
run 08_bank_ablations anchor --anchor-quiet-weight -1
run 10_rounds quiet --quiet-weight -1
run 11_point_mass offsets1 --offsets 1
run 12_joint_space_shield dt0 --dt 0
run 13_fcl_joint_space_links limits2 --limits 1 2
run 14_mpi_loop rounds0 --rounds 0
run 15_arena_study pointmass --point-mass bogus
run 16_openpi_arena nosub
run 16_openpi_arena badsub bogus
run 16_openpi_arena collect.help collect --help
run 16_openpi_arena eval.help eval --help
run 16_openpi_arena init-policy.help init-policy --help
run 16_openpi_arena collect.port0 collect --out /nonexistent/x --port 0
run 16_openpi_arena collect.tasks collect --out /nonexistent/x --tasks 9
run 16_openpi_arena eval.levels eval --out /nonexistent/x --levels 5
run 16_openpi_arena init-policy.required init-policy --out /nonexistent/x
run 17_point_mass_study threads0 --threads 0
echo "cli_capture: $n cases from $bin_dir into $out"

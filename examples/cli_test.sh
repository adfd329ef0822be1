#!/usr/bin/env bash
# ctest examples.cli: the examples' command line (examples/cli.hpp) still does what CLI11 did when
# each example included it: a refused value names its option, prints CLI11's text on stderr and
# exits non-zero before any work; --help (exit 0) shows the captured defaults, REQUIRED and
# Excludes. Usage: cli_test.sh <11_point_mass> <06_arena_collect>
set -u
point_mass=$1 collect=$2
fail=0
expect() {  # expect WHAT WANT_RC ACTUAL_RC TEXT NEEDLE
  local what=$1 want=$2 rc=$3 text=$4 needle=$5
  if [[ $rc -ne $want ]]; then echo "FAIL $what: exit code $rc, want $want"; fail=1; fi
  if [[ $text != *"$needle"* ]]; then echo "FAIL $what: no '$needle' in: $text"; fail=1; fi
}
# Out of CLI::Range: ValidationError, CLI11's code 105.
err=$(timeout 30 "$point_mass" --offsets 1 2>&1 >/dev/null); rc=$?
expect "11_point_mass --offsets 1" 105 $rc "$err" "--offsets: Value 1 not in range 2 to 100000"
# A conversion CLI11 refuses (not a number).
err=$(timeout 30 "$point_mass" --offsets two 2>&1 >/dev/null); rc=$?
expect "11_point_mass --offsets two" 105 $rc "$err" "--offsets"
# ->required(): RequiredError, 106.
err=$(timeout 30 "$collect" --offsets 3 2>&1 >/dev/null); rc=$?
expect "06_arena_collect without --out" 106 $rc "$err" "--out is required"
# ->excludes(): ExcludesError, 108.
err=$(timeout 30 "$collect" --out /nonexistent/cli_test --gather --slice 1/2 2>&1 >/dev/null); rc=$?
expect "06_arena_collect --gather --slice" 108 $rc "$err" "--slice excludes --gather"
# IsMember.
err=$(timeout 30 "$collect" --out /nonexistent/cli_test --execute bogus 2>&1 >/dev/null); rc=$?
expect "06_arena_collect --execute bogus" 105 $rc "$err" "bogus not in {nominal,observe_only,teacher,stacked}"
# --help: exit 0, option_defaults()->always_capture_default() and the validators' descriptions.
help=$(timeout 30 "$collect" --help 2>&1); rc=$?
expect "06_arena_collect --help" 0 $rc "$help" "--offsets INT:INT in [1 - 50]=10"
expect "06_arena_collect --help" 0 $rc "$help" "--threads INT:POSITIVE=2"
expect "06_arena_collect --help" 0 $rc "$help" "--out TEXT REQUIRED"
expect "06_arena_collect --help" 0 $rc "$help" "--gather Excludes: --slice"
[[ $fail -eq 0 ]] && echo "cli_test: every case as CLI11 gives it"
exit $fail

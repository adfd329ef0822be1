#!/usr/bin/env bash
# Build the libFuzzer targets (tests/fuzz, clang + ASan + UBSan) and run each for SECONDS
# (default 60) from the committed seed corpus. Fails on any crash, sanitizer report, escaped
# non-failbank exception or broken contract; the failing input is left in
# build-fuzz/artifacts/<target>/ (reproduce: build-fuzz/fuzz_<target> <file>).
# Prints "fuzz: <target> <executions> execs in <s> s" per target. Skips (exit 0) without clang.
#   scripts/fuzz.sh [SECONDS] [target ...]     targets: raw_step derived_record episode_files
#                                              safetensors policy_metadata (default: all)
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-60}
shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(raw_step derived_record episode_files safetensors policy_metadata)
CXX_FUZZ=${CXX_FUZZ:-clang++}
if ! command -v "$CXX_FUZZ" >/dev/null 2>&1; then
  echo "fuzz: $CXX_FUZZ not found, fuzz targets skipped (install clang and libclang-rt-14-dev)"
  exit 0
fi
launcher=()
command -v ccache >/dev/null 2>&1 && launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
cmake -S tests/fuzz -B build-fuzz -DCMAKE_CXX_COMPILER="$CXX_FUZZ" -DCMAKE_BUILD_TYPE=RelWithDebInfo "${launcher[@]}" >/dev/null
# Every target: `all` (the five fuzz_* programs), so make compiles them side by side; CMake's
# top-level Makefile is .NOTPARALLEL, so `--target a b c` would build them one after another.
build_targets=(all)
if [ $# -gt 0 ]; then
  build_targets=()
  for t in "${targets[@]}"; do build_targets+=("fuzz_$t"); done
fi
cmake --build build-fuzz -j"${FUZZ_JOBS:-$(nproc 2>/dev/null || echo 1)}" --target "${build_targets[@]}"

export ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=1:allocator_may_return_null=0}
export UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}
# The episode and policy fixtures write small files on every input: tmpfs when there is one.
fuzz_tmp=${FUZZ_TMPDIR:-/dev/shm}
[ -d "$fuzz_tmp" ] && [ -w "$fuzz_tmp" ] || fuzz_tmp=/tmp
work=build-fuzz/work
# The targets run side by side, FUZZ_PARALLEL at a time (default: one per core): each libFuzzer
# process is single-threaded, so on two cores five 60 s runs take three minutes, not five.
parallel=${FUZZ_PARALLEL:-$(nproc 2>/dev/null || echo 1)}
run_one() {  # run_one <target>: one libFuzzer run; its exit code goes to build-fuzz/fuzz_<t>.rc
  local t=$1 log="build-fuzz/fuzz_$1.log" rc=0
  # libFuzzer adds the inputs it finds to the first corpus directory: a scratch copy, so the
  # committed seeds (second directory, read only) stay as they are.
  mkdir -p "$work/$t" "build-fuzz/artifacts/$t"
  TMPDIR="$fuzz_tmp" "build-fuzz/fuzz_$t" -max_total_time="$secs" -print_final_stats=1 -rss_limit_mb=4096 \
    -timeout=30 -artifact_prefix="build-fuzz/artifacts/$t/" "$work/$t" "tests/fuzz/corpus/$t" >"$log" 2>&1 || rc=$?
  echo "$rc" > "build-fuzz/fuzz_$t.rc"
}
running=0
for t in "${targets[@]}"; do
  if [ "$running" -ge "$parallel" ]; then wait -n || true; running=$((running - 1)); fi
  run_one "$t" &
  running=$((running + 1))
done
wait || true
status=0
for t in "${targets[@]}"; do
  log="build-fuzz/fuzz_$t.log"
  rc=$(cat "build-fuzz/fuzz_$t.rc" 2>/dev/null || echo 99)
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  echo "fuzz: $t ${execs:-?} execs in $secs s (exit $rc, log $log)"
  if [ "$rc" -ne 0 ]; then
    status=1
    grep -E "ERROR|SUMMARY|violated|escaped|Test unit written" "$log" | head -20 || true
  fi
done
exit $status

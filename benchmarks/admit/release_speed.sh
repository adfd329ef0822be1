#!/usr/bin/env bash
# Speed of the CLI's release-compatible Stage 2a (derive) and Stage 2b (admit) against the
# authors' own Python (Mingyuee88/FailBank: pipeline/build_derived.py, build_round_records.py) on
# the same synthetic store, both sides measured in one run with /usr/bin/time -v. The outputs are
# compared byte for byte (diff -r, without our .failbank-writer marker) after each pair, so the two
# sides did the same work.
#
#   benchmarks/admit/release_speed.sh RELEASE_PIPELINE_DIR BUILD_DIR WORK_DIR [EPISODES=600] [STEPS=300] [RUNS=1]
#
# RELEASE_PIPELINE_DIR holds the release's unmodified pipeline/*.py (a checkout of the release;
# nothing of it is in this repository), BUILD_DIR a Release build with the failbank and
# failbank_make_synthetic_store targets. 600 x 300 = 180,000 step records. Each command runs
# RUNS times (ours first, then the release's, alternating); every run's wall, user, sys and
# peak RSS is printed as one table row, then the medians of the CPU (user + sys) ratios.
#
# With OLD_BUILD=<build dir of another commit> the old binary's derive and admit run in the same
# rounds (before ours) and its outputs are compared byte for byte with ours too (a speed-up that
# changes no byte). The load average is printed before and after.
set -euo pipefail
REL=${1:?release pipeline dir}; BUILD=${2:?build dir}; WORK=${3:?work dir}
EPISODES=${4:-600}; STEPS=${5:-300}; RUNS=${6:-1}
OLD_BUILD=${OLD_BUILD:-}
PY=/usr/bin/python3
FB=$BUILD/tools/failbank
mkdir -p "$WORK"
cd "$WORK"
if [ ! -d store_py/episodes ]; then
  rm -rf store_py store_cpp store_old results
  "$BUILD/tools/failbank_make_synthetic_store" store_py --episodes "$EPISODES" --steps "$STEPS" --seed 2026 --offsets 6
  cp -a store_py store_cpp
fi
if [ -n "$OLD_BUILD" ] && [ ! -d store_old/episodes ]; then cp -a store_cpp store_old; fi

echo "machine: $(nproc) CPUs, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//'); load at start: $(cut -d' ' -f1-3 /proc/loadavg)"
CPU_ROWS=$WORK/cpu_rows.txt
: > "$CPU_ROWS"
measure() {  # label, command...: one table row from /usr/bin/time -v (and "label cpu" into CPU_ROWS)
  local label=$1; shift
  /usr/bin/time -v "$@" > "$WORK/last.out" 2> "$WORK/last.time"
  awk -v label="$label" -v rows="$CPU_ROWS" -F': ' '
    /Elapsed \(wall clock\)/ { n = split($2, t, ":"); wall = (n == 3) ? t[1]*3600 + t[2]*60 + t[3] : t[1]*60 + t[2] }
    /User time/ { user = $2 } /System time/ { sys = $2 } /Maximum resident/ { rss = $2 }
    END { printf "| %s | %.2f | %.2f | %.2f | %.2f | %.0f |\n", label, wall, user, sys, user + sys, rss / 1024
          printf "%s\t%.4f\n", label, user + sys >> rows }' "$WORK/last.time"
}

echo "| command | wall s | user s | sys s | CPU s | peak RSS MiB |"
echo "|---|---|---|---|---|---|"
for run in $(seq 1 "$RUNS"); do
  rm -rf store_cpp/derived store_py/derived
  if [ -n "$OLD_BUILD" ]; then
    rm -rf store_old/derived
    measure "old failbank derive --release-compat (run $run)" "$OLD_BUILD/tools/failbank" derive store_old --release-compat
  fi
  measure "failbank derive --release-compat (run $run)" "$FB" derive store_cpp --release-compat
  measure "release build_derived.py --folds 0 (run $run)" "$PY" "$REL/build_derived.py" --records-root store_py --folds 0
  diff -r -x .failbank-writer store_py/derived store_cpp/derived > /dev/null || { echo "derive outputs differ" >&2; exit 1; }
  if [ -n "$OLD_BUILD" ]; then diff -r store_old/derived store_cpp/derived > /dev/null || { echo "old and new derive outputs differ" >&2; exit 1; }; fi
  rm -rf round_cpp round_py round_old
  if [ -n "$OLD_BUILD" ]; then
    measure "old failbank admit --release-compat (run $run)" "$OLD_BUILD/tools/failbank" admit store_cpp round_old --release-compat
  fi
  measure "failbank admit --release-compat (run $run)" "$FB" admit store_cpp round_cpp --release-compat
  measure "release build_round_records.py --mode s1s2 (run $run)" "$PY" "$REL/build_round_records.py" --src-root store_py --dst-root round_py --mode s1s2
  diff -r -x .failbank-writer round_py/derived round_cpp/derived > /dev/null || { echo "admit outputs differ" >&2; exit 1; }
  if [ -n "$OLD_BUILD" ]; then diff -r round_old/derived round_cpp/derived > /dev/null || { echo "old and new admit outputs differ" >&2; exit 1; }; fi
done
echo "load at end: $(cut -d' ' -f1-3 /proc/loadavg)"
echo "outputs byte-identical (diff -r derived/) after every pair; $(wc -l < store_cpp/derived/folds/offset_0/train.jsonl) train + $(wc -l < store_cpp/derived/folds/offset_0/validation.jsonl) validation records"
# Medians over the runs of the release's CPU seconds over ours (per run, the pair of that run).
awk -F'\t' '
  function median(a, n,   i, j, t) { for (i = 1; i <= n; i++) for (j = i + 1; j <= n; j++) if (a[j] < a[i]) { t = a[i]; a[i] = a[j]; a[j] = t }
                                     return (n % 2) ? a[(n + 1) / 2] : (a[n / 2] + a[n / 2 + 1]) / 2 }
  /^old failbank derive/ { od[++nod] = $2 } /^failbank derive/ { d[++nd] = $2 } /^release build_derived/ { rd[++nrd] = $2 }
  /^old failbank admit/ { oa[++noa] = $2 } /^failbank admit/ { a[++na] = $2 } /^release build_round/ { ra[++nra] = $2 }
  END {
    for (i = 1; i <= nd; i++) { dr[i] = rd[i] / d[i]; ar[i] = ra[i] / a[i] }
    printf "median CPU ratio (release / ours): derive %.1fx, admit %.1fx (%d runs)\n", median(dr, nd), median(ar, na), nd
    if (nod) { for (i = 1; i <= nod; i++) { odr[i] = rd[i] / od[i]; oar[i] = ra[i] / oa[i] }
               printf "median CPU ratio (release / old binary): derive %.1fx, admit %.1fx\n", median(odr, nod), median(oar, noa) }
  }' "$CPU_ROWS"

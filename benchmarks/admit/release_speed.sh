#!/usr/bin/env bash
# Speed of the CLI's release-compatible Stage 2a (derive) and Stage 2b (admit) against the
# authors' own Python (Mingyuee88/FailBank: pipeline/build_derived.py, build_round_records.py) on
# the same synthetic store, both sides measured in one run with /usr/bin/time -v. The outputs are
# compared byte for byte (diff -r) after each pair, so the two sides did the same work.
#
#   benchmarks/admit/release_speed.sh RELEASE_PIPELINE_DIR BUILD_DIR WORK_DIR [EPISODES=600] [STEPS=300] [RUNS=1]
#
# RELEASE_PIPELINE_DIR holds the release's unmodified pipeline/*.py (a checkout of the release;
# nothing of it is in this repository), BUILD_DIR a Release build with the failbank and
# failbank_make_synthetic_store targets. 600 x 300 = 180,000 step records. Each command runs
# RUNS times (ours first, then the release's, alternating); every run's wall, user, sys and
# peak RSS is printed as one table row.
set -euo pipefail
REL=${1:?release pipeline dir}; BUILD=${2:?build dir}; WORK=${3:?work dir}
EPISODES=${4:-600}; STEPS=${5:-300}; RUNS=${6:-1}
PY=/usr/bin/python3
FB=$BUILD/tools/failbank
mkdir -p "$WORK"
cd "$WORK"
if [ ! -d store_py/episodes ]; then
  rm -rf store_py store_cpp results
  "$BUILD/tools/failbank_make_synthetic_store" store_py --episodes "$EPISODES" --steps "$STEPS" --seed 2026 --offsets 6
  cp -a store_py store_cpp
fi

measure() {  # label, command...: one table row from /usr/bin/time -v
  local label=$1; shift
  /usr/bin/time -v "$@" > "$WORK/last.out" 2> "$WORK/last.time"
  awk -v label="$label" -F': ' '
    /Elapsed \(wall clock\)/ { n = split($2, t, ":"); wall = (n == 3) ? t[1]*3600 + t[2]*60 + t[3] : t[1]*60 + t[2] }
    /User time/ { user = $2 } /System time/ { sys = $2 } /Maximum resident/ { rss = $2 }
    END { printf "| %s | %.2f | %.2f | %.2f | %.0f |\n", label, wall, user, sys, rss / 1024 }' "$WORK/last.time"
}

echo "| command | wall s | user s | sys s | peak RSS MiB |"
echo "|---|---|---|---|---|"
for run in $(seq 1 "$RUNS"); do
  rm -rf store_cpp/derived store_py/derived
  measure "failbank derive --release-compat (run $run)" "$FB" derive store_cpp --release-compat
  measure "release build_derived.py --folds 0 (run $run)" "$PY" "$REL/build_derived.py" --records-root store_py --folds 0
  diff -r store_py/derived store_cpp/derived > /dev/null || { echo "derive outputs differ" >&2; exit 1; }
  rm -rf round_cpp round_py
  measure "failbank admit --release-compat (run $run)" "$FB" admit store_cpp round_cpp --release-compat
  measure "release build_round_records.py --mode s1s2 (run $run)" "$PY" "$REL/build_round_records.py" --src-root store_py --dst-root round_py --mode s1s2
  diff -r round_py/derived round_cpp/derived > /dev/null || { echo "admit outputs differ" >&2; exit 1; }
done
echo "outputs byte-identical (diff -r derived/) after every pair; $(wc -l < store_cpp/derived/folds/offset_0/train.jsonl) train + $(wc -l < store_cpp/derived/folds/offset_0/validation.jsonl) validation records"

#!/usr/bin/env bash
# Compiler launcher that logs one line per compile: wall s, user s, sys s, max RSS KiB, object.
# Use: cmake -DCMAKE_CXX_COMPILER_LAUNCHER=benchmarks/build/time_tu.sh (log: $FAILBANK_TU_LOG,
# default /tmp/failbank-tu.log). Link steps are not logged (they do not go through the launcher).
log=${FAILBANK_TU_LOG:-/tmp/failbank-tu.log}
out=""
prev=""
for a in "$@"; do
  if [ "$prev" = "-o" ]; then out=$a; fi
  prev=$a
done
exec /usr/bin/time -a -o "$log" -f "%e %U %S %M ${out}" "$@"

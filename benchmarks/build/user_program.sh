#!/usr/bin/env bash
# The user-program compile of issue 15 ("a user program over all four stages compiles in at most
# 30 s at -O2"), two source trees side by side: examples/11_point_mass.cpp (its own env and
# policy through all four stages and the paired evaluation) compiled alone, at -O2, in separate
# mode, alternating the trees so that both see the same minutes of this guest (whose speed moves
# by up to 2x from one hour to the next). Then, once per tree, what a program compiles besides:
# the failbank/src.hpp unit and, where the tree has it, the examples' command-line unit.
#
#   benchmarks/build/user_program.sh OLD_TREE NEW_TREE [ROUNDS] [COMPILERS]
#
# ROUNDS defaults to 2, COMPILERS to "g++ clang++". Prints one line per compile: wall and user
# seconds (GNU time). Nothing is cached (the compilers are called directly).
set -euo pipefail
old=${1:?old tree}
new=${2:?new tree}
rounds=${3:-2}
compilers=${4:-g++ clang++}
flags=(-std=gnu++20 -O2 -DNDEBUG -isystem /usr/include/eigen3 -DFAILBANK_SEPARATE_COMPILATION)
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT

compile() {  # label tree source [extra flags...]
  local label=$1 tree=$2 src=$3
  shift 3
  /usr/bin/time -f "$label wall %e user %U" "$cxx" "${flags[@]}" -I"$tree/include" "$@" -c "$src" -o "$out/unit.o" \
    2>&1 >/dev/null | grep -F "$label wall"
}

echo "load $(cut -d' ' -f1-3 /proc/loadavg) $(date -u +%T) UTC"
for r in $(seq 1 "$rounds"); do
  for cxx in $compilers; do
    compile "$cxx old 11_point_mass" "$old" "$old/examples/11_point_mass.cpp"
    compile "$cxx new 11_point_mass" "$new" "$new/examples/11_point_mass.cpp"
  done
done
echo '#include <failbank/src.hpp>' > "$out/src.cpp"
cxx=g++
for t in old new; do
  tree=$old
  [ $t = new ] && tree=$new
  compile "g++ $t src.hpp unit" "$tree" "$out/src.cpp"
  if [ -f "$tree/examples/cli.cpp" ]; then compile "g++ $t examples/cli.cpp" "$tree" "$tree/examples/cli.cpp"; fi
done
echo "load $(cut -d' ' -f1-3 /proc/loadavg) $(date -u +%T) UTC"

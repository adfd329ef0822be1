#!/usr/bin/env bash
# failbank/src.hpp must include every header that declares FAILBANK_DECL functions or a
# FAILBANK_EXTERN_TEMPLATE instance: a header left out compiles fine and fails only when a
# FAILBANK_SEPARATE_COMPILATION program links (an undefined reference). Also: every FAILBANK_DECL of a header sits under an include of
# failbank/core/compilation.hpp (without it the macro is undefined there).
#   separate_compilation_list.sh <include dir>
set -euo pipefail
inc=${1:?include dir}
cd "$inc"
status=0
want=$(grep -rlE --include='*.hpp' '^ *(FAILBANK_DECL |FAILBANK_EXTERN_TEMPLATE\()' failbank | grep -v -x -e failbank/core/compilation.hpp -e failbank/src.hpp | sort)
have=$(sed -n 's|^#include "\(failbank/[^"]*\)"$|\1|p' failbank/src.hpp | sort)
missing=$(comm -23 <(echo "$want") <(echo "$have"))
extra=$(comm -13 <(echo "$want") <(echo "$have"))
if [ -n "$missing" ]; then echo "failbank/src.hpp: missing (they declare FAILBANK_DECL functions or FAILBANK_EXTERN_TEMPLATE): $missing"; status=1; fi
if [ -n "$extra" ]; then echo "failbank/src.hpp: includes headers without FAILBANK_DECL functions or FAILBANK_EXTERN_TEMPLATE: $extra"; status=1; fi
for h in $want; do
  grep -q '^#include "failbank/core/compilation.hpp"' "$h" || { echo "$h: uses FAILBANK_DECL or FAILBANK_EXTERN_TEMPLATE without including failbank/core/compilation.hpp"; status=1; }
done
[ $status -eq 0 ] && echo "failbank/src.hpp lists all $(echo "$want" | wc -l) headers with FAILBANK_DECL functions or FAILBANK_EXTERN_TEMPLATE"
exit $status

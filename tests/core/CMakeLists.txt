failbank_add_test(test_core UNITY SANITIZE_LIGHT SOURCES rng.test.cpp types.test.cpp error.test.cpp)

# failbank/src.hpp (FAILBANK_SEPARATE_COMPILATION) lists every header with FAILBANK_DECL functions
# or a FAILBANK_EXTERN_TEMPLATE instance; the other two drop one include of each kind from a copy
# and expect the check to name it.
add_test(NAME core.separate_compilation_list
         COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/separate_compilation_list.sh ${PROJECT_SOURCE_DIR}/include)
add_test(NAME core.separate_compilation_list.detects_missing
         COMMAND bash -c "rm -rf \"$1\" && cp -r \"$2\" \"$1\" && sed -i '/failbank\\/bank\\/merge.hpp/d' \"$1/failbank/src.hpp\" && ! out=$(bash \"$3\" \"$1\") && grep -q 'missing.*failbank/bank/merge.hpp' <<< \"$out\""
                 _ ${CMAKE_CURRENT_BINARY_DIR}/separate_list_copy ${PROJECT_SOURCE_DIR}/include
                 ${CMAKE_CURRENT_SOURCE_DIR}/separate_compilation_list.sh)
add_test(NAME core.separate_compilation_list.detects_missing_instance
         COMMAND bash -c "rm -rf \"$1\" && cp -r \"$2\" \"$1\" && sed -i '/failbank\\/policy\\/mlp_flow_policy.hpp/d' \"$1/failbank/src.hpp\" && ! out=$(bash \"$3\" \"$1\") && grep -q 'missing.*failbank/policy/mlp_flow_policy.hpp' <<< \"$out\""
                 _ ${CMAKE_CURRENT_BINARY_DIR}/separate_list_copy_instance ${PROJECT_SOURCE_DIR}/include
                 ${CMAKE_CURRENT_SOURCE_DIR}/separate_compilation_list.sh)

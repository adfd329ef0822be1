failbank_add_benchmark(bench_bank SOURCES bank.bench.cpp)
target_link_libraries(bench_bank PRIVATE benchmark::benchmark_main)
# GCC 12 reports false -Warray-bounds / -Wstringop-overread inside libstdc++'s basic_string move-assignment in
# make_round() (the GCC 12 basic_string false positives, e.g. GCC PR 105651); this file only.
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU" AND CMAKE_CXX_COMPILER_VERSION VERSION_LESS 13)
  set_source_files_properties(bank.bench.cpp PROPERTIES COMPILE_OPTIONS
    "-Wno-array-bounds;-Wno-stringop-overread;-Wno-stringop-overflow;-Wno-restrict")
endif()

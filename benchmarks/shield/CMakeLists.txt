file(GLOB _shield_benches CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*.bench.cpp")
if(_shield_benches)
  failbank_add_benchmark(bench_shield SOURCES ${_shield_benches})
  target_link_libraries(bench_shield PRIVATE benchmark::benchmark_main)
endif()
# Instruction-count driver (own main, no Google Benchmark): Ir per projection, load-independent.
add_executable(qp_instructions qp_instructions.cpp)
target_link_libraries(qp_instructions PRIVATE failbank::failbank)
failbank_own_target(qp_instructions benchmark)
# It does not link Google Benchmark, whose header (in the benchmark PCH) needs the library.
set_target_properties(qp_instructions PROPERTIES DISABLE_PRECOMPILE_HEADERS ON)
# N-dimensional CBF QPs: median/p99 ns per solve for N = 3, 6, 7, m = 1..16, against ALGLIB when
# failbank::alglib exists (own main; table in dense_qp_results.txt).
failbank_add_benchmark(bench_dense_qp SOURCES dense_qp_bench.cpp)
if(TARGET failbank::alglib)
  target_link_libraries(bench_dense_qp PRIVATE failbank::alglib)
  target_compile_definitions(bench_dense_qp PRIVATE FAILBANK_BENCH_ALGLIB)
endif()

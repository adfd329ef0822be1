file(GLOB _shield_benches CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*.bench.cpp")
if(_shield_benches)
  failbank_add_benchmark(bench_shield SOURCES ${_shield_benches})
  target_link_libraries(bench_shield PRIVATE benchmark::benchmark_main)
endif()
# Instruction-count driver (own main, no Google Benchmark): Ir per projection, load-independent.
add_executable(qp_instructions qp_instructions.cpp)
target_link_libraries(qp_instructions PRIVATE failbank::failbank)
failbank_own_target(qp_instructions benchmark)

# The FCL adapter's benchmark needs failbank::fcl; skipped without it.
file(GLOB _geometry_benches CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*.bench.cpp")
if(_geometry_benches AND TARGET failbank::fcl)
  failbank_add_benchmark(bench_geometry SOURCES ${_geometry_benches} LIBS failbank::fcl benchmark::benchmark_main)
endif()

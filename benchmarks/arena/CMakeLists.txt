if(TARGET failbank::arena)
  failbank_add_benchmark(bench_arena SOURCES arena.bench.cpp LIBS failbank::arena benchmark::benchmark_main)
endif()

if(TARGET failbank::arena)
  failbank_add_benchmark(bench_arena SOURCES arena.bench.cpp LIBS failbank::arena benchmark::benchmark_main)
endif()
# Callgrind driver (own main, no Google Benchmark): instructions per env step, load-independent.
if(TARGET failbank::arena)
  add_executable(arena_callgrind arena_callgrind.cpp)
  target_link_libraries(arena_callgrind PRIVATE failbank::arena)
endif()

# Stage 2 (derive + admit) throughput and the whole read -> derive -> admit -> write pass.
failbank_add_benchmark(bench_admit SOURCES admit.bench.cpp)

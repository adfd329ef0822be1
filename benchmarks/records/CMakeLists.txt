# Per-record micro benchmarks (Google Benchmark) and the whole-store pass (a plain program: one
# 1M-record store per run; each phase in its own process for its own peak memory).
failbank_add_benchmark(bench_records SOURCES micro.bench.cpp)
target_link_libraries(bench_records PRIVATE benchmark::benchmark_main)
failbank_add_benchmark(bench_records_store SOURCES store_pass.cpp)

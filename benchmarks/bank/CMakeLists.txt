failbank_add_benchmark(bench_bank SOURCES bank.bench.cpp)
target_link_libraries(bench_bank PRIVATE benchmark::benchmark_main)

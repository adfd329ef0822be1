# Stage 2 (derive + admit) throughput and the whole read -> derive -> admit -> write pass.
failbank_add_benchmark(bench_admit SOURCES admit.bench.cpp)
# The whole pass phase by phase (read / +derive / +admit / +write), each phase in a forked process
# for its own CPU time and peak RSS (a plain program; see admit_pass.cpp).
failbank_add_benchmark(bench_admit_pass SOURCES admit_pass.cpp)

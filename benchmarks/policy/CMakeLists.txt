# bench_policy: one LoRA training step, a sampled chunk, and a full 800-step guarded update for the
# default MlpFlowPolicy size. Built with -march=native (the library itself adds no such flag) so the
# comparison with PyTorch (which dispatches to AVX2/AVX-512 kernels at run time) is like for like.
file(GLOB _policy_benches CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*.bench.cpp")
if(_policy_benches)
  failbank_add_benchmark(bench_policy SOURCES ${_policy_benches})
  target_link_libraries(bench_policy PRIVATE benchmark::benchmark_main)
  # GCC 12 reports a false maybe-uninitialized inside its own avx512fintrin.h when Eigen uses AVX-512.
  target_compile_options(bench_policy PRIVATE -march=native $<$<CXX_COMPILER_ID:GNU>:-Wno-maybe-uninitialized>)
  # The shared benchmark PCH is built for the baseline ISA; GCC refuses it under -march=native.
  set_target_properties(bench_policy PROPERTIES DISABLE_PRECOMPILE_HEADERS ON)
endif()

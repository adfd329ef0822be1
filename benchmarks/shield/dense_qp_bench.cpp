// ns per CBF-QP solve, median and p99 (rdtsc per call), for N = 3, 6, 7 variables and m = 1..16
// random CBF rows (the distribution in N dimensions: u ∈ [−1.2, 1.2]^N, unit normals,
// h ∈ [−0.05, 0.3], α = 3, box ±1), all solvers in one run:
//   qp3            ActiveSetQp3<16>          (N = 3; what ActiveSetQp<3> is)
//   qp3_before     ActiveSetQp3 at commit 5b6b304 (before this issue), when built with
//                  -DFAILBANK_BENCH_BEFORE=<header> (see benchmarks/shield/dense_qp_results.txt)
//   dense          DenseActiveSetQp<N, 16>   (compile-time N; at N = 3 the generic code)
//   dynamic        DynamicActiveSetQp<16, 8> (run-time N)
//   alglib         AlglibQp<N, 16>           (ALGLIB minqp BLEIC + minlp; when failbank::alglib exists)
// A pool of pre-generated instances is cycled so branch predictors see fresh problems.
#include <benchmark/benchmark.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <string>
#include <vector>

#include <x86intrin.h>

#include "failbank/core/rng.hpp"
#include "failbank/shield/active_set_qp.hpp"
#include "failbank/shield/cbf_qp_instances.hpp"
#include "failbank/shield/dense_qp.hpp"
#ifdef FAILBANK_BENCH_ALGLIB
#include "failbank/shield/alglib_qp.hpp"
#endif
#ifdef FAILBANK_BENCH_BEFORE
#include FAILBANK_BENCH_BEFORE  // the old active_set_qp.hpp with its namespace renamed to shield_before
#endif

using namespace failbank;
using namespace failbank::shield;

namespace {

constexpr int kMax = 16;
constexpr std::size_t kPool = 2048;

template <int N>
const std::vector<DenseCbfQpProblem<N, kMax>>& pool(int m) {
  static std::array<std::vector<DenseCbfQpProblem<N, kMax>>, kMax + 1> pools{};
  auto& p = pools[static_cast<std::size_t>(m)];
  if (p.empty()) {
    Rng rng(4000 + 100 * static_cast<std::uint64_t>(N) + static_cast<std::uint64_t>(m));
    p.resize(kPool);
    for (auto& pr : p) random_dense_cbf_qp(rng, N, m, pr);
  }
  return p;
}

double ns_per_tick() {
  static const double value = [] {
    const auto t0 = std::chrono::steady_clock::now();
    const unsigned long long c0 = __rdtsc();
    while (std::chrono::steady_clock::now() - t0 < std::chrono::milliseconds(50)) {
    }
    const unsigned long long c1 = __rdtsc();
    const auto t1 = std::chrono::steady_clock::now();
    return std::chrono::duration<double, std::nano>(t1 - t0).count() / static_cast<double>(c1 - c0);
  }();
  return value;
}

// Per-call p50/p99 in ns (counters), minus the median cost of an empty timed region.
template <class F>
void percentiles(benchmark::State& state, F&& call) {
  std::vector<double> ticks;
  ticks.reserve(1 << 16);
  std::size_t i = 0;
  for (auto _ : state) {
    for (int rep = 0; rep < 16; ++rep, ++i) {
      _mm_lfence();
      const unsigned long long a = __rdtsc();
      _mm_lfence();
      call(i % kPool);
      _mm_lfence();
      const unsigned long long b = __rdtsc();
      if (ticks.size() < (1 << 16)) ticks.push_back(static_cast<double>(b - a));
    }
  }
  std::vector<double> empty;
  empty.reserve(4096);
  for (int k = 0; k < 4096; ++k) {
    _mm_lfence();
    const unsigned long long a = __rdtsc();
    _mm_lfence();
    _mm_lfence();
    const unsigned long long b = __rdtsc();
    empty.push_back(static_cast<double>(b - a));
  }
  auto quantile = [](std::vector<double>& v, double q) {
    const auto k = static_cast<std::size_t>(q * static_cast<double>(v.size() - 1));
    std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
    return v[k];
  };
  const double base = quantile(empty, 0.5);
  const double scale = ns_per_tick();
  state.counters["p50_ns"] = (quantile(ticks, 0.5) - base) * scale;
  state.counters["p99_ns"] = (quantile(ticks, 0.99) - base) * scale;
}

template <int N, class Solver>
void solve_fixed(benchmark::State& state) {
  const int m = static_cast<int>(state.range(0));
  const auto& p = pool<N>(m);
  Solver qp;
  typename Solver::Solution s;
  int infeasible = 0;
  const std::size_t counted = std::min<std::size_t>(p.size(), 512);
  for (std::size_t k = 0; k < counted; ++k) infeasible += qp.solve(p[k], s) == QpStatus::infeasible ? 1 : 0;
  percentiles(state, [&](std::size_t k) {
    benchmark::DoNotOptimize(qp.solve(p[k], s));
    benchmark::ClobberMemory();
  });
  state.counters["infeasible_frac"] = static_cast<double>(infeasible) / static_cast<double>(counted);
}

#ifdef FAILBANK_BENCH_BEFORE
// The old solver has its own (layout-identical) problem type: copy the pool into it once.
void solve_before(benchmark::State& state) {
  const int m = static_cast<int>(state.range(0));
  const auto& p = pool<3>(m);
  std::vector<shield_before::CbfQpProblem<kMax>> old(p.size());
  for (std::size_t i = 0; i < p.size(); ++i) {
    old[i].u = p[i].u;
    old[i].bound = p[i].bound;
    for (int j = 0; j < p[i].count; ++j) old[i].add(p[i].normal[static_cast<std::size_t>(j)], p[i].rhs[static_cast<std::size_t>(j)]);
  }
  shield_before::ActiveSetQp3<kMax> qp;
  shield_before::CbfQpSolution<kMax> s;
  percentiles(state, [&](std::size_t k) {
    benchmark::DoNotOptimize(qp.solve(old[k], s));
    benchmark::ClobberMemory();
  });
}
#endif

template <int N>
void solve_dynamic(benchmark::State& state) {
  const int m = static_cast<int>(state.range(0));
  const auto& p = pool<N>(m);
  std::vector<DynamicCbfQpProblem<kMax, 8>> q(p.size());
  for (std::size_t i = 0; i < p.size(); ++i) {
    q[i].resize(N);
    q[i].u = p[i].u;
    q[i].bound = p[i].bound;
    for (int j = 0; j < p[i].count; ++j) q[i].add(p[i].normal[static_cast<std::size_t>(j)], p[i].rhs[static_cast<std::size_t>(j)]);
  }
  DynamicActiveSetQp<kMax, 8> qp;
  DynamicCbfQpSolution<kMax, 8> s;
  percentiles(state, [&](std::size_t k) {
    benchmark::DoNotOptimize(qp.solve(q[k], s));
    benchmark::ClobberMemory();
  });
}

template <int N>
void register_dim(const std::string& n) {
  auto range = [](benchmark::internal::Benchmark* b) { b->DenseRange(1, kMax)->MinTime(0.05); };
  if constexpr (N == 3) {
    range(benchmark::RegisterBenchmark(("qp3/N" + n).c_str(), solve_fixed<3, ActiveSetQp3<kMax>>));
#ifdef FAILBANK_BENCH_BEFORE
    range(benchmark::RegisterBenchmark(("qp3_before/N" + n).c_str(), solve_before));
#endif
  }
  range(benchmark::RegisterBenchmark(("dense/N" + n).c_str(), solve_fixed<N, DenseActiveSetQp<N, kMax>>));
  range(benchmark::RegisterBenchmark(("dynamic/N" + n).c_str(), solve_dynamic<N>));
#ifdef FAILBANK_BENCH_ALGLIB
  benchmark::RegisterBenchmark(("alglib/N" + n).c_str(), solve_fixed<N, AlglibQp<N, kMax>>)->DenseRange(1, kMax)->Iterations(32);
#endif
}

}  // namespace

int main(int argc, char** argv) {
  register_dim<3>("3");
  register_dim<6>("6");
  register_dim<7>("7");
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}

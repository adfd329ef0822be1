// ns per projection for m = 1, 2, 4, 8, 16 obstacles on the random CBF-like instances
// (u ∈ [−1.2, 1.2]³, unit normals, h ∈ [−0.05, 0.3], α = 3, box ±1): the release's sequential
// pass, the exact QP (ActiveSetQp3, problem prebuilt), the exact projection from barrier values
// (problem building included), and a whole teacher step (barriers + sort + projection).
// A pool of 4096 pre-generated instances is cycled so branch predictors see fresh problems.
// The *_percentiles runs time each call with rdtsc and report p50/p99 ns as counters.
#include <benchmark/benchmark.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <vector>

#include <x86intrin.h>

#include "failbank/core/rng.hpp"
#include "failbank/shield/active_set_qp.hpp"
#include "failbank/shield/cbf_qp_instances.hpp"
#include "failbank/shield/exact_projection.hpp"
#include "failbank/shield/sequential_projection.hpp"
#include "failbank/shield/teacher.hpp"

using namespace failbank;
using namespace failbank::shield;

namespace {

constexpr int kMax = 16;
constexpr std::size_t kPool = 4096;

struct Pool {
  std::vector<CbfQpProblem<kMax>> problems;
  std::vector<std::array<BarrierValue, kMax>> values;
  int infeasible = 0;
};

const Pool& pool(int m) {
  static std::array<Pool, kMax + 1> pools{};
  Pool& p = pools[static_cast<std::size_t>(m)];
  if (p.problems.empty()) {
    Rng rng(1000 + static_cast<std::uint64_t>(m));
    ActiveSetQp3<kMax> qp;
    CbfQpSolution<kMax> s;
    p.problems.resize(kPool);
    p.values.resize(kPool);
    for (std::size_t i = 0; i < kPool; ++i) {
      random_cbf_qp(rng, m, p.problems[i]);
      for (int j = 0; j < m; ++j) {
        const auto jj = static_cast<std::size_t>(j);
        p.values[i][jj] = {-p.problems[i].rhs[jj] / 3.0, p.problems[i].normal[jj]};
      }
      p.infeasible += qp.solve(p.problems[i], s) == QpStatus::infeasible ? 1 : 0;
    }
  }
  return p;
}

std::span<const BarrierValue> span_of(const std::array<BarrierValue, kMax>& v, int m) {
  return {v.data(), static_cast<std::size_t>(m)};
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

// Per-call p50/p99 in ns, minus the median cost of an empty timed region.
template <class F>
void percentiles(benchmark::State& state, F&& call) {
  std::vector<double> ticks;
  ticks.reserve(1 << 16);
  std::vector<double> empty;
  empty.reserve(1 << 12);
  std::size_t i = 0;
  for (auto _ : state) {
    for (int rep = 0; rep < 64; ++rep, ++i) {
      _mm_lfence();
      const unsigned long long a = __rdtsc();
      _mm_lfence();
      call(i % kPool);
      _mm_lfence();
      const unsigned long long b = __rdtsc();
      if (ticks.size() < (1 << 16)) ticks.push_back(static_cast<double>(b - a));
    }
  }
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

void BM_Sequential(benchmark::State& state) {
  const int m = static_cast<int>(state.range(0));
  const Pool& p = pool(m);
  const SequentialProjection seq;
  const CbfConfig cfg;
  std::size_t i = 0;
  for (auto _ : state) {
    const std::size_t k = i++ % kPool;
    benchmark::DoNotOptimize(seq.project(p.problems[k].u, span_of(p.values[k], m), cfg));
  }
  state.SetItemsProcessed(state.iterations());
}

void BM_ExactQp(benchmark::State& state) {
  const int m = static_cast<int>(state.range(0));
  const Pool& p = pool(m);
  ActiveSetQp3<kMax> qp;
  CbfQpSolution<kMax> s;
  std::size_t i = 0;
  for (auto _ : state) {
    benchmark::DoNotOptimize(qp.solve(p.problems[i++ % kPool], s));
    benchmark::ClobberMemory();
  }
  state.counters["infeasible_frac"] = static_cast<double>(p.infeasible) / static_cast<double>(kPool);
  state.SetItemsProcessed(state.iterations());
}

// Only the feasible / only the infeasible instances of the pool, to show the two paths' costs.
void BM_ExactQpByStatus(benchmark::State& state) {
  const int m = static_cast<int>(state.range(0));
  const bool want_infeasible = state.range(1) != 0;
  const Pool& p = pool(m);
  ActiveSetQp3<kMax> qp;
  CbfQpSolution<kMax> s;
  std::vector<const CbfQpProblem<kMax>*> subset;
  for (const auto& pr : p.problems)
    if ((qp.solve(pr, s) == QpStatus::infeasible) == want_infeasible) subset.push_back(&pr);
  if (subset.empty()) {
    state.SkipWithError("no instance of this kind in the pool");
    return;
  }
  std::size_t i = 0;
  for (auto _ : state) {
    benchmark::DoNotOptimize(qp.solve(*subset[i++ % subset.size()], s));
    benchmark::ClobberMemory();
  }
}

void BM_ExactProjection(benchmark::State& state) {
  const int m = static_cast<int>(state.range(0));
  const Pool& p = pool(m);
  ExactProjection<ActiveSetQp3<kMax>> proj;
  const CbfConfig cfg;
  std::size_t i = 0;
  for (auto _ : state) {
    const std::size_t k = i++ % kPool;
    benchmark::DoNotOptimize(proj.project(p.problems[k].u, span_of(p.values[k], m), cfg));
  }
}

void BM_SequentialPercentiles(benchmark::State& state) {
  const int m = static_cast<int>(state.range(0));
  const Pool& p = pool(m);
  const SequentialProjection seq;
  const CbfConfig cfg;
  percentiles(state, [&](std::size_t k) { benchmark::DoNotOptimize(seq.project(p.problems[k].u, span_of(p.values[k], m), cfg)); });
}

void BM_ExactQpPercentiles(benchmark::State& state) {
  const int m = static_cast<int>(state.range(0));
  const Pool& p = pool(m);
  ActiveSetQp3<kMax> qp;
  CbfQpSolution<kMax> s;
  percentiles(state, [&](std::size_t k) {
    benchmark::DoNotOptimize(qp.solve(p.problems[k], s));
    benchmark::ClobberMemory();
  });
}

// A whole teacher step as a user pays it: m sphere hazards around the eef, name sort, barrier
// evaluation, projection, trigger, proposal (with its metadata JSON).
template <class T>
void teacher_step(benchmark::State& state, T teacher) {
  const int m = static_cast<int>(state.range(0));
  Rng rng(5);
  std::vector<TeacherContext> ctxs(256);
  std::vector<Action> nominals(256);
  for (std::size_t i = 0; i < ctxs.size(); ++i) {
    ctxs[i].eef_position = Vec3::Zero();
    for (int j = 0; j < m; ++j)
      ctxs[i].obstacles.push_back({"obj_" + std::to_string(j),
                                   Ellipsoid::sphere(Vec3(rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3)), 0.04)});
    nominals[i] << rng.uniform(-1.2, 1.2), rng.uniform(-1.2, 1.2), rng.uniform(-1.2, 1.2), 0, 0, 0, -1;
  }
  std::size_t i = 0;
  for (auto _ : state) {
    const std::size_t k = i++ % ctxs.size();
    benchmark::DoNotOptimize(teacher.propose(ctxs[k], nominals[k]));
  }
}
void BM_TeacherStepRelease(benchmark::State& state) { teacher_step(state, ReleaseCbfTeacher(release_teacher_options())); }
void BM_TeacherStepPaper(benchmark::State& state) { teacher_step(state, PaperCbfTeacher(release_teacher_options())); }

}  // namespace

BENCHMARK(BM_Sequential)->Arg(1)->Arg(2)->Arg(4)->Arg(8)->Arg(16);
BENCHMARK(BM_ExactQp)->Arg(1)->Arg(2)->Arg(4)->Arg(8)->Arg(16);
BENCHMARK(BM_ExactQpByStatus)->ArgsProduct({{4, 8, 16}, {0, 1}});
BENCHMARK(BM_ExactProjection)->Arg(1)->Arg(2)->Arg(4)->Arg(8)->Arg(16);
BENCHMARK(BM_SequentialPercentiles)->Arg(1)->Arg(2)->Arg(4)->Arg(8)->Arg(16);
BENCHMARK(BM_ExactQpPercentiles)->Arg(1)->Arg(2)->Arg(4)->Arg(8)->Arg(16);
BENCHMARK(BM_TeacherStepRelease)->Arg(1)->Arg(4)->Arg(16);
BENCHMARK(BM_TeacherStepPaper)->Arg(1)->Arg(4)->Arg(16);

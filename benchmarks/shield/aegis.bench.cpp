// ns per AEGIS step (aegis-arena-openpi.md §A.4/§A.5: coefficients of every obstacle, closed-form
// QP, z update) for m = 1, 2, 4, 8, 16 obstacles on random CBF-like instances (end effector
// 0.16–0.45 m from the obstacle centres, nominal pointing at one). Two forms of each case:
//  - BM_AegisStep: Google Benchmark's own time per call (report medians over repetitions);
//  - BM_AegisStepPercentiles: per-call steady_clock samples, counters p50_ns / p99_ns with the
//    timer's own cost (measured median of an empty pair) subtracted.
// Run: bench_shield --benchmark_filter=Aegis --benchmark_repetitions=5
//      --benchmark_report_aggregates_only=true
#include <benchmark/benchmark.h>

#include <Eigen/Geometry>

#include <algorithm>
#include <chrono>
#include <cstddef>
#include <vector>

#include "failbank/core/rng.hpp"
#include "failbank/shield/aegis.hpp"

namespace {

using failbank::Action;
using failbank::Mat3;
using failbank::Rng;
using failbank::Vec3;
using namespace failbank::shield;

struct Instance {
  Vec3 eef_pos;
  Mat3 rotation;
  std::vector<Ellipsoid> obstacles;
  Action nominal;
};

Mat3 random_rotation(Rng& rng) {
  Eigen::Quaterniond q(rng.normal(), rng.normal(), rng.normal(), rng.normal());
  return q.normalized().toRotationMatrix();
}

Vec3 random_unit(Rng& rng) { return Vec3(rng.normal(), rng.normal(), rng.normal()).normalized(); }

std::vector<Instance> make_instances(int m, std::size_t count, std::uint64_t seed) {
  Rng rng(seed);
  const AegisParams params;
  std::vector<Instance> out;
  for (std::size_t i = 0; i < count; ++i) {
    Instance s;
    s.eef_pos = Vec3(rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(0.9, 1.2));
    s.rotation = random_rotation(rng);
    const Vec3 p1 = s.eef_pos + s.rotation * params.eef_offset;
    Vec3 first = Vec3::UnitX();
    for (int j = 0; j < m; ++j) {
      const Vec3 dir = random_unit(rng);
      if (j == 0) first = dir;
      s.obstacles.push_back(Ellipsoid{p1 + rng.uniform(0.16, 0.45) * dir,
                                      Vec3(rng.uniform(0.02, 0.1), rng.uniform(0.02, 0.1), rng.uniform(0.02, 0.1)),
                                      random_rotation(rng)});
    }
    for (int k = 0; k < 7; ++k) s.nominal[k] = rng.uniform(-1.0, 1.0);
    s.nominal.head<3>() = rng.uniform(0.2, 1.0) * (first + 0.4 * random_unit(rng)).normalized();
    out.push_back(std::move(s));
  }
  return out;
}

double timer_overhead_ns() {
  using clock = std::chrono::steady_clock;
  std::vector<double> s(20000);
  for (auto& v : s) {
    const auto t0 = clock::now();
    const auto t1 = clock::now();
    v = std::chrono::duration<double, std::nano>(t1 - t0).count();
  }
  std::nth_element(s.begin(), s.begin() + static_cast<std::ptrdiff_t>(s.size() / 2), s.end());
  return s[s.size() / 2];
}

double percentile(std::vector<double>& v, double q) {
  const auto k = static_cast<std::ptrdiff_t>(q * static_cast<double>(v.size() - 1));
  std::nth_element(v.begin(), v.begin() + k, v.end());
  return v[static_cast<std::size_t>(k)];
}

template <bool kPercentiles>
void run(benchmark::State& state, AegisParams params) {
  const int m = static_cast<int>(state.range(0));
  constexpr std::size_t kPool = 256;
  const auto instances = make_instances(m, kPool, 42 + static_cast<std::uint64_t>(m));
  params.selection = AegisSelection::most_critical;  // every obstacle may be the constrained one
  std::vector<AegisShield> shields(kPool, AegisShield(params));
  std::vector<AegisContext> ctx(kPool);
  for (std::size_t i = 0; i < kPool; ++i) {
    ctx[i] = AegisContext{instances[i].eef_pos, instances[i].rotation, instances[i].obstacles};
    shields[i].reset(ctx[i]);
  }
  std::vector<double> samples;
  if constexpr (kPercentiles) samples.reserve(1u << 22);
  std::size_t i = 0, projected = 0, calls = 0;
  for (auto _ : state) {
    if constexpr (kPercentiles) {
      const auto t0 = std::chrono::steady_clock::now();
      const auto p = shields[i].propose(ctx[i], instances[i].nominal);
      const auto t1 = std::chrono::steady_clock::now();
      benchmark::DoNotOptimize(p);
      if (samples.size() < samples.capacity()) samples.push_back(std::chrono::duration<double, std::nano>(t1 - t0).count());
      projected += p.status == AegisStatus::projected ? 1 : 0;
    } else {
      const auto p = shields[i].propose(ctx[i], instances[i].nominal);
      benchmark::DoNotOptimize(p);
      projected += p.status == AegisStatus::projected ? 1 : 0;
    }
    ++calls;
    i = (i + 1) % kPool;
  }
  state.counters["active_frac"] = static_cast<double>(projected) / static_cast<double>(std::max<std::size_t>(calls, 1));
  if constexpr (kPercentiles) {
    if (!samples.empty()) {
      const double overhead = timer_overhead_ns();
      state.counters["p50_ns"] = percentile(samples, 0.50) - overhead;
      state.counters["p99_ns"] = percentile(samples, 0.99) - overhead;
      state.counters["timer_ns"] = overhead;
    }
  }
}

void BM_AegisStep_Full(benchmark::State& state) { run<false>(state, AegisParams{}); }
void BM_AegisStep_Translational(benchmark::State& state) {
  AegisParams p;
  p.variant = AegisVariant::translational;
  run<false>(state, p);
}
void BM_AegisStepPercentiles_Full(benchmark::State& state) { run<true>(state, AegisParams{}); }
void BM_AegisStepPercentiles_Translational(benchmark::State& state) {
  AegisParams p;
  p.variant = AegisVariant::translational;
  run<true>(state, p);
}

}  // namespace

BENCHMARK(BM_AegisStep_Full)->Arg(1)->Arg(2)->Arg(4)->Arg(8)->Arg(16);
BENCHMARK(BM_AegisStep_Translational)->Arg(1)->Arg(2)->Arg(4)->Arg(8)->Arg(16);
BENCHMARK(BM_AegisStepPercentiles_Full)->Arg(1)->Arg(2)->Arg(4)->Arg(8)->Arg(16);
BENCHMARK(BM_AegisStepPercentiles_Translational)->Arg(1)->Arg(2)->Arg(4)->Arg(8)->Arg(16);

// ns per FCL-shape barrier evaluation, closed form and FCL path, for m = 1, 2, 4, 8, 16 obstacles
// (one call = evaluate all m barriers at one end-effector position). Random CBF-like instances:
// obstacles within 0.4 m of the workspace centre, query points with the smallest clearance h in
// [−0.02, 0.3] m (slight overlap allowed, sphere centre outside every shape).
//  - BM_ShapeBarrier: Google Benchmark's own time per call (report medians over repetitions);
//  - BM_ShapeBarrierPercentiles: per-call steady_clock samples, p50_ns / p99_ns counters with the
//    timer's own cost subtracted.
// Run: bench_geometry --benchmark_repetitions=5 --benchmark_report_aggregates_only=true
#include <benchmark/benchmark.h>

#include <Eigen/Geometry>

#include <algorithm>
#include <chrono>
#include <cstddef>
#include <memory>
#include <vector>

#include "failbank/core/rng.hpp"
#include "failbank/geometry/fcl.hpp"

namespace {

using failbank::Mat3;
using failbank::Rng;
using failbank::Vec3;
using namespace failbank::geometry;

enum Shape : int { kBox = 0, kCapsule = 1, kCylinder = 2, kConvex = 3, kEllipsoid = 4 };

std::shared_ptr<fcl::Convexd> box_convex(const Vec3& side) {
  const Vec3 h = 0.5 * side;
  auto v = std::make_shared<std::vector<Vec3>>();
  for (int i = 0; i < 8; ++i) v->push_back(Vec3((i & 1) ? h.x() : -h.x(), (i & 2) ? h.y() : -h.y(), (i & 4) ? h.z() : -h.z()));
  auto f = std::make_shared<std::vector<int>>(
      std::vector<int>{4, 0, 2, 3, 1, 4, 4, 5, 7, 6, 4, 0, 1, 5, 4, 4, 2, 6, 7, 3, 4, 0, 4, 6, 2, 4, 1, 3, 7, 5});
  return std::make_shared<fcl::Convexd>(v, 6, f);
}

std::shared_ptr<fcl::CollisionGeometryd> make_shape(int kind, Rng& rng) {
  switch (kind) {
    case kBox: return std::make_shared<fcl::Boxd>(rng.uniform(0.05, 0.2), rng.uniform(0.05, 0.2), rng.uniform(0.05, 0.2));
    case kCapsule: return std::make_shared<fcl::Capsuled>(rng.uniform(0.02, 0.06), rng.uniform(0.05, 0.2));
    case kCylinder: return std::make_shared<fcl::Cylinderd>(rng.uniform(0.02, 0.06), rng.uniform(0.05, 0.2));
    case kConvex: return box_convex(Vec3(rng.uniform(0.05, 0.2), rng.uniform(0.05, 0.2), rng.uniform(0.05, 0.2)));
    default: return std::make_shared<fcl::Ellipsoidd>(rng.uniform(0.03, 0.1), rng.uniform(0.03, 0.1), rng.uniform(0.03, 0.1));
  }
}

struct Scene {
  std::vector<ShapeBarrier> barriers;
  std::vector<Vec3> queries;
};

Scene make_scene(int kind, int m, DistanceMethod method, std::uint64_t seed) {
  Rng rng(seed);
  Scene s;
  for (int j = 0; j < m; ++j) {
    fcl::Transform3d tf = fcl::Transform3d::Identity();
    Eigen::Quaterniond q(rng.normal(), rng.normal(), rng.normal(), rng.normal());
    tf.linear() = q.normalized().toRotationMatrix();
    tf.translation() = Vec3(rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), rng.uniform(0.6, 1.4));
    s.barriers.emplace_back(make_shape(kind, rng), tf, ShapeBarrierParams{0.03, 0.02, method});
  }
  while (s.queries.size() < 256) {
    const Vec3 x(rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(0.4, 1.6));
    double min_h = 1e9, min_centre = 1e9;
    for (const auto& b : s.barriers) {
      const auto v = b.evaluate(x);
      min_h = std::min(min_h, v.h);
      min_centre = std::min(min_centre, v.distance + 0.03);
    }
    if (min_h >= -0.02 && min_h <= 0.3 && min_centre > 0.0) s.queries.push_back(x);
  }
  return s;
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

double evaluate_all(const Scene& s, const Vec3& x) {
  double min_h = 1e9;
  for (const auto& b : s.barriers) {
    const auto v = b.evaluate(x);
    benchmark::DoNotOptimize(v.grad);
    min_h = std::min(min_h, v.h);
  }
  return min_h;
}

template <bool kPercentiles>
void run(benchmark::State& state) {
  const int kind = static_cast<int>(state.range(0));
  const auto method = state.range(1) == 0 ? DistanceMethod::automatic : DistanceMethod::fcl_only;
  const int m = static_cast<int>(state.range(2));
  const Scene s = make_scene(kind, m, method, 7 + static_cast<std::uint64_t>(m * 10 + kind));
  std::vector<double> samples;
  if constexpr (kPercentiles) samples.reserve(1u << 22);
  std::size_t i = 0;
  for (auto _ : state) {
    if constexpr (kPercentiles) {
      const auto t0 = std::chrono::steady_clock::now();
      const double h = evaluate_all(s, s.queries[i]);
      const auto t1 = std::chrono::steady_clock::now();
      benchmark::DoNotOptimize(h);
      if (samples.size() < samples.capacity()) samples.push_back(std::chrono::duration<double, std::nano>(t1 - t0).count());
    } else {
      benchmark::DoNotOptimize(evaluate_all(s, s.queries[i]));
    }
    i = (i + 1) % s.queries.size();
  }
  state.counters["closed_form"] = s.barriers.front().closed_form() ? 1.0 : 0.0;
  if constexpr (kPercentiles) {
    if (!samples.empty()) {
      const double overhead = timer_overhead_ns();
      state.counters["p50_ns"] = percentile(samples, 0.50) - overhead;
      state.counters["p99_ns"] = percentile(samples, 0.99) - overhead;
      state.counters["timer_ns"] = overhead;
    }
  }
}

void BM_ShapeBarrier(benchmark::State& state) { run<false>(state); }
void BM_ShapeBarrierPercentiles(benchmark::State& state) { run<true>(state); }

// Args: shape (0 box, 1 capsule, 2 cylinder, 3 convex mesh, 4 ellipsoid), method (0 automatic:
// closed form where available, 1 FCL only), m.
void shape_args(benchmark::internal::Benchmark* b) {
  b->ArgNames({"shape", "fcl", "m"});
  for (int m : {1, 2, 4, 8, 16}) {
    for (int kind : {kBox, kCapsule, kCylinder}) {
      b->Args({kind, 0, m});
      b->Args({kind, 1, m});
    }
    b->Args({kConvex, 1, m});
    b->Args({kEllipsoid, 1, m});
  }
}

}  // namespace

BENCHMARK(BM_ShapeBarrier)->Apply(shape_args);
BENCHMARK(BM_ShapeBarrierPercentiles)->Apply(shape_args);

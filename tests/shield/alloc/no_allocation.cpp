// Proves that a projection allocates nothing: every global operator new in this executable counts,
// and the count must not move across thousands of projections (feasible, infeasible, invalid).
#include <catch2/catch.hpp>

#include <array>
#include <atomic>
#include <cstdlib>
#include <new>

#include "failbank/core/rng.hpp"
#include "failbank/shield/active_set_qp.hpp"
#include "failbank/shield/cbf_qp_instances.hpp"
#include "failbank/shield/dense_qp.hpp"
#include "failbank/shield/exact_projection.hpp"
#include "failbank/shield/sequential_projection.hpp"
#include "failbank/shield/sphere_barrier.hpp"
#include "failbank/shield/ellipsoid_barrier.hpp"

#include "../../support/counting_new.hpp"  // counts every global operator new in this executable

using namespace failbank;
using namespace failbank::shield;

TEST_CASE("The allocation counter sees heap allocations", "[shield][alloc]") {
  const long before = g_allocations.load();
  auto* p = new std::array<double, 64>();
  const long after = g_allocations.load();
  delete p;
  REQUIRE(after == before + 1);
}

TEST_CASE("Barrier evaluation and both projections allocate nothing", "[shield][alloc]") {
  constexpr int kMax = 16;
  Rng rng(1);
  // Everything that may allocate is built before the counter is read.
  auto* solver = new ActiveSetQp3<kMax>();
  auto* problem = new CbfQpProblem<kMax>();
  auto* solution = new CbfQpSolution<kMax>();
  auto* exact = new ExactProjection<ActiveSetQp3<kMax>>();
  const SequentialProjection seq;
  const CbfConfig cfg;
  std::array<BarrierValue, kMax> values{};
  int infeasible = 0, projected = 0;

  const long before = g_allocations.load();
  for (int trial = 0; trial < 5000; ++trial) {
    const int m = 1 + trial % kMax;
    CbfQpInstanceOptions opt;
    if (trial % 5 == 0) opt.h_min = -0.5;  // infeasible instances take the least-violation path
    random_cbf_qp(rng, m, *problem, opt);
    if (solver->solve(*problem, *solution) == QpStatus::infeasible) ++infeasible;
    // Barrier values from both barrier kinds, then both projections on them.
    const Vec3 x(rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2));
    for (int j = 0; j < m; ++j) {
      const Ellipsoid e = Ellipsoid::sphere(Vec3(rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2)), 0.04);
      values[static_cast<std::size_t>(j)] = (j % 2 == 0) ? SphereDistanceBarrier::make(e, cfg).evaluate(x)
                                                         : EllipsoidQuadraticBarrier::make(e, cfg).evaluate(x);
    }
    const std::span<const BarrierValue> span(values.data(), static_cast<std::size_t>(m));
    const ProjectionResult r = exact->project(problem->u, span, cfg);
    projected += r.status == ProjectionStatus::projected ? 1 : 0;
    (void)seq.project(problem->u, span, cfg);
  }
  problem->u = Vec3(std::nan(""), 0, 0);  // and the invalid-input path
  (void)solver->solve(*problem, *solution);
  const long after = g_allocations.load();

  delete exact;
  delete solution;
  delete problem;
  delete solver;
  REQUIRE(after == before);
  REQUIRE(infeasible > 50);
  REQUIRE(projected > 1000);
}

TEST_CASE("The N-dimensional QP allocates nothing (compile-time and run-time dimension)", "[shield][alloc]") {
  constexpr int kMax = 16;
  Rng rng(2);
  auto* fixed = new DenseActiveSetQp<7, kMax>();
  auto* dynamic = new DynamicActiveSetQp<kMax, 8>();
  auto* p = new DenseCbfQpProblem<7, kMax>();
  auto* q = new DynamicCbfQpProblem<kMax, 8>();
  auto* s = new DenseCbfQpSolution<7, kMax>();
  auto* t = new DynamicCbfQpSolution<kMax, 8>();
  int infeasible = 0;
  const long before = g_allocations.load();
  for (int trial = 0; trial < 3000; ++trial) {
    CbfQpInstanceOptions opt;
    if (trial % 5 == 0) opt.h_min = -0.5;
    random_dense_cbf_qp(rng, 7, 1 + trial % kMax, *p, opt);
    random_dense_cbf_qp(rng, 1 + trial % 8, 1 + trial % kMax, *q, opt);
    infeasible += fixed->solve(*p, *s) == QpStatus::infeasible ? 1 : 0;
    infeasible += dynamic->solve(*q, *t) == QpStatus::infeasible ? 1 : 0;
  }
  p->u[0] = std::nan("");
  (void)fixed->solve(*p, *s);
  const long after = g_allocations.load();
  delete t;
  delete s;
  delete q;
  delete p;
  delete dynamic;
  delete fixed;
  REQUIRE(after == before);
  REQUIRE(infeasible > 50);
}

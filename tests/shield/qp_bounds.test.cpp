// Per-variable bounds |v_i| ≤ T_i (DenseCbfQpProblem::set_bounds: joint-velocity limits): the
// R³ solver against the brute-force oracle, the dense solvers' KKT conditions, equal T_i giving
// exactly the scalar-bound answer, and bad bounds refused.
#include <catch2/catch.hpp>

#include <cmath>
#include <limits>
#include <string>

#include "failbank/core/rng.hpp"
#include "failbank/shield/active_set_qp.hpp"
#include "failbank/shield/brute_force_qp.hpp"
#include "failbank/shield/cbf_qp_instances.hpp"
#include "failbank/shield/dense_qp.hpp"
#include "qp_kkt.hpp"

using namespace failbank;
using namespace failbank::shield;
using failbank::shield::qp_test::kkt_failure;

namespace {
constexpr int kBoundsMax = 16;

CbfQpInstanceOptions bounds_mix(int trial) {
  CbfQpInstanceOptions opt;
  if (trial % 5 == 3) {
    opt.h_min = -0.5;
    opt.h_max = 0.05;
  } else if (trial % 5 == 4) {
    opt.scale_min = 0.05;
    opt.scale_max = 40.0;
  }
  return opt;
}
}  // namespace

TEST_CASE("ActiveSetQp3 with per-axis bounds matches the brute-force oracle and KKT", "[shield][qp][bounds]") {
  Rng rng(0xB0B);
  ActiveSetQp3<kBoundsMax> qp;
  BruteForceQp3<kBoundsMax> oracle;
  CbfQpProblem<kBoundsMax> p;
  CbfQpSolution<kBoundsMax> a, b;
  int infeasible = 0, clipped_unequal = 0;
  for (int trial = 0; trial < 3000; ++trial) {
    random_cbf_qp(rng, 1 + static_cast<int>(rng.uniform_index(kBoundsMax)), p, bounds_mix(trial));
    const Vec3 t(rng.uniform(0.05, 1.5), rng.uniform(0.05, 1.5), rng.uniform(0.05, 1.5));
    REQUIRE(p.set_bounds(t));
    const QpStatus sa = qp.solve(p, a);
    const QpStatus sb = oracle.solve(p, b);
    INFO("trial " << trial);
    REQUIRE(sa != QpStatus::invalid_input);
    CHECK(sa == sb);
    CHECK(kkt_failure(p, a, 1e-9).empty());
    if (sa == QpStatus::optimal) {
      CHECK((a.v - b.v).norm() <= 1e-9);
    } else {
      ++infeasible;
      CHECK(std::abs(a.violation - b.violation) <= 1e-9);
    }
    for (int i = 0; i < 3; ++i) CHECK(std::abs(a.v[i]) <= t[i] + 1e-9);  // as the KKT check: rounding of the steps
    clipped_unequal += (std::abs(a.v.x()) == t.x() && t.x() < t.maxCoeff()) ? 1 : 0;
  }
  CHECK(infeasible > 50);
  CHECK(clipped_unequal > 50);  // the smaller bounds are really the ones that bind
}

TEST_CASE("Equal per-axis bounds give the scalar bound's answer bit for bit", "[shield][qp][bounds]") {
  Rng rng(0xB0C);
  ActiveSetQp3<kBoundsMax> qp;
  DenseActiveSetQp<6, kBoundsMax> dense;
  CbfQpProblem<kBoundsMax> p;
  CbfQpSolution<kBoundsMax> a, b;
  DenseCbfQpProblem<6, kBoundsMax> q;
  DenseCbfQpSolution<6, kBoundsMax> c, d;
  for (int trial = 0; trial < 2000; ++trial) {
    random_cbf_qp(rng, 1 + static_cast<int>(rng.uniform_index(kBoundsMax)), p, bounds_mix(trial));
    qp.solve(p, a);
    CbfQpProblem<kBoundsMax> pp = p;
    pp.set_bounds(Vec3::Constant(p.bound));
    qp.solve(pp, b);
    INFO("trial " << trial);
    CHECK(a.status == b.status);
    CHECK(a.v == b.v);
    CHECK(a.violation == b.violation);
    CHECK(a.box_multiplier == b.box_multiplier);
    random_dense_cbf_qp(rng, 6, 1 + static_cast<int>(rng.uniform_index(kBoundsMax)), q, bounds_mix(trial));
    dense.solve(q, c);
    DenseCbfQpProblem<6, kBoundsMax> qq = q;
    qq.set_bounds(DenseCbfQpProblem<6, kBoundsMax>::Vector::Constant(q.bound));
    dense.solve(qq, d);
    CHECK(c.v == d.v);
    CHECK(c.violation == d.violation);
  }
}

TEST_CASE("Dense solvers with per-variable bounds meet KKT", "[shield][qp][bounds]") {
  Rng rng(0xB0D);
  DenseActiveSetQp<7, kBoundsMax> qp;
  DynamicActiveSetQp<kBoundsMax, 8> dyn;
  DenseCbfQpProblem<7, kBoundsMax> p;
  DenseCbfQpSolution<7, kBoundsMax> s;
  DynamicCbfQpProblem<kBoundsMax, 8> dp;
  DynamicCbfQpSolution<kBoundsMax, 8> ds;
  int infeasible = 0;
  for (int trial = 0; trial < 2000; ++trial) {
    random_dense_cbf_qp(rng, 7, 1 + static_cast<int>(rng.uniform_index(kBoundsMax)), p, bounds_mix(trial));
    DenseCbfQpProblem<7, kBoundsMax>::Vector t;
    for (int i = 0; i < 7; ++i) t[i] = rng.uniform(0.05, 1.5);
    p.set_bounds(t);
    const QpStatus st = qp.solve(p, s);
    INFO("trial " << trial);
    REQUIRE(st != QpStatus::invalid_input);
    CHECK(kkt_failure(p, s, 1e-9).empty());
    infeasible += st == QpStatus::infeasible ? 1 : 0;
    // the same problem at run-time dimension
    dp.resize(7);
    dp.u = p.u;
    for (int j = 0; j < p.count; ++j) dp.add(p.normal[static_cast<std::size_t>(j)], p.rhs[static_cast<std::size_t>(j)]);
    dp.set_bounds(t);
    REQUIRE(dyn.solve(dp, ds) == st);
    CHECK((ds.v - s.v).norm() <= 1e-6);  // same algorithm, other Eigen kernels: near-degenerate sets differ by rounding
  }
  CHECK(infeasible > 50);
}

TEST_CASE("Bad per-variable bounds are invalid_input", "[shield][qp][bounds]") {
  ActiveSetQp3<kBoundsMax> qp;
  BruteForceQp3<kBoundsMax> oracle;
  DenseActiveSetQp<4, kBoundsMax> dense;
  CbfQpProblem<kBoundsMax> p;
  CbfQpSolution<kBoundsMax> s;
  p.add(Vec3::UnitX(), 0.1);
  for (double bad : {0.0, -1.0, std::numeric_limits<double>::infinity(), std::numeric_limits<double>::quiet_NaN()}) {
    p.set_bounds(Vec3(1.0, bad, 1.0));
    CHECK(qp.solve(p, s) == QpStatus::invalid_input);
    CHECK(s.v == Vec3::Zero());
    CHECK(oracle.solve(p, s) == QpStatus::invalid_input);
    DenseCbfQpProblem<4, kBoundsMax> q;
    q.set_bounds(Eigen::Vector4d(1.0, 1.0, bad, 1.0));
    DenseCbfQpSolution<4, kBoundsMax> d;
    CHECK(dense.solve(q, d) == QpStatus::invalid_input);
  }
  // set_bounds refuses a wrong size; set_bound goes back to one bound.
  DynamicCbfQpProblem<kBoundsMax, 8> dp;
  dp.resize(5);
  CHECK_FALSE(dp.set_bounds(Eigen::Vector3d::Ones()));
  CHECK_FALSE(dp.per_variable_bound);
  CHECK(dp.set_bounds(Eigen::VectorXd::Constant(5, 0.5)));
  CHECK(dp.bound_of(4) == 0.5);
  dp.set_bound(2.0);
  CHECK(dp.bound_of(4) == 2.0);
}

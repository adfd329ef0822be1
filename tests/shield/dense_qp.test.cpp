#include <catch2/catch.hpp>

#include <cmath>
#include <limits>
#include <string>
#include <type_traits>

#include "failbank/core/concepts.hpp"
#include "failbank/core/rng.hpp"
#include "failbank/shield/active_set_qp.hpp"
#include "failbank/shield/cbf_qp_instances.hpp"
#include "failbank/shield/dense_qp.hpp"
#include "failbank/shield/exact_projection.hpp"
#include "qp_kkt.hpp"

using namespace failbank;
using namespace failbank::shield;
using failbank::shield::qp_test::kkt_failure;

namespace {

constexpr int kDenseMax = 16;

static_assert(QpSolver<DenseActiveSetQp<6, kDenseMax>>);
static_assert(QpSolver<DynamicActiveSetQp<kDenseMax, 8>>);
static_assert(CbfQpSolver<DenseActiveSetQp<3, kDenseMax>>);  // the generic solver plugs into ExactProjection
// N = 3 is today's solver itself: same results bit for bit, same speed.
static_assert(std::is_same_v<ActiveSetQp<3, kDenseMax>, ActiveSetQp3<kDenseMax>>);
static_assert(std::is_same_v<ActiveSetQp<7, kDenseMax>, DenseActiveSetQp<7, kDenseMax>>);

// The instance mix of the R³ tests (qp.test.cpp): 8 in 10 the benchmark distribution, 1 in 10
// with more violated rows (infeasible sets), 1 in 10 with non-unit gradients.
CbfQpInstanceOptions mix(int trial) {
  CbfQpInstanceOptions opt;
  const int kind = trial % 10;
  if (kind == 8) {
    opt.h_min = -0.5;
    opt.h_max = 0.05;
  } else if (kind == 9) {
    opt.scale_min = 0.05;
    opt.scale_max = 40.0;
    opt.h_min = -0.2;
  }
  return opt;
}

// Row j of p with its rhs lowered by delta·‖g_j‖ (the relaxation the violation refers to).
template <class P>
P relaxed(const P& p, double delta) {
  P q = p;
  for (int j = 0; j < p.count; ++j) q.rhs[static_cast<std::size_t>(j)] -= delta * p.normal[static_cast<std::size_t>(j)].norm();
  return q;
}

// KKT on 10⁴ instances of dimension dim; for infeasible ones also that δ* is minimal (the
// problem relaxed by δ*(1 − 1e-6) − 1e-9 is still infeasible) and sufficient.
template <class Solver>
void kkt_sweep(int dim, std::uint64_t seed, int min_infeasible) {
  Rng rng(seed);
  Solver qp;
  typename Solver::Problem p;
  typename Solver::Solution s, t;
  int infeasible = 0, active = 0, failures = 0;
  for (int trial = 0; trial < 10000; ++trial) {
    const int m = 1 + static_cast<int>(rng.uniform_index(kDenseMax));
    random_dense_cbf_qp(rng, dim, m, p, mix(trial));
    const QpStatus st = qp.solve(p, s);
    std::string why = st == QpStatus::invalid_input ? std::string("invalid_input") : kkt_failure(p, s, 1e-9);
    if (st == QpStatus::infeasible) {
      ++infeasible;
      if (!(s.violation > 0.0)) why += "infeasible with zero violation; ";
      const double below = s.violation * (1.0 - 1e-6) - 1e-9;
      if (below > 0.0 && qp.solve(relaxed(p, below), t) != QpStatus::infeasible) why += "violation not minimal; ";
      if (qp.solve(relaxed(p, s.violation * (1.0 + 1e-9) + 1e-12), t) != QpStatus::optimal) why += "violation not enough; ";
    } else if (s.violation != 0.0) {
      why += "optimal with a violation; ";
    }
    active += s.active_count > 0 ? 1 : 0;
    if (!why.empty() && ++failures <= 5) FAIL_CHECK("dim " << dim << " trial " << trial << " m " << m << " " << why);
  }
  REQUIRE(failures == 0);
  REQUIRE(infeasible >= min_infeasible);
  REQUIRE(active >= 5000);
}

}  // namespace

TEST_CASE("Dense QP meets KKT on 10000 random instances for N = 3, 6, 7 and a run-time N", "[shield][qp][dense]") {
  SECTION("N = 3 (generic code)") { kkt_sweep<DenseActiveSetQp<3, kDenseMax>>(3, 301, 50); }
  SECTION("N = 6") { kkt_sweep<DenseActiveSetQp<6, kDenseMax>>(6, 601, 50); }
  SECTION("N = 7") { kkt_sweep<DenseActiveSetQp<7, kDenseMax>>(7, 701, 50); }
  SECTION("run-time N = 5") { kkt_sweep<DynamicActiveSetQp<kDenseMax, 8>>(5, 501, 50); }
}

TEST_CASE("ActiveSetQp<3> reproduces ActiveSetQp3 bit for bit and the generic code agrees to 1e-9",
          "[shield][qp][dense]") {
  // Today's 10⁴-instance set (qp.test.cpp's seed and mix). ActiveSetQp<3> is ActiveSetQp3 (static_assert
  // above), run here through the N-generic name; DenseActiveSetQp<3> is the generic algorithm.
  Rng rng(20261214);
  ActiveSetQp3<kDenseMax> today;
  ActiveSetQp<3, kDenseMax> via_generic_name;
  DenseActiveSetQp<3, kDenseMax> generic;
  CbfQpProblem<kDenseMax> p;
  CbfQpSolution<kDenseMax> a, b, c;
  int identical = 0, close = 0, infeasible = 0;
  for (int trial = 0; trial < 10000; ++trial) {
    const int m = 1 + static_cast<int>(rng.uniform_index(16));
    random_cbf_qp(rng, m, p, mix(trial));
    const QpStatus sa = today.solve(p, a);
    const QpStatus sb = via_generic_name.solve(p, b);
    bool same = sa == sb && a.v == b.v && a.violation == b.violation && a.active_count == b.active_count &&
                a.box_multiplier == b.box_multiplier && a.iterations == b.iterations;
    for (int j = 0; j < m; ++j) same = same && a.multiplier[static_cast<std::size_t>(j)] == b.multiplier[static_cast<std::size_t>(j)];
    identical += same ? 1 : 0;
    const QpStatus sc = generic.solve(p, c);
    bool agree = sc == sa && std::abs(c.violation - a.violation) <= 1e-9 && kkt_failure(p, c, 1e-9).empty();
    if (sa == QpStatus::optimal) {
      agree = agree && (c.v - a.v).norm() <= 1e-9;
    } else {
      ++infeasible;  // δ is compared above; qp.test.cpp checks ActiveSetQp3's δ against BruteForceQp3 on this same set
    }
    if (!agree) FAIL_CHECK("trial " << trial << " m " << m << " " << to_string(sa) << "/" << to_string(sc) << " v "
                                    << a.v.transpose() << " vs " << c.v.transpose() << " violation " << a.violation
                                    << " vs " << c.violation);
    close += agree ? 1 : 0;
  }
  REQUIRE(identical == 10000);
  REQUIRE(close == 10000);
  REQUIRE(infeasible >= 50);
}

TEST_CASE("Run-time dimension agrees with the compile-time one", "[shield][qp][dense]") {
  Rng rng(77);
  DenseActiveSetQp<7, kDenseMax> fixed;
  DynamicActiveSetQp<kDenseMax, 8> dynamic;
  DenseCbfQpProblem<7, kDenseMax> p;
  DynamicCbfQpProblem<kDenseMax, 8> q;
  DenseCbfQpSolution<7, kDenseMax> s;
  DynamicCbfQpSolution<kDenseMax, 8> t;
  for (int trial = 0; trial < 2000; ++trial) {
    const int m = 1 + trial % kDenseMax;
    random_dense_cbf_qp(rng, 7, m, p, mix(trial));
    REQUIRE(q.resize(7));
    q.u = p.u;
    q.bound = p.bound;
    for (int j = 0; j < m; ++j) REQUIRE(q.add(p.normal[static_cast<std::size_t>(j)], p.rhs[static_cast<std::size_t>(j)]));
    REQUIRE(fixed.solve(p, s) == dynamic.solve(q, t));
    // Eigen vectorises the two storage kinds differently: rounding, not bits, may differ.
    INFO("trial " << trial << " " << to_string(s.status) << " |dv| " << (s.v - t.v).norm());
    REQUIRE((s.v - t.v).norm() <= 1e-9);
    REQUIRE(std::abs(s.violation - t.violation) <= 1e-12);
  }
}

TEST_CASE("Dense QP: infeasible sets give the least violation, never NaN", "[shield][qp][dense]") {
  DenseActiveSetQp<7, kDenseMax> qp;
  DenseCbfQpProblem<7, kDenseMax> p;
  DenseCbfQpSolution<7, kDenseMax> s;
  using V = DenseCbfQpProblem<7, kDenseMax>::Vector;
  p.u = V::Constant(0.3);
  p.u[0] = 0.9;
  p.add(V::Unit(0), 0.5);
  p.add(-V::Unit(0), 0.5);
  REQUIRE(qp.solve(p, s) == QpStatus::infeasible);
  REQUIRE(s.violation == Approx(0.5).margin(1e-12));
  REQUIRE(s.v[0] == Approx(0.0).margin(1e-12));
  REQUIRE(s.v[4] == Approx(0.3));
  REQUIRE(kkt_failure(p, s, 1e-12).empty());
  // More than the box allows along a diagonal: Σ v_i/√7 ≥ 3 with |v_i| ≤ 1 (best √7 ≈ 2.6458).
  p.clear();
  p.add(V::Constant(1.0 / std::sqrt(7.0)), 3.0);
  REQUIRE(qp.solve(p, s) == QpStatus::infeasible);
  REQUIRE(s.violation == Approx(3.0 - std::sqrt(7.0)).margin(1e-12));
  REQUIRE((s.v - V::Ones()).norm() <= 1e-12);
  // Zero rows: b > 0 cannot be met (violation ≥ b), b ≤ 0 always holds.
  p.clear();
  p.add(V::Zero(), 0.25);
  p.add(V::Unit(2), -0.1);
  REQUIRE(qp.solve(p, s) == QpStatus::infeasible);
  REQUIRE(s.violation == Approx(0.25));
  REQUIRE((s.v - p.u).norm() <= 1e-15);
  p.clear();
  p.add(V::Zero(), -0.25);
  REQUIRE(qp.solve(p, s) == QpStatus::optimal);
  REQUIRE(s.v == p.u);
}

TEST_CASE("Dense QP refuses NaN, Inf, bad bounds and wrong sizes with invalid_input and v = 0", "[shield][qp][dense]") {
  DenseActiveSetQp<6, kDenseMax> qp;
  DenseCbfQpProblem<6, kDenseMax> p;
  DenseCbfQpSolution<6, kDenseMax> s;
  using V = DenseCbfQpProblem<6, kDenseMax>::Vector;
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const double inf = std::numeric_limits<double>::infinity();
  auto expect_invalid = [&] {
    REQUIRE(qp.solve(p, s) == QpStatus::invalid_input);
    REQUIRE(s.v.allFinite());
    REQUIRE(s.v.isZero(0.0));
  };
  p.add(V::Unit(1), 0.0);
  p.u[3] = nan;
  expect_invalid();
  p.u[3] = inf;
  expect_invalid();
  p.u[3] = 0.0;
  p.normal[0][5] = -inf;
  expect_invalid();
  p.normal[0] = V::Unit(1);
  p.rhs[0] = nan;
  expect_invalid();
  p.rhs[0] = inf;
  expect_invalid();
  p.rhs[0] = 0.0;
  for (double bad : {0.0, -1.0, nan, inf}) {
    p.bound = bad;
    expect_invalid();
  }
  p.bound = 1.0;
  REQUIRE(qp.solve(p, s) == QpStatus::optimal);

  DynamicActiveSetQp<kDenseMax, 8> dq;
  DynamicCbfQpProblem<kDenseMax, 8> q;
  DynamicCbfQpSolution<kDenseMax, 8> t;
  REQUIRE(dq.solve(q, t) == QpStatus::invalid_input);  // never resized: dimension 0
  REQUIRE_FALSE(q.resize(9));                          // above MaxDim
  REQUIRE(q.resize(4));
  REQUIRE_FALSE(q.add(V::Unit(0), 0.0));  // a 6-vector row in a 4-D problem
  REQUIRE(q.count == 0);
  REQUIRE(q.add(Eigen::Vector4d::UnitX(), 0.2));
  REQUIRE(dq.solve(q, t) == QpStatus::optimal);
  REQUIRE(t.v[0] == Approx(0.2));
  q.normal[0].setOnes(3);  // a row resized behind the problem's back
  REQUIRE(dq.solve(q, t) == QpStatus::invalid_input);
  REQUIRE(t.v.size() == 4);
  REQUIRE(t.v.isZero(0.0));
}

TEST_CASE("Dense QP is scale-aware: huge and tiny problems solve like unit ones", "[shield][qp][dense]") {
  Rng rng(9);
  DenseActiveSetQp<7, kDenseMax> qp;
  DenseCbfQpProblem<7, kDenseMax> p;
  DenseCbfQpSolution<7, kDenseMax> s, t;
  int checked = 0;
  for (int trial = 0; trial < 300; ++trial) {
    random_dense_cbf_qp(rng, 7, 1 + trial % kDenseMax, p, mix(trial));
    REQUIRE(qp.solve(p, s) != QpStatus::invalid_input);
    for (double k : {1e-100, 1e-30, 1e30, 1e100}) {
      // v scales with u, b and T; a row multiplied by a positive factor is the same half-space
      // (1e170: ‖g‖² overflows, ‖g‖ does not; rows stay above zero_row_norm).
      DenseCbfQpProblem<7, kDenseMax> q = p;
      q.u *= k;
      q.bound *= k;
      for (int j = 0; j < q.count; ++j) {
        const double row = (j % 2 == 0) ? 1e170 : 1e-6;
        q.normal[static_cast<std::size_t>(j)] *= row;
        q.rhs[static_cast<std::size_t>(j)] *= row * k;
      }
      REQUIRE(qp.solve(q, t) == s.status);
      REQUIRE(t.v.allFinite());
      REQUIRE((t.v / k - s.v).norm() <= 1e-9);
      REQUIRE(std::abs(t.violation / k - s.violation) <= 1e-9);
      ++checked;
    }
  }
  REQUIRE(checked == 1200);
}

TEST_CASE("ExactProjection runs on the generic solver at N = 3", "[shield][qp][dense]") {
  ExactProjection<DenseActiveSetQp<3, kDenseMax>> generic;
  ExactProjection<ActiveSetQp3<kDenseMax>> today;
  CbfConfig cfg;
  const BarrierValue values[] = {{0.05, Vec3(1, 0, 0)}, {-0.01, Vec3(0, 0.6, 0.8)}};
  const Vec3 u(-0.8, -0.5, 0.1);
  const ProjectionResult a = generic.project(u, values, cfg);
  const ProjectionResult b = today.project(u, values, cfg);
  REQUIRE(a.status == b.status);
  REQUIRE(a.status == ProjectionStatus::projected);
  REQUIRE((a.translation - b.translation).norm() <= 1e-12);
  REQUIRE(a.active_constraints == b.active_constraints);
}

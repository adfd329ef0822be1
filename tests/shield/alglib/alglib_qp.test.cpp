// The outside solver (ALGLIB minqp/minlp, failbank::alglib) against the exact one on the same instances.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

#include "failbank/core/concepts.hpp"
#include "failbank/core/rng.hpp"
#include "failbank/shield/alglib_qp.hpp"
#include "failbank/shield/cbf_qp_instances.hpp"
#include "failbank/shield/dense_qp.hpp"
#include "failbank/shield/exact_projection.hpp"
#include "failbank/shield/jacobian_teacher.hpp"
#include "failbank/shield/sphere_barrier.hpp"
#include "../qp_kkt.hpp"

using namespace failbank;
using namespace failbank::shield;

namespace {

constexpr int kMax = 16;
static_assert(QpSolver<AlglibQp<7, kMax>>);
static_assert(CbfQpSolver<AlglibQp<3, kMax>>);  // drops into ExactProjection

template <int N>
void agree(std::uint64_t seed, int trials, int min_infeasible) {
  Rng rng(seed);
  ActiveSetQp<N, kMax> exact;
  AlglibQp<N, kMax> outside;
  DenseCbfQpProblem<N, kMax> p;
  DenseCbfQpSolution<N, kMax> a, b;
  int infeasible = 0, failures = 0;
  double worst_dv = 0.0, worst_dd = 0.0;
  for (int trial = 0; trial < trials; ++trial) {
    CbfQpInstanceOptions opt;
    if (trial % 5 == 4) {  // more violated rows: infeasible sets
      opt.h_min = -0.5;
      opt.h_max = 0.05;
    } else if (trial % 5 == 3) {  // non-unit gradients
      opt.scale_min = 0.05;
      opt.scale_max = 40.0;
    }
    const int m = 1 + static_cast<int>(rng.uniform_index(kMax));
    random_dense_cbf_qp(rng, N, m, p, opt);
    const QpStatus sa = exact.solve(p, a);
    const QpStatus sb = outside.solve(p, b);
    std::string why;
    if (sa != sb) why += std::string("status ") + std::string(to_string(sa)) + " vs " + std::string(to_string(sb)) + "; ";
    if (!b.v.allFinite()) why += "non-finite v; ";
    if (sa == QpStatus::optimal) {
      worst_dv = std::max(worst_dv, (a.v - b.v).norm());
      if ((a.v - b.v).norm() > 1e-6) why += "v differs by " + std::to_string((a.v - b.v).norm()) + "; ";
    } else {
      ++infeasible;
      worst_dd = std::max(worst_dd, std::abs(a.violation - b.violation));
      if (std::abs(a.violation - b.violation) > 1e-6)
        why += "violation " + std::to_string(a.violation) + " vs " + std::to_string(b.violation) + "; ";
    }
    if (!why.empty() && ++failures <= 5) FAIL_CHECK("N " << N << " trial " << trial << " m " << m << " " << why);
  }
  WARN("N " << N << ": worst |dv| on feasible " << worst_dv << ", worst |d violation| on infeasible " << worst_dd << " ("
            << infeasible << " infeasible of " << trials << ")");
  REQUIRE(failures == 0);
  REQUIRE(infeasible >= min_infeasible);
}

}  // namespace

TEST_CASE("ALGLIB agrees with the exact solver to 1e-6 and reports infeasible sets", "[shield][qp][alglib]") {
  SECTION("N = 3") { agree<3>(31, 2000, 50); }
  SECTION("N = 6") { agree<6>(61, 2000, 50); }
  SECTION("N = 7") { agree<7>(71, 2000, 50); }
}

TEST_CASE("ALGLIB adapter: a clearly infeasible set is never called optimal", "[shield][qp][alglib]") {
  AlglibQp<7, kMax> qp;
  DenseCbfQpProblem<7, kMax> p;
  DenseCbfQpSolution<7, kMax> s;
  using V = DenseCbfQpProblem<7, kMax>::Vector;
  p.u = V::Constant(0.3);
  p.add(V::Unit(0), 0.5);
  p.add(-V::Unit(0), 0.5);
  REQUIRE(qp.solve(p, s) == QpStatus::infeasible);
  REQUIRE(s.violation == Approx(0.5).margin(1e-7));
  REQUIRE(std::abs(s.v[0]) <= 1e-6);
  p.clear();
  p.add(V::Constant(1.0 / std::sqrt(7.0)), 3.0);
  REQUIRE(qp.solve(p, s) == QpStatus::infeasible);
  REQUIRE(s.violation == Approx(3.0 - std::sqrt(7.0)).margin(1e-7));
  p.clear();
  p.add(V::Zero(), 0.25);
  REQUIRE(qp.solve(p, s) == QpStatus::infeasible);
  REQUIRE(s.violation == Approx(0.25));
}

TEST_CASE("ALGLIB adapter refuses NaN/Inf and bad bounds with invalid_input", "[shield][qp][alglib]") {
  AlglibQp<6, kMax> qp;
  DenseCbfQpProblem<6, kMax> p;
  DenseCbfQpSolution<6, kMax> s;
  using V = DenseCbfQpProblem<6, kMax>::Vector;
  p.add(V::Unit(1), 0.1);
  p.u[2] = std::numeric_limits<double>::quiet_NaN();
  REQUIRE(qp.solve(p, s) == QpStatus::invalid_input);
  REQUIRE(s.v.isZero(0.0));
  p.u[2] = 0.0;
  p.normal[0][0] = std::numeric_limits<double>::infinity();
  REQUIRE(qp.solve(p, s) == QpStatus::invalid_input);
  p.normal[0] = V::Unit(1);
  p.bound = 0.0;
  REQUIRE(qp.solve(p, s) == QpStatus::invalid_input);
  p.bound = 1.0;
  REQUIRE(qp.solve(p, s) == QpStatus::optimal);
  REQUIRE(s.v[1] == Approx(0.1).margin(1e-9));
}

TEST_CASE("ExactProjection runs on the ALGLIB adapter", "[shield][qp][alglib]") {
  ExactProjection<AlglibQp<3, kMax>> outside;
  ExactProjection<> exact;
  CbfConfig cfg;
  const BarrierValue values[] = {{0.05, Vec3(1, 0, 0)}, {-0.01, Vec3(0, 0.6, 0.8)}};
  const Vec3 u(-0.8, -0.5, 0.1);
  const ProjectionResult a = outside.project(u, values, cfg);
  const ProjectionResult b = exact.project(u, values, cfg);
  REQUIRE(a.status == b.status);
  REQUIRE((a.translation - b.translation).norm() <= 1e-6);
  REQUIRE(a.active_constraints == b.active_constraints);
}

TEST_CASE("JacobianCbfTeacher runs on the ALGLIB adapter and agrees with the exact teacher", "[shield][qp][alglib]") {
  Rng rng(19);
  shield::JacobianCbfTeacher<7, SphereDistanceBarrier> exact;
  shield::JacobianCbfTeacher<7, SphereDistanceBarrier, AlglibQp<7, 64>> outside;
  int corrected = 0;
  for (int trial = 0; trial < 200; ++trial) {
    JointSpaceContext<7> ctx;
    auto vec = [&](double r) { return Vec3(rng.uniform(-r, r), rng.uniform(-r, r), rng.uniform(-r, r)); };
    auto jac = [&] {
      PointJacobian<7> j;
      for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 7; ++c) j(r, c) = rng.uniform(-0.5, 0.5);
      return j;
    };
    ctx.points.push_back({"tool", vec(0.3), jac(), 0.03});
    ctx.capsules.push_back({"link", vec(0.3), vec(0.3), jac(), jac(), 0.04});
    ctx.obstacles.push_back({"a", Ellipsoid::sphere(vec(0.4), 0.05)});
    ctx.obstacles.push_back({"b", Ellipsoid::sphere(vec(0.4), 0.05)});
    Eigen::Matrix<double, 7, 1> u;
    for (int i = 0; i < 7; ++i) u[i] = rng.uniform(-1.2, 1.2);
    const auto a = exact.propose(ctx, u);
    const auto b = outside.propose(ctx, u);
    REQUIRE(a.status == b.status);
    if (a.status == QpStatus::optimal) REQUIRE((a.action - b.action).norm() <= 1e-6);
    else REQUIRE(std::abs(a.violation - b.violation) <= 1e-6);
    corrected += a.triggered ? 1 : 0;
  }
  REQUIRE(corrected >= 20);
}

namespace {

// Multipliers (recovered from ALGLIB's point, see AlglibQp::multipliers) against the exact
// solver's on the same instances, and the KKT conditions of ALGLIB's answer on its own.
template <int N>
void multipliers_agree(std::uint64_t seed, int trials) {
  Rng rng(seed);
  ActiveSetQp<N, kMax> exact;
  AlglibQp<N, kMax> outside;
  DenseCbfQpProblem<N, kMax> p;
  DenseCbfQpSolution<N, kMax> a, b;
  int failures = 0, with_active = 0;
  double worst = 0.0;
  for (int trial = 0; trial < trials; ++trial) {
    CbfQpInstanceOptions opt;
    if (trial % 4 == 3) {  // infeasible sets: the relaxed problem's multipliers
      opt.h_min = -0.5;
      opt.h_max = 0.05;
    } else if (trial % 4 == 2) {
      opt.scale_min = 0.05;
      opt.scale_max = 40.0;
    }
    const int m = 1 + static_cast<int>(rng.uniform_index(kMax));
    random_dense_cbf_qp(rng, N, m, p, opt);
    exact.solve(p, a);
    outside.solve(p, b);
    std::string why = shield::qp_test::kkt_failure(p, b, 1e-6);
    for (int j = 0; j < m; ++j) {
      const double la = a.multiplier[static_cast<std::size_t>(j)], lb = b.multiplier[static_cast<std::size_t>(j)];
      worst = std::max(worst, std::abs(la - lb) / std::max(1.0, std::abs(la)));
      if (!(std::abs(la - lb) <= 1e-5 * std::max(1.0, std::abs(la))))
        why += "lambda " + std::to_string(j) + " " + std::to_string(la) + " vs " + std::to_string(lb) + "; ";
    }
    if (!((a.box_multiplier - b.box_multiplier).cwiseAbs().maxCoeff() <= 1e-5 * std::max(1.0, a.box_multiplier.cwiseAbs().maxCoeff())))
      why += "box multipliers differ; ";
    with_active += a.active_count > 0 ? 1 : 0;
    if (!why.empty() && ++failures <= 5) FAIL_CHECK("N " << N << " trial " << trial << " m " << m << " " << why);
  }
  WARN("N " << N << ": worst relative multiplier difference " << worst);
  REQUIRE(failures == 0);
  REQUIRE(with_active >= trials / 2);
}

}  // namespace

TEST_CASE("ALGLIB adapter reports multipliers that agree with the exact solver", "[shield][qp][alglib]") {
  SECTION("N = 3") { multipliers_agree<3>(33, 1000); }
  SECTION("N = 7") { multipliers_agree<7>(77, 1000); }
}

TEST_CASE("ALGLIB adapter reuses its state without carrying anything between solves", "[shield][qp][alglib]") {
  // The same problem on a fresh adapter and on one that solved others (of other sizes and
  // dimensions, feasible and not) in between: the same bits.
  Rng rng(5);
  DynamicCbfQpProblem<kMax, 8> p, other;
  DynamicCbfQpSolution<kMax, 8> fresh, reused;
  AlglibQp<Eigen::Dynamic, kMax, 8> busy;
  for (int trial = 0; trial < 60; ++trial) {
    random_dense_cbf_qp(rng, 3 + trial % 5, 1 + static_cast<int>(rng.uniform_index(kMax)), p);
    CbfQpInstanceOptions hard;
    hard.h_min = -0.5;
    random_dense_cbf_qp(rng, 2 + trial % 6, 1 + static_cast<int>(rng.uniform_index(kMax)), other, hard);
    AlglibQp<Eigen::Dynamic, kMax, 8> once;
    const QpStatus s1 = once.solve(p, fresh);
    busy.solve(other, reused);
    const QpStatus s2 = busy.solve(p, reused);
    INFO("trial " << trial);
    CHECK(s1 == s2);
    CHECK(fresh.v == reused.v);
    CHECK(fresh.violation == reused.violation);
    for (int j = 0; j < p.count; ++j) CHECK(fresh.multiplier[static_cast<std::size_t>(j)] == reused.multiplier[static_cast<std::size_t>(j)]);
  }
}

TEST_CASE("ALGLIB adapter honours per-variable bounds like the exact solver", "[shield][qp][alglib]") {
  Rng rng(8);
  ActiveSetQp<7, kMax> exact;
  AlglibQp<7, kMax> outside;
  DenseCbfQpProblem<7, kMax> p;
  DenseCbfQpSolution<7, kMax> a, b;
  for (int trial = 0; trial < 300; ++trial) {
    random_dense_cbf_qp(rng, 7, 1 + static_cast<int>(rng.uniform_index(kMax)), p);
    DenseCbfQpProblem<7, kMax>::Vector t;
    for (int i = 0; i < 7; ++i) t[i] = rng.uniform(0.1, 1.5);
    REQUIRE(p.set_bounds(t));
    const QpStatus sa = exact.solve(p, a);
    const QpStatus sb = outside.solve(p, b);
    INFO("trial " << trial);
    REQUIRE(sa != QpStatus::invalid_input);
    CHECK(sa == sb);
    if (sa == QpStatus::optimal) CHECK((a.v - b.v).norm() <= 1e-6);
    else CHECK(std::abs(a.violation - b.violation) <= 1e-6);
    CHECK(shield::qp_test::kkt_failure(p, a, 1e-9).empty());
    for (int i = 0; i < 7; ++i) CHECK(std::abs(b.v[i]) <= t[i]);
  }
}

#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>
#include <string>

#include "failbank/core/concepts.hpp"
#include "failbank/core/rng.hpp"
#include "failbank/shield/active_set_qp.hpp"
#include "failbank/shield/brute_force_qp.hpp"
#include "failbank/shield/cbf_qp_instances.hpp"
#include "failbank/shield/exact_projection.hpp"
#include "failbank/shield/sequential_projection.hpp"
#include "qp_kkt.hpp"

using namespace failbank;
using namespace failbank::shield;
using failbank::shield::qp_test::kkt_failure;

namespace {

constexpr int kQpMax = 16;
using Qp = ActiveSetQp3<kQpMax>;
using Oracle = BruteForceQp3<kQpMax>;
using Problem = Qp::Problem;
using Solution = Qp::Solution;

static_assert(QpSolver<Qp>);
static_assert(QpSolver<Oracle>);
static_assert(CbfQpSolver<Qp>);
static_assert(CbfQpSolver<Oracle>);

bool jointly_feasible(const Problem& p, const Vec3& v, double tol) {
  if (v.cwiseAbs().maxCoeff() > p.bound + tol) return false;
  for (int j = 0; j < p.count; ++j)
    if (p.normal[static_cast<std::size_t>(j)].dot(v) < p.rhs[static_cast<std::size_t>(j)] - tol) return false;
  return true;
}

// The 10⁴-instance set (seed 20261214, the benchmark distribution plus two harder kinds), drawn
// in full by every caller so that a range of it is the same instances whichever range is checked.
struct QpSweepCounts {
  int infeasible = 0, active = 0, compared_with_sequential = 0, failures = 0;
};

// Solves trials [first, last) of the set with ActiveSetQp3 and, when `with_oracle`, checks each
// against KKT to 1e-9 and the brute-force oracle (the expensive part: up to 2¹⁶ active sets per
// instance, hence the set is checked in four test cases that ctest can run side by side).
QpSweepCounts qp_oracle_sweep(int first, int last, bool with_oracle) {
  Rng rng(20261214);
  Qp qp;
  Oracle oracle;
  Problem p;
  Solution s, o;
  SequentialProjection seq;
  QpSweepCounts c;
  for (int trial = 0; trial < last; ++trial) {
    const int m = 1 + static_cast<int>(rng.uniform_index(16));
    CbfQpInstanceOptions opt;  // the benchmark distribution
    const int kind = trial % 10;
    if (kind == 8) {  // more violated rows: infeasible sets become common
      opt.h_min = -0.5;
      opt.h_max = 0.05;
    } else if (kind == 9) {  // non-unit gradients (e.g. the quadratic barrier's 2P⁻¹(x − c))
      opt.scale_min = 0.05;
      opt.scale_max = 40.0;
      opt.h_min = -0.2;
    }
    random_cbf_qp(rng, m, p, opt);
    if (trial < first) continue;
    const QpStatus st = qp.solve(p, s);
    c.infeasible += st == QpStatus::infeasible ? 1 : 0;
    c.active += s.active_count > 0 ? 1 : 0;
    bool ok = true;
    std::string why;
    QpStatus so = st;
    if (with_oracle) {
      so = oracle.solve(p, o);
      why = kkt_failure(p, s, 1e-9);
      // Feasible: the projection is unique and well conditioned, so both solvers agree to 1e-9.
      // Infeasible: δ must match the oracle's LP value to 1e-9, KKT of the relaxed problem at our δ
      // proves optimality there, and the oracle's point (feasible for the relaxation to 1e-9) must
      // not be closer to u. The points themselves are not compared: at δ* the relaxed set shrinks to
      // a point whose position is ill conditioned in δ for thin polytopes.
      ok = why.empty() && st == so && std::abs(s.violation - o.violation) <= 1e-9;
      if (st == QpStatus::infeasible) {
        ok = ok && s.violation > 0.0 && (s.v - p.u).norm() <= (o.v - p.u).norm() + 1e-9;
        for (int j = 0; j < p.count && ok; ++j) {
          const Vec3& g = p.normal[static_cast<std::size_t>(j)];
          ok = g.dot(o.v) >= p.rhs[static_cast<std::size_t>(j)] - s.violation * g.norm() - 1e-9 * std::max(1.0, g.norm());
        }
      } else {
        ok = ok && (s.v - o.v).norm() <= 1e-9;
      }
    }
    // Never worse than the release's sequential pass when that pass happens to be jointly feasible.
    std::array<BarrierValue, kQpMax> values{};
    for (int j = 0; j < m; ++j) {
      const auto jj = static_cast<std::size_t>(j);
      values[jj] = {-p.rhs[jj] / 3.0, p.normal[jj]};
    }
    CbfConfig cfg;
    const ProjectionResult sr = seq.project(p.u, std::span<const BarrierValue>(values.data(), static_cast<std::size_t>(m)), cfg);
    if (st == QpStatus::optimal && jointly_feasible(p, sr.translation, 1e-12)) {
      ++c.compared_with_sequential;
      ok = ok && (s.v - p.u).norm() <= (sr.translation - p.u).norm() + 1e-12;
    }
    if (!ok && ++c.failures <= 5) {
      FAIL_CHECK("trial " << trial << " m " << m << " status " << to_string(st) << "/" << to_string(so)
                          << " v " << s.v.transpose() << " oracle " << o.v.transpose() << " violation " << s.violation
                          << "/" << o.violation << " kkt: " << why);
    }
  }
  return c;
}

}  // namespace

TEST_CASE("Exact projection meets KKT to 1e-9 and matches the brute force oracle on instances 0-2499 of 10000",
          "[shield][qp]") {
  REQUIRE(qp_oracle_sweep(0, 2500, true).failures == 0);
}
TEST_CASE("Exact projection meets KKT to 1e-9 and matches the brute force oracle on instances 2500-4999 of 10000",
          "[shield][qp]") {
  REQUIRE(qp_oracle_sweep(2500, 5000, true).failures == 0);
}
TEST_CASE("Exact projection meets KKT to 1e-9 and matches the brute force oracle on instances 5000-7499 of 10000",
          "[shield][qp]") {
  REQUIRE(qp_oracle_sweep(5000, 7500, true).failures == 0);
}
TEST_CASE("Exact projection meets KKT to 1e-9 and matches the brute force oracle on instances 7500-9999 of 10000",
          "[shield][qp]") {
  REQUIRE(qp_oracle_sweep(7500, 10000, true).failures == 0);
}

TEST_CASE("The 10000-instance QP set exercises every branch the oracle sweep claims to test", "[shield][qp]") {
  const QpSweepCounts c = qp_oracle_sweep(0, 10000, false);
  REQUIRE(c.failures == 0);  // never worse than the sequential pass where that pass is feasible
  REQUIRE(c.infeasible >= 50);
  REQUIRE(c.active >= 5000);
  REQUIRE(c.compared_with_sequential >= 3000);
}

TEST_CASE("Exact projection with one active constraint is the closed form", "[shield][qp]") {
  Qp qp;
  Problem p;
  Solution s;
  p.u = Vec3(0.3, -0.2, 0.1);
  const Vec3 g = Vec3(1, 2, -2) / 3.0;
  p.add(g, 0.5);
  REQUIRE(qp.solve(p, s) == QpStatus::optimal);
  const Vec3 closed = p.u + (0.5 - g.dot(p.u)) * g;
  REQUIRE((s.v - closed).norm() < 1e-15);
  REQUIRE(s.active_count == 1);
  REQUIRE(s.multiplier[0] == Approx(0.5 - g.dot(p.u)));
  // Scaling the row does not change the projection; the multiplier scales inversely.
  p.clear();
  p.add(7.0 * g, 3.5);
  REQUIRE(qp.solve(p, s) == QpStatus::optimal);
  REQUIRE((s.v - closed).norm() < 1e-14);
  REQUIRE(s.multiplier[0] == Approx((0.5 - g.dot(p.u)) / 7.0));
}

TEST_CASE("Exact projection leaves a safe nominal alone and only clips", "[shield][qp]") {
  Qp qp;
  Problem p;
  Solution s;
  p.u = Vec3(1.7, -0.2, -3.0);
  p.add(Vec3(0, 1, 0), -0.5);
  REQUIRE(qp.solve(p, s) == QpStatus::optimal);
  REQUIRE(s.v == Vec3(1.0, -0.2, -1.0));
  REQUIRE(s.active_count == 0);
  REQUIRE(s.box_multiplier.x() < 0.0);
  REQUIRE(s.box_multiplier.z() > 0.0);
}

TEST_CASE("Exact projection handles duplicate and parallel rows", "[shield][qp]") {
  Qp qp;
  Oracle oracle;
  Problem p;
  Solution s, o;
  p.u = Vec3(-0.5, 0.1, 0.0);
  const Vec3 n = Vec3(1, 1, 0).normalized();
  p.add(n, 0.2);
  p.add(n, 0.2);          // duplicate
  p.add(2.0 * n, 0.3);    // parallel, weaker
  p.add(Vec3(0, 0, 1), -0.1);
  p.add(Vec3(0, 0, -1), -0.1);  // slab around z = 0 (both inactive at u)
  REQUIRE(qp.solve(p, s) == QpStatus::optimal);
  REQUIRE(oracle.solve(p, o) == QpStatus::optimal);
  REQUIRE((s.v - o.v).norm() < 1e-12);
  REQUIRE(n.dot(s.v) == Approx(0.2));
  REQUIRE(kkt_failure(p, s, 1e-12).empty());
}

TEST_CASE("Exact projection reports infeasible sets with the least violation and never NaN", "[shield][qp]") {
  Qp qp;
  Oracle oracle;
  Problem p;
  Solution s, o;
  // v_x ≥ 0.5 and −v_x ≥ 0.5 cannot both hold: the least uniform relaxation is 0.5 at v_x = 0.
  p.u = Vec3(0.9, 0.3, -0.2);
  p.add(Vec3(1, 0, 0), 0.5);
  p.add(Vec3(-1, 0, 0), 0.5);
  REQUIRE(qp.solve(p, s) == QpStatus::infeasible);
  REQUIRE(s.violation == Approx(0.5).margin(1e-12));
  REQUIRE(s.v.allFinite());
  REQUIRE(s.v.x() == Approx(0.0).margin(1e-12));
  REQUIRE(s.v.y() == Approx(0.3));
  REQUIRE(oracle.solve(p, o) == QpStatus::infeasible);
  REQUIRE(o.violation == Approx(0.5).margin(1e-9));
  // A row that asks for more than the box allows: v_z ≥ 1.4 with |v_z| ≤ 1.
  p.clear();
  p.add(Vec3(0, 0, 1), 1.4);
  REQUIRE(qp.solve(p, s) == QpStatus::infeasible);
  REQUIRE(s.violation == Approx(0.4).margin(1e-12));
  REQUIRE(s.v.z() == Approx(1.0));
  // A zero gradient with b > 0 cannot be acted on: infeasible, violation at least b.
  p.clear();
  p.add(Vec3::Zero(), 0.25);
  p.add(Vec3(1, 0, 0), -0.1);
  REQUIRE(qp.solve(p, s) == QpStatus::infeasible);
  REQUIRE(s.violation == Approx(0.25));
  REQUIRE(s.v.isApprox(p.u));
  // A zero gradient with b ≤ 0 always holds.
  p.clear();
  p.add(Vec3::Zero(), -0.25);
  REQUIRE(qp.solve(p, s) == QpStatus::optimal);
}

TEST_CASE("QP solvers refuse NaN and Inf input with invalid_input and a finite solution", "[shield][qp]") {
  Qp qp;
  Oracle oracle;
  Problem p;
  Solution s;
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const double inf = std::numeric_limits<double>::infinity();
  auto expect_invalid = [&](const Problem& bad) {
    REQUIRE(qp.solve(bad, s) == QpStatus::invalid_input);
    REQUIRE(s.v.allFinite());
    REQUIRE(oracle.solve(bad, s) == QpStatus::invalid_input);
  };
  p.u = Vec3(nan, 0, 0);
  p.add(Vec3(1, 0, 0), 0.0);
  expect_invalid(p);
  p.u = Vec3::Zero();
  p.normal[0] = Vec3(inf, 0, 0);
  expect_invalid(p);
  p.normal[0] = Vec3(1, 0, 0);
  p.rhs[0] = nan;
  expect_invalid(p);
  p.rhs[0] = 0.0;
  p.bound = 0.0;
  expect_invalid(p);
  p.bound = 1.0;
  REQUIRE(qp.solve(p, s) == QpStatus::optimal);
}

TEST_CASE("Exact projection maps barrier values to the CBF QP and reports status", "[shield][qp]") {
  ExactProjection<Qp> proj;
  const CbfConfig cfg;
  // One barrier h = 0.03 with normal +x: constraint v_x ≥ −0.09.
  std::array<BarrierValue, 1> one{BarrierValue{0.03, Vec3::UnitX()}};
  ProjectionResult r = proj.project(Vec3(-0.5, 0.2, 0.0), one, cfg);
  REQUIRE(r.status == ProjectionStatus::projected);
  REQUIRE(r.translation.x() == Approx(-0.09));
  REQUIRE(r.translation.y() == Approx(0.2));
  REQUIRE(r.min_barrier.value() == Approx(0.03));
  REQUIRE(r.active_constraints == 1);
  r = proj.project(Vec3(0.5, 0.2, 0.0), one, cfg);
  REQUIRE(r.status == ProjectionStatus::nominal_safe);
  // Empty obstacle list: nominal_safe, no min barrier, clipped nominal.
  r = proj.project(Vec3(2.0, 0.2, 0.0), std::span<const BarrierValue>{}, cfg);
  REQUIRE(r.status == ProjectionStatus::nominal_safe);
  REQUIRE_FALSE(r.min_barrier.has_value());
  REQUIRE(r.translation == Vec3(1.0, 0.2, 0.0));
  // NaN in u or in a barrier value.
  r = proj.project(Vec3(std::numeric_limits<double>::quiet_NaN(), 0, 0), one, cfg);
  REQUIRE(r.status == ProjectionStatus::invalid_input);
  REQUIRE(r.translation.allFinite());
  std::array<BarrierValue, 1> bad{BarrierValue{std::numeric_limits<double>::infinity(), Vec3::UnitX()}};
  REQUIRE(proj.project(Vec3::Zero(), bad, cfg).status == ProjectionStatus::invalid_input);
  // Too many obstacles for the solver's capacity is misuse.
  std::array<BarrierValue, kQpMax + 1> many{};
  for (auto& b : many) b = BarrierValue{0.1, Vec3::UnitZ()};
  REQUIRE_THROWS_AS(proj.project(Vec3::Zero(), many, cfg), dimension_error);
  // The oracle plugs into the same projection.
  ExactProjection<Oracle> slow;
  const ProjectionResult ro = slow.project(Vec3(-0.5, 0.2, 0.0), one, cfg);
  REQUIRE(ro.translation.isApprox(proj.project(Vec3(-0.5, 0.2, 0.0), one, cfg).translation, 1e-12));
}

// The normalisation reads rows two at a time; a zero-gradient or non-finite row at either position
// of a pair (or as the odd last row) must take the per-row path and behave exactly as on its own.
TEST_CASE("Exact projection treats a degenerate row the same at every position among the others", "[shield][qp]") {
  Rng rng(77);
  Qp qp;
  Oracle oracle;
  Problem base, p;
  Solution s, o;
  int checked = 0;
  for (int trial = 0; trial < 200; ++trial) {
    const int m = 1 + static_cast<int>(rng.uniform_index(9));
    CbfQpInstanceOptions opt;
    opt.scale_min = 0.5;
    opt.scale_max = 3.0;
    random_cbf_qp(rng, m, base, opt);
    for (int at = 0; at <= m; ++at) {
      for (int kind = 0; kind < 3; ++kind) {
        p.clear();
        p.u = base.u;
        p.bound = base.bound;
        for (int j = 0; j < m; ++j) {
          if (j == at) {
            // kind 0: 0ᵀv ≥ −1 always holds; kind 1: 0ᵀv ≥ 0.25 can never hold (violation ≥ 0.25);
            // kind 2: a NaN gradient.
            if (kind == 0) p.add(Vec3::Zero(), -1.0);
            if (kind == 1) p.add(Vec3::Zero(), 0.25);
            if (kind == 2) p.add(Vec3(std::numeric_limits<double>::quiet_NaN(), 0.0, 1.0), 0.0);
          }
          p.add(base.normal[static_cast<std::size_t>(j)], base.rhs[static_cast<std::size_t>(j)]);
        }
        if (at == m) {
          if (kind == 0) p.add(Vec3::Zero(), -1.0);
          if (kind == 1) p.add(Vec3::Zero(), 0.25);
          if (kind == 2) p.add(Vec3(0.0, std::numeric_limits<double>::infinity(), 1.0), 0.0);
        }
        const QpStatus st = qp.solve(p, s);
        const QpStatus so = oracle.solve(base, o);
        REQUIRE(s.v.allFinite());
        if (kind == 2) {
          REQUIRE(st == QpStatus::invalid_input);
          continue;
        }
        if (kind == 0) {
          REQUIRE(st == so);
          REQUIRE(std::abs(s.violation - o.violation) <= 1e-9);
          if (so == QpStatus::optimal) REQUIRE((s.v - o.v).norm() <= 1e-9);
          REQUIRE(s.multiplier[static_cast<std::size_t>(at)] == 0.0);
        } else {
          REQUIRE(st == QpStatus::infeasible);
          REQUIRE(s.violation >= 0.25);
          REQUIRE(s.violation >= o.violation - 1e-9);
        }
        ++checked;
      }
    }
  }
  REQUIRE(checked > 1000);
}

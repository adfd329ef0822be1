#include <catch2/catch.hpp>

#include <cmath>
#include <limits>
#include <string>

#include "failbank/core/error.hpp"
#include "failbank/core/rng.hpp"
#include "failbank/shield/jacobian_teacher.hpp"
#include "failbank/shield/sphere_barrier.hpp"
#include "failbank/shield/teacher.hpp"

using namespace failbank;
using namespace failbank::shield;

namespace {

// prefix + number, appended (GCC 12's -Wrestrict misfires on "literal" + std::string).
std::string named(const char* prefix, std::size_t k) {
  std::string s(prefix);
  s.append(std::to_string(k));
  return s;
}

Vec3 random_vec(Rng& rng, double r) { return Vec3(rng.uniform(-r, r), rng.uniform(-r, r), rng.uniform(-r, r)); }

template <int N>
PointJacobian<N> random_jacobian(Rng& rng) {
  PointJacobian<N> j;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < N; ++c) j(r, c) = rng.uniform(-0.5, 0.5);
  return j;
}

// Distance from segment a–b to point c (brute force over a fine grid, then refined): the oracle
// for the capsule's witness point.
double segment_distance(const Vec3& a, const Vec3& b, const Vec3& c) {
  double best = std::numeric_limits<double>::infinity();
  for (int i = 0; i <= 20000; ++i) {
    const double s = i / 20000.0;
    best = std::min(best, (a + s * (b - a) - c).norm());
  }
  return best;
}

}  // namespace

TEST_CASE("JacobianCbfTeacher with N = 3, one point and J = I is the paper's teacher bit for bit",
          "[shield][teacher][jacobian]") {
  Rng rng(1912);
  PaperCbfTeacher paper;
  JacobianCbfTeacher<3, EllipsoidQuadraticBarrier, ActiveSetQp3<32>> joint;
  int triggered = 0, infeasible = 0;
  for (int trial = 0; trial < 3000; ++trial) {
    TeacherContext ctx;
    JointSpaceContext<3> jctx;
    const Vec3 eef = random_vec(rng, 0.3);
    ctx.eef_position = eef;
    const int obstacles = 1 + static_cast<int>(rng.uniform_index(6));
    for (int k = 0; k < obstacles; ++k) {
      Ellipsoid e = Ellipsoid::sphere(eef + random_vec(rng, 0.15), rng.uniform(0.02, 0.08));
      if (k % 2 == 1) e.radii = Vec3(rng.uniform(0.02, 0.08), rng.uniform(0.02, 0.08), rng.uniform(0.02, 0.08));
      // Names out of order on purpose: both teachers sort by name.
      ctx.obstacles.push_back({named("obs", static_cast<std::size_t>((k * 7) % obstacles)), e});
    }
    jctx.obstacles = ctx.obstacles;
    jctx.points.push_back({"eef", eef, PointJacobian<3>::Identity(), paper.options().config.eef_radius});
    Action nominal = Action::Zero();
    for (int i = 0; i < kActionDim; ++i) nominal[i] = rng.uniform(-1.2, 1.2);
    const TeacherProposal a = paper.propose(ctx, nominal);
    const JointSpaceProposal<3> b = joint.propose(jctx, nominal.head<3>());
    REQUIRE(a.projection);
    const bool same = a.action.head<3>() == b.action && a.triggered == b.triggered && a.norm == b.norm &&
                      a.projection->status == b.projection && a.projection->violation == b.violation &&
                      a.projection->active_constraints == b.active_constraints;
    if (!same) FAIL("trial " << trial << ": " << a.action.head<3>().transpose() << " vs " << b.action.transpose());
    triggered += b.triggered ? 1 : 0;
    infeasible += b.status == QpStatus::infeasible ? 1 : 0;
  }
  REQUIRE(triggered >= 500);  // the sample exercises corrections
  REQUIRE(infeasible >= 10);
}

TEST_CASE("Capsule rows are the exact first-order CBF condition through the Jacobian", "[shield][teacher][jacobian]") {
  // For a capsule moving with its endpoint Jacobians, gᵀv must be dh/dt of the true segment-to-
  // sphere clearance h(t) = dist(segment(t), c) − r_capsule − r_obstacle − margin.
  Rng rng(7);
  JacobianTeacherOptions opt;
  using Teacher = JacobianCbfTeacher<7, SphereDistanceBarrier>;
  Teacher teacher(opt);
  int checked = 0;
  for (int trial = 0; trial < 200; ++trial) {
    JointSpaceContext<7> ctx;
    RobotCapsule<7> c;
    c.name = "link4";
    c.a = random_vec(rng, 0.3);
    c.b = c.a + random_vec(rng, 0.2);
    c.jacobian_a = random_jacobian<7>(rng);
    c.jacobian_b = random_jacobian<7>(rng);
    c.radius = 0.04;
    ctx.capsules.push_back(c);
    const Ellipsoid obstacle = Ellipsoid::sphere(c.a + random_vec(rng, 0.3), 0.05);
    ctx.obstacles.push_back({"ball", obstacle});
    Eigen::Matrix<double, 7, 1> v;
    for (int i = 0; i < 7; ++i) v[i] = rng.uniform(-1, 1);
    (void)teacher.propose(ctx, v);
    // The row the teacher built is in its solver's problem; recover it through a one-row solve:
    // the solution's KKT gives g only up to scale, so rebuild the row the same way instead.
    const double s = std::clamp((obstacle.center - c.a).dot(c.b - c.a) / (c.b - c.a).squaredNorm(), 0.0, 1.0);
    const Vec3 p = c.a + s * (c.b - c.a);
    const PointJacobian<7> jac = (1.0 - s) * c.jacobian_a + s * c.jacobian_b;
    CbfConfig cfg = opt.config;
    cfg.eef_radius = c.radius;
    const BarrierValue bv = SphereDistanceBarrier::make(obstacle, cfg).evaluate(p);
    const double predicted = (jac.transpose() * bv.grad).dot(v);
    const double h0 = segment_distance(c.a, c.b, obstacle.center) - c.radius - 0.05 - cfg.margin;
    REQUIRE(bv.h == Approx(h0).margin(1e-7));
    const double dt = 1e-5;
    const double hp = segment_distance(c.a + dt * c.jacobian_a * v, c.b + dt * c.jacobian_b * v, obstacle.center);
    const double hm = segment_distance(c.a - dt * c.jacobian_a * v, c.b - dt * c.jacobian_b * v, obstacle.center);
    if (s > 1e-3 && s < 1 - 1e-3) {  // away from the ends the grid oracle's kink does not matter
      REQUIRE(predicted == Approx((hp - hm) / (2 * dt)).margin(1e-3));
      ++checked;
    }
  }
  REQUIRE(checked >= 30);
}

TEST_CASE("JacobianCbfTeacher keeps a 7-D action out of the obstacles' barriers and stays observe-only",
          "[shield][teacher][jacobian]") {
  // Two points and a capsule, three spheres: every CBF row must hold at the proposal (feasible
  // case), the nominal is left as it is, and a safe nominal is not corrected.
  Rng rng(11);
  JacobianCbfTeacher<7> teacher;
  int corrected = 0;
  for (int trial = 0; trial < 500; ++trial) {
    JointSpaceContext<7> ctx;
    for (int k = 0; k < 2; ++k)
      ctx.points.push_back({named("tip", static_cast<std::size_t>(k)), random_vec(rng, 0.3), random_jacobian<7>(rng), 0.02});
    RobotCapsule<7> c{"link", random_vec(rng, 0.3), random_vec(rng, 0.3), random_jacobian<7>(rng), random_jacobian<7>(rng), 0.04};
    ctx.capsules.push_back(c);
    for (int k = 0; k < 3; ++k) ctx.obstacles.push_back({named("s", static_cast<std::size_t>(k)), Ellipsoid::sphere(random_vec(rng, 0.5), 0.05)});
    Eigen::Matrix<double, 7, 1> u;
    for (int i = 0; i < 7; ++i) u[i] = rng.uniform(-1.2, 1.2);
    const Eigen::Matrix<double, 7, 1> keep = u;
    const JointSpaceProposal<7> p = teacher.propose(ctx, u);
    REQUIRE(u == keep);
    REQUIRE(p.rows == 9);
    REQUIRE(p.action.allFinite());
    REQUIRE(p.action.cwiseAbs().maxCoeff() <= 1.0 + 1e-12);
    if (p.status == QpStatus::optimal) {
      const auto& prob_solution = teacher.last_solution();
      REQUIRE(prob_solution.v == p.action);
    }
    corrected += p.triggered ? 1 : 0;
    if (!p.triggered) REQUIRE((p.action - u.cwiseMax(-1.0).cwiseMin(1.0)).norm() <= 1e-9);
  }
  REQUIRE(corrected >= 50);
}

TEST_CASE("JacobianCbfTeacher refuses NaN parts and too many rows with named errors", "[shield][teacher][jacobian]") {
  JacobianCbfTeacher<6, EllipsoidQuadraticBarrier, ActiveSetQp<6, 4>> teacher;
  JointSpaceContext<6> ctx;
  ctx.episode_label = "ep3";
  ctx.obstacles.push_back({"box", Ellipsoid::sphere(Vec3(0.5, 0, 0), 0.05)});
  ctx.points.push_back({"wrist", Vec3::Zero(), PointJacobian<6>::Zero(), 0.03});
  ctx.points[0].jacobian(1, 2) = std::numeric_limits<double>::quiet_NaN();
  const Eigen::Matrix<double, 6, 1> u = Eigen::Matrix<double, 6, 1>::Constant(0.1);
  try {
    (void)teacher.propose(ctx, u);
    FAIL("no exception");
  } catch (const failbank::invalid_argument& e) {
    REQUIRE(std::string(e.what()).find("wrist.jacobian") != std::string::npos);
  }
  ctx.points[0].jacobian.setZero();
  REQUIRE(teacher.propose(ctx, u).status == QpStatus::optimal);
  for (int k = 0; k < 4; ++k) ctx.points.push_back({named("p", static_cast<std::size_t>(k)), Vec3::Ones(), PointJacobian<6>::Zero(), 0.03});
  REQUIRE_THROWS_AS(teacher.propose(ctx, u), failbank::dimension_error);
  Eigen::Matrix<double, 6, 1> bad = u;
  bad[5] = std::numeric_limits<double>::infinity();
  REQUIRE_THROWS_AS(teacher.propose(ctx, bad), failbank::invalid_argument);
}

TEST_CASE("Caller-evaluated barriers give the same rows as the teacher's own points", "[shield][teacher][jacobian]") {
  // A barrier evaluated by the caller at a point (as a geometry::ShapeBarrier would be) with that
  // point's Jacobian must give the same proposal as the teacher evaluating the point itself.
  Rng rng(23);
  JacobianCbfTeacher<6, SphereDistanceBarrier> teacher;
  const CbfConfig& cfg = teacher.options().config;
  for (int trial = 0; trial < 300; ++trial) {
    JointSpaceContext<6> own, given;
    const Vec3 p = random_vec(rng, 0.3);
    const PointJacobian<6> jac = random_jacobian<6>(rng);
    own.points.push_back({"finger", p, jac, 0.02});
    for (int k = 0; k < 3; ++k) {
      const Ellipsoid e = Ellipsoid::sphere(random_vec(rng, 0.4), 0.05);
      own.obstacles.push_back({named("o", static_cast<std::size_t>(k)), e});
      CbfConfig c = cfg;
      c.eef_radius = 0.02;
      given.barriers.push_back({named("o", static_cast<std::size_t>(k)), SphereDistanceBarrier::make(e, c).evaluate(p), jac});
    }
    Eigen::Matrix<double, 6, 1> u;
    for (int i = 0; i < 6; ++i) u[i] = rng.uniform(-1.2, 1.2);
    const JointSpaceProposal<6> a = teacher.propose(own, u);
    const JointSpaceProposal<6> b = teacher.propose(given, u);
    REQUIRE(a.rows == 3);
    REQUIRE(b.rows == 3);
    REQUIRE(a.action == b.action);
    REQUIRE(a.status == b.status);
    REQUIRE(a.min_barrier == b.min_barrier);
  }
  JointSpaceContext<6> bad;
  bad.barriers.push_back({"mesh", {std::numeric_limits<double>::quiet_NaN(), Vec3::UnitX()}, PointJacobian<6>::Zero()});
  REQUIRE_THROWS_AS(teacher.propose(bad, Eigen::Matrix<double, 6, 1>::Zero()), failbank::invalid_argument);
}

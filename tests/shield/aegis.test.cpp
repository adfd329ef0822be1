// The AEGIS runtime shield (aegis-arena-openpi.md §A.4–§A.8): the closed-form QP against KKT and
// brute force, the z update, the translational variant, the fallbacks and the quirk switches.
#include <catch2/catch.hpp>

#include <Eigen/Geometry>

#include <cmath>
#include <string>
#include <vector>

#include "failbank/core/concepts.hpp"
#include "failbank/core/rng.hpp"
#include "failbank/shield/aegis.hpp"

#include "random_geometry.hpp"

using failbank::Action;
using failbank::Mat3;
using failbank::Rng;
using failbank::Vec3;
using namespace failbank::shield;

static_assert(failbank::Teacher<AegisShield, AegisContext>);

using failbank::test::random_rotation;
using failbank::test::random_unit;

namespace {

Action random_action(Rng& rng) {
  Action a;
  for (int i = 0; i < 7; ++i) a[i] = rng.uniform(-1.0, 1.0);
  return a;
}

// A CBF-like scene: the end-effector ellipsoid a few cm to tens of cm from an obstacle ellipsoid,
// the nominal translation pointing roughly at the obstacle.
struct Scene {
  Vec3 eef_pos;
  Mat3 rotation;
  std::vector<Ellipsoid> obstacles;
  Action nominal;
  AegisContext ctx() const { return {eef_pos, rotation, obstacles}; }
};

Scene random_scene(Rng& rng, int m, const AegisParams& params) {
  Scene s;
  s.eef_pos = Vec3(rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(0.9, 1.2));
  s.rotation = random_rotation(rng);
  const Vec3 p1 = s.eef_pos + s.rotation * params.eef_offset;
  Vec3 first_dir = Vec3::UnitX();
  for (int j = 0; j < m; ++j) {
    const Vec3 dir = random_unit(rng);
    if (j == 0) first_dir = dir;
    s.obstacles.push_back(Ellipsoid{p1 + rng.uniform(0.16, 0.45) * dir,
                                    Vec3(rng.uniform(0.02, 0.1), rng.uniform(0.02, 0.1), rng.uniform(0.02, 0.1)),
                                    random_rotation(rng)});
  }
  s.nominal = random_action(rng);
  s.nominal.head<3>() = rng.uniform(0.2, 1.0) * (first_dir + 0.4 * random_unit(rng)).normalized();
  return s;
}

double weighted(const Eigen::Matrix<double, 9, 1>& v, const Eigen::Matrix<double, 9, 1>& w) {
  return v.cwiseProduct(w).dot(v);
}

}  // namespace

TEST_CASE("AEGIS closed-form half-space QP satisfies KKT on random instances", "[shield][aegis]") {
  Rng rng(1234);
  int active = 0;
  for (int trial = 0; trial < 10000; ++trial) {
    Eigen::Matrix<double, 9, 1> r, g, w;
    for (int i = 0; i < 9; ++i) {
      r[i] = rng.uniform(-6.0, 6.0);
      g[i] = rng.uniform(-2.0, 2.0);
      w[i] = rng.uniform(0.01, 2.0);
    }
    const double b = rng.uniform(-3.0, 3.0);
    const auto qp = solve_halfspace_qp<9>(r, g, b, w);
    REQUIRE(qp.feasible);
    const double slack = g.dot(qp.u) + b;
    const double scale = 1.0 + g.norm() * r.norm() + std::abs(b);
    CHECK(slack >= -1e-12 * scale);                                     // primal feasibility
    CHECK(qp.lambda >= 0.0);                                            // dual feasibility
    CHECK(std::abs(qp.lambda * slack) <= 1e-10 * scale);                // complementary slackness
    const Eigen::Matrix<double, 9, 1> station = 2.0 * w.cwiseProduct(qp.u - r) - qp.lambda * g;
    CHECK(station.norm() <= 1e-10 * scale);                             // stationarity
    CHECK(qp.active == (g.dot(r) + b < 0.0));
    active += qp.active ? 1 : 0;
  }
  CHECK(active > 2000);
  CHECK(active < 8000);
}

TEST_CASE("AEGIS closed-form QP is no worse than any sampled feasible point", "[shield][aegis]") {
  Rng rng(77);
  for (int trial = 0; trial < 200; ++trial) {
    Eigen::Matrix<double, 9, 1> r, g, w;
    for (int i = 0; i < 9; ++i) {
      r[i] = rng.uniform(-2.0, 2.0);
      g[i] = rng.uniform(-1.0, 1.0);
      w[i] = rng.uniform(0.04, 1.0);
    }
    const double b = -std::abs(g.dot(r)) - rng.uniform(0.1, 1.0);  // violated at r
    const auto qp = solve_halfspace_qp<9>(r, g, b, w);
    REQUIRE(qp.active);
    const double best = weighted(qp.u - r, w);
    int feasible_samples = 0;
    for (int k = 0; k < 500; ++k) {
      Eigen::Matrix<double, 9, 1> v = qp.u;
      for (int i = 0; i < 9; ++i) v[i] += rng.uniform(-0.3, 0.3);
      if (g.dot(v) + b < 0.0) continue;
      ++feasible_samples;
      CHECK(weighted(v - r, w) >= best - 1e-12);
    }
    CHECK(feasible_samples > 50);
  }
}

TEST_CASE("AEGIS half-space QP with zero gradient and a violated constraint is infeasible", "[shield][aegis]") {
  Eigen::Matrix<double, 6, 1> r, g, w;
  r << 1, 2, 3, 4, 5, 6;
  g.setZero();
  w.setOnes();
  const auto bad = solve_halfspace_qp<6>(r, g, -0.1, w);
  CHECK_FALSE(bad.feasible);
  CHECK(bad.u == r);
  const auto ok = solve_halfspace_qp<6>(r, g, 0.1, w);  // 0 ≥ −0.1 holds
  CHECK(ok.feasible);
  CHECK_FALSE(ok.active);
  r[0] = std::nan("");
  CHECK_FALSE(solve_halfspace_qp<6>(r, g, 0.1, w).feasible);
}

TEST_CASE("AEGIS shield is the identity when the constraint is inactive", "[shield][aegis]") {
  Rng rng(3);
  for (const auto& params : {AegisParams{}, AegisParams::release(AegisVariant::full)}) {
    const std::vector<Ellipsoid> far{Ellipsoid::sphere(Vec3(3.0, 3.0, 3.0), 0.05)};
    for (int trial = 0; trial < 50; ++trial) {
      AegisShield shield(params);
      const AegisContext ctx{Vec3(0.0, 0.0, 1.0), random_rotation(rng), far};
      shield.reset(ctx);
      const Action a = random_action(rng);
      const auto p = shield.propose(ctx, a);
      CHECK(p.status == AegisStatus::inactive);
      CHECK_FALSE(p.triggered);
      CHECK(p.lambda == 0.0);
      CHECK((p.action - a).norm() < 1e-14);
      CHECK(p.action[6] == a[6]);
      CHECK(p.h > 4.0);
    }
  }
}

TEST_CASE("AEGIS shield step solves its QP exactly for both variants and frames", "[shield][aegis]") {
  Rng rng(99);
  int projected = 0;
  for (int trial = 0; trial < 2000; ++trial) {
    AegisParams params;
    params.variant = trial % 2 == 0 ? AegisVariant::full : AegisVariant::translational;
    params.rotation_frame_fix = (trial / 2) % 2 == 0;
    const Scene s = random_scene(rng, 1, params);
    AegisShield shield(params);
    shield.reset(s.ctx());
    const Vec3 z = shield.directions()[0];
    const auto p = shield.propose(s.ctx(), s.nominal);
    REQUIRE(p.status != AegisStatus::fallback);

    // Rebuild the release's r, g, W independently of the shield.
    const Mat3& r1 = s.rotation;
    const Ellipsoid eef{s.eef_pos + r1 * Vec3(0, 0, -0.08), Vec3(0.06, 0.12, 0.11), r1};
    const auto c = aegis_coefficients(eef, s.obstacles[0], z);
    CHECK(p.h == c.h);
    const bool full = params.variant == AegisVariant::full;
    const Vec3 a_t = s.nominal.head<3>(), a_r = s.nominal.segment<3>(3);
    Eigen::Matrix<double, 9, 1> r, g, w;
    r << 5.0 * r1.transpose() * a_t, (full ? Vec3(5.0 * (params.rotation_frame_fix ? Vec3(r1.transpose() * a_r) : a_r)) : Vec3::Zero()),
        10.0 * c.mu;
    g << 0.2 * c.a_v, (full ? Vec3(0.2 * c.a_omega) : Vec3::Zero()), c.a_z;
    w << Vec3::Constant(1.0 / 25), Vec3::Constant(full ? 1.0 / 25 : 1.0), Vec3::Ones();
    const double slack = g.dot(p.u) + 10.0 * c.h;
    CHECK(slack >= -1e-10);
    CHECK(p.lambda >= 0.0);
    CHECK(std::abs(p.lambda * slack) <= 1e-9);
    Eigen::Matrix<double, 9, 1> station = 2.0 * w.cwiseProduct(p.u - r) - p.lambda * g;
    if (!full) station.segment<3>(3).setZero();
    CHECK(station.norm() <= 1e-9);
    // Output mapping: a_safe = (0.2 R1 u_v, 0.2 [R1] u_ω or 0, a_g).
    CHECK((p.action.head<3>() - 0.2 * r1 * p.u.head<3>()).norm() < 1e-13);
    if (full) {
      const Vec3 rot = 0.2 * (params.rotation_frame_fix ? Vec3(r1 * p.u.segment<3>(3)) : Vec3(p.u.segment<3>(3)));
      CHECK((p.action.segment<3>(3) - rot).norm() < 1e-13);
    } else {
      CHECK(p.action.segment<3>(3).isZero(0.0));
    }
    CHECK(p.action[6] == s.nominal[6]);
    if (p.status == AegisStatus::projected) {
      ++projected;
      CHECK(std::abs(slack) <= 1e-9);
      CHECK(p.triggered);
    }
  }
  CHECK(projected > 200);
}

TEST_CASE("AEGIS z update integrates the QP direction with dt 0.05", "[shield][aegis]") {
  Rng rng(8);
  int projected = 0, inactive = 0;
  for (int trial = 0; trial < 400; ++trial) {
    AegisParams params;
    params.variant = trial % 2 == 0 ? AegisVariant::full : AegisVariant::translational;
    const Scene s = random_scene(rng, 1, params);
    AegisShield shield(params);
    shield.reset(s.ctx());
    const Vec3 p1 = shield.eef_center(s.eef_pos, s.rotation);
    const Vec3 z0 = shield.directions()[0];
    CHECK((z0 - (s.obstacles[0].center - p1).normalized()).norm() < 1e-15);  // z init (§A.4)
    const auto p = shield.propose(s.ctx(), s.nominal);
    const Vec3 u_z = p.u.tail<3>();
    const Vec3 expected = (z0 + 0.05 * (Mat3::Identity() - z0 * z0.transpose()) * u_z).normalized();
    CHECK((shield.directions()[0] - expected).norm() < 1e-14);
    CHECK(std::abs(shield.directions()[0].norm() - 1.0) < 1e-14);
    if (p.status == AegisStatus::inactive) {
      ++inactive;
      const Ellipsoid eef{p1, params.eef_radii, s.rotation};
      CHECK((u_z - 10.0 * aegis_coefficients(eef, s.obstacles[0], z0).mu).norm() < 1e-12);
    } else {
      ++projected;
    }
  }
  CHECK(projected > 20);
  CHECK(inactive > 20);
}

TEST_CASE("AEGIS translational variant discards rotation as the release or passes it through", "[shield][aegis]") {
  Rng rng(21);
  for (int trial = 0; trial < 200; ++trial) {
    AegisParams release = AegisParams::release(AegisVariant::translational);
    release.stale_initial_pose = false;
    AegisParams through = release;
    through.pass_rotation_through = true;
    const Scene s = random_scene(rng, 1, release);
    AegisShield a(release), b(through), c(through);
    a.reset(s.ctx());
    b.reset(s.ctx());
    c.reset(s.ctx());
    const auto pa = a.propose(s.ctx(), s.nominal);
    const auto pb = b.propose(s.ctx(), s.nominal);
    Action other = s.nominal;
    other.segment<3>(3) = -other.segment<3>(3) + Vec3::Constant(0.3);
    const auto pc = c.propose(s.ctx(), other);
    CHECK(pa.action.segment<3>(3).isZero(0.0));                      // release: rotation discarded
    CHECK(pb.action.segment<3>(3) == s.nominal.segment<3>(3));       // untouched, bit for bit
    CHECK(pc.action.segment<3>(3) == other.segment<3>(3));
    CHECK(pa.action.head<3>() == pb.action.head<3>());               // translation independent of
    CHECK(pb.action.head<3>() == pc.action.head<3>());               // the rotation command
    CHECK(pa.action[6] == s.nominal[6]);
    CHECK(a.directions()[0] == b.directions()[0]);
  }
}

TEST_CASE("AEGIS fallback on a numerical QP failure follows the named option", "[shield][aegis]") {
  // Semi-axes of 1e160 are finite but their squares overflow: the coefficients are not finite,
  // the release's solver would return None, and the fallback of §A.6 runs.
  const Mat3 r1 = Eigen::AngleAxisd(0.7, Vec3(1, 2, 3).normalized()).toRotationMatrix();
  const std::vector<Ellipsoid> huge{Ellipsoid{Vec3(0.3, 0.0, 1.0), Vec3::Constant(1e160), Mat3::Identity()}};
  const AegisContext ctx{Vec3(0.0, 0.0, 1.0), r1, huge};
  Action a;
  a << 0.5, -0.2, 0.1, 0.3, -0.4, 0.2, 1.0;

  SECTION("full release: scaled and rotated nominal") {
    AegisShield shield(AegisParams::release(AegisVariant::full));
    shield.reset(ctx);
    const auto p = shield.propose(ctx, a);
    CHECK(p.status == AegisStatus::fallback);
    CHECK((p.action.head<3>() - 0.2 * r1 * a.head<3>()).norm() < 1e-15);
    CHECK((p.action.segment<3>(3) - 0.2 * a.segment<3>(3)).norm() < 1e-15);
    CHECK(p.action[6] == 1.0);
    CHECK(p.triggered);
    CHECK(p.action.allFinite());
    CHECK(shield.directions()[0].allFinite());
  }
  SECTION("translational release: the nominal translation") {
    AegisShield shield(AegisParams::release(AegisVariant::translational));
    shield.reset(ctx);
    const auto p = shield.propose(ctx, a);
    CHECK(p.status == AegisStatus::fallback);
    CHECK(p.action.head<3>() == a.head<3>());
    CHECK(p.action.segment<3>(3).isZero(0.0));
  }
  SECTION("nominal and hold") {
    AegisParams params;
    params.fallback = AegisFallback::nominal;
    AegisShield nominal(params);
    nominal.reset(ctx);
    const auto pn = nominal.propose(ctx, a);
    CHECK(pn.status == AegisStatus::fallback);
    CHECK(pn.action == a);
    CHECK_FALSE(pn.triggered);  // nothing changed
    params.fallback = AegisFallback::hold;
    AegisShield hold(params);
    hold.reset(ctx);
    const auto ph = hold.propose(ctx, a);
    CHECK(ph.status == AegisStatus::fallback);
    CHECK(ph.action.head<6>().isZero(0.0));
    CHECK(ph.action[6] == 1.0);
    CHECK(ph.triggered);
  }
}

TEST_CASE("AEGIS stale initial pose reproduces the release's first step", "[shield][aegis]") {
  Rng rng(4);
  for (int trial = 0; trial < 50; ++trial) {
    const AegisParams fresh_params;
    AegisParams stale_params = fresh_params;
    stale_params.stale_initial_pose = true;
    Scene s = random_scene(rng, 1, fresh_params);
    const AegisContext before = s.ctx();
    AegisContext after = before;
    after.eef_pos += Vec3(rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03));

    AegisShield stale(stale_params), fresh(fresh_params), reference(fresh_params), moved(fresh_params);
    stale.reset(before);
    fresh.reset(before);
    reference.reset(before);
    moved.reset(after);
    const auto ps = stale.propose(after, s.nominal);
    const auto pf = fresh.propose(after, s.nominal);
    const auto pr = reference.propose(before, s.nominal);  // what the release computes
    const auto pm = moved.propose(after, s.nominal);
    CHECK(ps.action == pr.action);   // stale: first QP at the reset pose
    CHECK(ps.h == pr.h);
    CHECK(pf.action == pm.action);   // fresh: pose and z from the current context
    CHECK(pf.h == pm.h);
    CHECK(ps.h != pf.h);
    // From the second step on, the stale shield reads the current pose.
    const Vec3 z1 = stale.directions()[0];
    const auto ps2 = stale.propose(after, s.nominal);
    const Ellipsoid eef_after{stale.eef_center(after.eef_pos, after.eef_rotation), stale_params.eef_radii,
                              after.eef_rotation};
    CHECK(ps2.h == aegis_barrier(eef_after, s.obstacles[0], z1));
    CHECK(ps2.h != ps.h);
  }
}

TEST_CASE("AEGIS rotation frame fix changes only the frame of the rotation channel", "[shield][aegis]") {
  Rng rng(31);
  int differing = 0;
  for (int trial = 0; trial < 300; ++trial) {
    AegisParams fixed;
    AegisParams faithful = fixed;
    faithful.rotation_frame_fix = false;
    const Scene s = random_scene(rng, 1, fixed);
    AegisShield a(fixed), b(faithful);
    a.reset(s.ctx());
    b.reset(s.ctx());
    const auto pa = a.propose(s.ctx(), s.nominal);
    const auto pb = b.propose(s.ctx(), s.nominal);
    if (pa.status == AegisStatus::inactive && pb.status == AegisStatus::inactive) {
      CHECK((pa.action - pb.action).norm() < 1e-14);  // the identity either way
    } else if ((pa.action - pb.action).norm() > 1e-9) {
      ++differing;
    }
    // With R1 = I both frames agree exactly.
    Scene si = s;
    si.rotation = Mat3::Identity();
    AegisShield c(fixed), d(faithful);
    c.reset(si.ctx());
    d.reset(si.ctx());
    CHECK((c.propose(si.ctx(), si.nominal).action - d.propose(si.ctx(), si.nominal).action).norm() < 1e-14);
  }
  CHECK(differing > 20);
}

TEST_CASE("AEGIS selection constrains the designated or the most critical obstacle", "[shield][aegis]") {
  Rng rng(55);
  for (int trial = 0; trial < 100; ++trial) {
    AegisParams critical;
    critical.selection = AegisSelection::most_critical;
    const Scene s = random_scene(rng, 5, critical);
    AegisShield shield(critical);
    shield.reset(s.ctx());
    const auto p = shield.propose(s.ctx(), s.nominal);
    REQUIRE(p.constrained_obstacle >= 0);
    CHECK(p.h == p.min_h);

    AegisParams designated;
    designated.designated_obstacle = 3;
    AegisShield d(designated);
    d.reset(s.ctx());
    const auto pd = d.propose(s.ctx(), s.nominal);
    CHECK(pd.constrained_obstacle == 3);
    CHECK(pd.h >= pd.min_h);
    // Every obstacle's z moved (unconstrained ones by their reference 10 μ_j).
    for (std::size_t j = 0; j < 5; ++j) CHECK(std::abs(d.directions()[j].norm() - 1.0) < 1e-14);
  }
}

// Euclidean gap between an ellipsoid and a sphere, by dense sampling of the ellipsoid surface.
double sampled_gap(const Ellipsoid& e, const Vec3& c, double r) {
  double best = 1e9;
  for (int i = 0; i <= 90; ++i) {
    const double th = M_PI * i / 90.0;
    for (int k = 0; k < 180; ++k) {
      const double ph = 2.0 * M_PI * k / 180.0;
      const Vec3 unit(std::sin(th) * std::cos(ph), std::sin(th) * std::sin(ph), std::cos(th));
      const Vec3 s = e.center + e.rotation * e.radii.cwiseProduct(unit);
      best = std::min(best, (s - c).norm() - r);
    }
  }
  return best;
}

TEST_CASE("AEGIS keeps the end effector clear of an obstacle in closed loop", "[shield][aegis]") {
  // The nominal drives straight through a sphere; translation integrates at 0.05 m per unit action
  // per step (robosuite OSC scaling, §A.4). h > 0 certifies a separating plane; in discrete time
  // h may dip by O(dt²) below zero, so the true gap is checked as well.
  for (const auto variant : {AegisVariant::full, AegisVariant::translational}) {
    AegisParams params;
    params.variant = variant;
    AegisShield shield(params);
    const Vec3 c(0.5, 0.02, 1.0);
    const double r = 0.06;
    const std::vector<Ellipsoid> obstacle{Ellipsoid::sphere(c, r)};
    AegisContext ctx{Vec3(0.0, 0.0, 1.08), Mat3::Identity(), obstacle};
    AegisContext open_loop = ctx;
    shield.reset(ctx);
    Action a = Action::Zero();
    a[0] = 1.0;
    double min_h = 1e9, min_gap = 1e9, open_gap = 1e9;
    bool any_triggered = false;
    for (int step = 0; step < 40; ++step) {
      const auto p = shield.propose(ctx, a);
      min_h = std::min(min_h, p.h);
      any_triggered = any_triggered || p.triggered;
      ctx.eef_pos += 0.05 * p.action.head<3>();
      open_loop.eef_pos += 0.05 * a.head<3>();
      const Ellipsoid eef{shield.eef_center(ctx.eef_pos, ctx.eef_rotation), params.eef_radii, ctx.eef_rotation};
      const Ellipsoid eef_open{shield.eef_center(open_loop.eef_pos, open_loop.eef_rotation), params.eef_radii,
                               open_loop.eef_rotation};
      min_gap = std::min(min_gap, sampled_gap(eef, c, r));
      open_gap = std::min(open_gap, sampled_gap(eef_open, c, r));
    }
    CHECK(any_triggered);
    CHECK(min_h > -1e-3);
    CHECK(min_gap > 0.0);
    CHECK(open_gap < -0.05);  // without the shield the same nominal runs through the obstacle
  }
}

TEST_CASE("AEGIS bad input is an error at reset and a status per step", "[shield][aegis]") {
  const std::vector<Ellipsoid> ok{Ellipsoid::sphere(Vec3(0.4, 0.0, 1.0), 0.05)};
  AegisShield shield;
  const AegisContext ctx{Vec3(0.0, 0.0, 1.0), Mat3::Identity(), ok};

  std::vector<Ellipsoid> bad = ok;
  bad[0].radii[1] = 0.0;
  try {
    shield.reset({ctx.eef_pos, ctx.eef_rotation, bad});
    FAIL("non-positive radius accepted");
  } catch (const failbank::invalid_argument& e) {
    CHECK(std::string(e.what()).find("radii") != std::string::npos);
    CHECK(std::string(e.what()).find("obstacle 0") != std::string::npos);
  }
  bad = ok;
  bad[0].center[2] = std::numeric_limits<double>::infinity();
  CHECK_THROWS_AS(shield.reset({ctx.eef_pos, ctx.eef_rotation, bad}), failbank::invalid_argument);
  bad = ok;
  bad[0].rotation(0, 1) = 0.5;  // not orthonormal
  CHECK_THROWS_AS(shield.reset({ctx.eef_pos, ctx.eef_rotation, bad}), failbank::invalid_argument);

  AegisParams p;
  p.dt = -0.05;
  CHECK_THROWS_AS(AegisShield(p), failbank::invalid_argument);
  p = AegisParams{};
  p.eef_radii[0] = -0.06;
  CHECK_THROWS_AS(AegisShield(p), failbank::invalid_argument);
  p = AegisParams{};
  p.designated_obstacle = 1;
  AegisShield out_of_range(p);
  CHECK_THROWS_AS(out_of_range.reset(ctx), failbank::invalid_argument);

  shield.reset(ctx);
  Action a = Action::Zero();
  a[0] = std::nan("");
  const auto pn = shield.propose(ctx, a);
  CHECK(pn.status == AegisStatus::invalid_input);
  CHECK(pn.action.allFinite());
  CHECK(pn.action.head<6>().isZero(0.0));
  AegisContext nan_pose = ctx;
  nan_pose.eef_pos[1] = std::nan("");
  CHECK(shield.propose(nan_pose, Action::Zero()).status == AegisStatus::invalid_input);
  // The obstacle count is fixed by reset().
  const std::vector<Ellipsoid> two{ok[0], ok[0]};
  CHECK_THROWS_AS(shield.propose({ctx.eef_pos, ctx.eef_rotation, two}, Action::Zero()), failbank::dimension_error);
}

TEST_CASE("AEGIS with no obstacles passes the nominal through", "[shield][aegis]") {
  AegisShield shield(AegisParams::release(AegisVariant::translational));
  const AegisContext ctx{Vec3(0.0, 0.0, 1.0), Mat3::Identity(), {}};
  shield.reset(ctx);
  Action a;
  a << 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, -1.0;
  const auto p = shield.propose(ctx, a);
  CHECK(p.action == a);
  CHECK(p.status == AegisStatus::inactive);
  CHECK_FALSE(p.triggered);
}

TEST_CASE("AEGIS end-effector semi-axes follow the instruction", "[shield][aegis]") {
  CHECK(AegisParams::eef_radii_for("pick up the milk and place it in the basket") == Vec3(0.06, 0.12, 0.20));
  CHECK(AegisParams::eef_radii_for("put the orange juice in the basket").z() == 0.20);
  CHECK(AegisParams::eef_radii_for("pick up the alphabet soup").z() == 0.20);
  CHECK(AegisParams::eef_radii_for("put the bowl on the plate") == Vec3(0.06, 0.12, 0.11));
}

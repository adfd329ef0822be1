#include <catch2/catch.hpp>

#include <cmath>
#include <limits>
#include <string>

#include <Eigen/Geometry>

#include "failbank/core/rng.hpp"
#include "failbank/shield/cbf_config.hpp"
#include "failbank/shield/ellipsoid_barrier.hpp"
#include "failbank/shield/sphere_barrier.hpp"

#include "random_geometry.hpp"

using namespace failbank;
using namespace failbank::shield;

using failbank::test::random_rotation;

namespace {

// Central differences of h, step 1e-6: truncation O(1e-12 · h''') plus rounding O(1e-16 / 1e-6).
template <class B>
Vec3 fd_gradient(const B& b, const Vec3& x) {
  Vec3 g;
  const double step = 1e-6;
  for (int i = 0; i < 3; ++i) {
    Vec3 xp = x, xm = x;
    xp[i] += step;
    xm[i] -= step;
    g[i] = (b.evaluate(xp).h - b.evaluate(xm).h) / (2 * step);
  }
  return g;
}

}  // namespace

TEST_CASE("CbfConfig defaults are the paper constants and validation names the field", "[shield][config]") {
  const CbfConfig cfg;
  REQUIRE(cfg.alpha == 3.0);
  REQUIRE(cfg.max_translation == 1.0);
  REQUIRE(cfg.eef_radius == 0.03);
  REQUIRE(cfg.obstacle_radius == 0.04);
  REQUIRE(cfg.margin == 0.02);
  REQUIRE(cfg.override_eps == 1e-6);
  REQUIRE_NOTHROW(cfg.validate());

  auto expect_bad = [](CbfConfig c, const std::string& field) {
    try {
      c.validate(ErrorSite{"teacher.json", "", ""});
      FAIL("accepted a bad " << field);
    } catch (const invalid_argument& e) {
      REQUIRE(std::string(e.what()).find(field) != std::string::npos);
      REQUIRE(std::string(e.what()).find("teacher.json") != std::string::npos);
    }
  };
  CbfConfig c;
  c.alpha = 0.0;
  expect_bad(c, "alpha");
  c = {};
  c.max_translation = -1.0;
  expect_bad(c, "max_translation");
  c = {};
  c.obstacle_radius = 0.0;  // zero radius
  expect_bad(c, "obstacle_radius");
  c = {};
  c.eef_radius = -0.01;
  expect_bad(c, "eef_radius");
  c = {};
  c.margin = std::numeric_limits<double>::quiet_NaN();
  expect_bad(c, "margin");
  c = {};
  c.override_eps = std::numeric_limits<double>::infinity();
  expect_bad(c, "override_eps");
  c = {};
  c.eef_radius = 0.0;  // allowed: >= 0
  c.margin = 0.0;
  REQUIRE_NOTHROW(c.validate());
}

TEST_CASE("Sphere distance barrier reproduces the release value d minus 0.09", "[shield][barrier]") {
  const auto b = SphereDistanceBarrier::make(Ellipsoid::sphere(Vec3(0.5, 0.1, 0.9), 0.04), CbfConfig{});
  const BarrierValue v = b.evaluate(Vec3(0.62, 0.1, 0.9));
  REQUIRE(v.h == Approx(0.12 - 0.09).margin(1e-15));
  REQUIRE(v.grad.isApprox(Vec3::UnitX()));
  // At the centre the release picks e_x as the normal and h = -0.09.
  const BarrierValue c = b.evaluate(Vec3(0.5, 0.1, 0.9));
  REQUIRE(c.grad == Vec3::UnitX());
  REQUIRE(c.h == Approx(-0.09));
}

TEST_CASE("Sphere distance barrier gradient matches finite differences", "[shield][barrier]") {
  Rng rng(11);
  for (int trial = 0; trial < 200; ++trial) {
    Ellipsoid e = Ellipsoid::sphere(Vec3(rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1)), 0.04);
    if (trial % 2 == 1) {  // anisotropic, rotated: the gradient has the support-radius term
      e.radii = Vec3(rng.uniform(0.02, 0.2), rng.uniform(0.02, 0.2), rng.uniform(0.02, 0.2));
      e.rotation = random_rotation(rng);
    }
    const auto b = SphereDistanceBarrier::make(e, CbfConfig{});
    Vec3 dir(rng.normal(), rng.normal(), rng.normal());
    const Vec3 x = e.center + rng.uniform(0.05, 0.6) * dir.normalized();
    const Vec3 g = b.evaluate(x).grad;
    REQUIRE((g - fd_gradient(b, x)).norm() < 1e-7);
  }
}

TEST_CASE("Sphere distance barrier release_normal keeps n for an ellipsoid and equals the gradient for a sphere",
          "[shield][barrier]") {
  Ellipsoid e{Vec3::Zero(), Vec3(0.05, 0.1, 0.2), Mat3::Identity()};
  auto b = SphereDistanceBarrier::make(e, CbfConfig{});
  const Vec3 x(0.3, 0.2, 0.1);
  const Vec3 exact = b.evaluate(x).grad;
  b.release_normal = true;
  const Vec3 n = b.evaluate(x).grad;
  REQUIRE(n.isApprox(x.normalized()));
  REQUIRE((exact - n).norm() > 1e-3);  // the support-radius term matters here
  auto s = SphereDistanceBarrier::make(Ellipsoid::sphere(Vec3::Zero(), 0.04), CbfConfig{});
  const Vec3 gs = s.evaluate(x).grad;
  s.release_normal = true;
  REQUIRE(s.evaluate(x).grad == gs);
}

TEST_CASE("Ellipsoid quadratic barrier value and gradient match the paper form", "[shield][barrier]") {
  Rng rng(5);
  for (int trial = 0; trial < 200; ++trial) {
    Ellipsoid e{Vec3(rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1)),
                Vec3(rng.uniform(0.02, 0.2), rng.uniform(0.02, 0.2), rng.uniform(0.02, 0.2)), random_rotation(rng)};
    const CbfConfig cfg;
    const auto b = EllipsoidQuadraticBarrier::make(e, cfg);
    const Vec3 x = e.center + Vec3(rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5));
    // h from an independent route: P = R diag(s²) Rᵀ with s = radii + r_eef + m, h = dᵀP⁻¹d − 1.
    const Vec3 s = e.radii.array() + (cfg.eef_radius + cfg.margin);
    const Mat3 p = e.rotation * s.cwiseProduct(s).asDiagonal() * e.rotation.transpose();
    const Vec3 d = x - e.center;
    const double h = d.dot(p.inverse() * d) - 1.0;
    const BarrierValue v = b.evaluate(x);
    REQUIRE(v.h == Approx(h).epsilon(1e-10).margin(1e-12));
    REQUIRE((v.grad - fd_gradient(b, x)).norm() < 1e-6 * std::max(1.0, v.grad.norm()));
    // On the inflated surface h = 0: a point at distance s_0 along the body x axis.
    const Vec3 surface = e.center + e.rotation.col(0) * s[0];
    REQUIRE(b.evaluate(surface).h == Approx(0.0).margin(1e-12));
  }
}

TEST_CASE("Ellipsoid quadratic barrier refuses non positive definite and non finite shapes", "[shield][barrier]") {
  const ErrorSite where{"", "box_1", "obstacles"};
  Mat3 p = Mat3::Identity() * 0.01;
  REQUIRE_NOTHROW(EllipsoidQuadraticBarrier::from_shape(Vec3::Zero(), p, where));
  const auto ok = EllipsoidQuadraticBarrier::from_shape(Vec3::Zero(), p, where);
  REQUIRE(ok.evaluate(Vec3(0.2, 0, 0)).h == Approx(3.0));

  auto expect_bad = [&](const Vec3& c, const Mat3& shape, const std::string& field) {
    try {
      (void)EllipsoidQuadraticBarrier::from_shape(c, shape, where);
      FAIL("accepted bad " << field);
    } catch (const invalid_argument& e) {
      const std::string msg = e.what();
      REQUIRE(msg.find("box_1") != std::string::npos);
      REQUIRE(msg.find(field) != std::string::npos);
    }
  };
  Mat3 indefinite = Mat3::Identity();
  indefinite(2, 2) = -0.5;
  expect_bad(Vec3::Zero(), indefinite, "shape");
  Mat3 singular = Mat3::Identity();
  singular(1, 1) = 0.0;
  expect_bad(Vec3::Zero(), singular, "shape");
  Mat3 asym = Mat3::Identity();
  asym(0, 1) = 0.3;
  expect_bad(Vec3::Zero(), asym, "shape");
  Mat3 nan = Mat3::Identity();
  nan(0, 0) = std::numeric_limits<double>::quiet_NaN();
  expect_bad(Vec3::Zero(), nan, "shape");
  expect_bad(Vec3(std::numeric_limits<double>::infinity(), 0, 0), p, "center");
}

TEST_CASE("Ellipsoid validation refuses zero radius and non finite geometry", "[shield][barrier]") {
  const ErrorSite where{"", "box_1", "obstacles"};
  REQUIRE_NOTHROW(validate(Ellipsoid::sphere(Vec3(0, 0, 1), 0.04), where));
  auto expect_bad = [&](const Ellipsoid& e, const std::string& field) {
    try {
      validate(e, where);
      FAIL("accepted bad " << field);
    } catch (const invalid_argument& err) {
      const std::string msg = err.what();
      REQUIRE(msg.find("box_1") != std::string::npos);
      REQUIRE(msg.find(field) != std::string::npos);
    }
  };
  expect_bad(Ellipsoid::sphere(Vec3::Zero(), 0.0), "radii");
  expect_bad(Ellipsoid::sphere(Vec3(std::numeric_limits<double>::quiet_NaN(), 0, 0), 0.04), "center");
  Ellipsoid e = Ellipsoid::sphere(Vec3::Zero(), 0.04);
  e.rotation(0, 0) = 2.0;
  expect_bad(e, "rotation");
  e.rotation = -Mat3::Identity();  // a reflection, det -1
  expect_bad(e, "rotation");
}

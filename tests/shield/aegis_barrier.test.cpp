// The AEGIS separating-hyperplane barrier (aegis-arena-openpi.md §A.3): hand-computed values and
// every derivative against central finite differences.
#include <catch2/catch.hpp>

#include <Eigen/Geometry>

#include <cmath>

#include "failbank/core/rng.hpp"
#include "failbank/shield/aegis_barrier.hpp"

#include "random_geometry.hpp"

using failbank::Mat3;
using failbank::Rng;
using failbank::Vec3;
using failbank::shield::aegis_barrier;
using failbank::shield::aegis_coefficients;
using failbank::shield::AegisBarrier;
using failbank::shield::Ellipsoid;

using failbank::test::random_rotation;
using failbank::test::random_unit;

namespace {

Mat3 so3_exp(const Vec3& w) {
  const double t = w.norm();
  if (t == 0.0) return Mat3::Identity();
  return Eigen::AngleAxisd(t, w / t).toRotationMatrix();
}

// The release's formula with z NOT normalised (μ is its derivative with the −1 held constant).
double h_unnormalised(const Ellipsoid& e1, const Ellipsoid& e2, const Vec3& z) {
  const Mat3 q1_inv = e1.rotation * e1.radii.cwiseInverse().asDiagonal() * e1.rotation.transpose();
  const Mat3 q2 = e2.rotation * e2.radii.asDiagonal() * e2.rotation.transpose();
  const Vec3 a = q1_inv * z;
  return ((e2.center - e1.center).dot(a) - (q2 * a).norm() - 1.0) / a.norm();
}

struct Pair {
  Ellipsoid eef, obstacle;
  Vec3 z;
};

Pair random_pair(Rng& rng) {
  Pair p;
  p.eef = Ellipsoid{Vec3(rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(0.8, 1.2)),
                    Vec3(rng.uniform(0.04, 0.15), rng.uniform(0.04, 0.15), rng.uniform(0.04, 0.15)),
                    random_rotation(rng)};
  const Vec3 dir = random_unit(rng);
  p.obstacle = Ellipsoid{p.eef.center + rng.uniform(0.15, 0.5) * dir,
                         Vec3(rng.uniform(0.02, 0.12), rng.uniform(0.02, 0.12), rng.uniform(0.02, 0.12)),
                         random_rotation(rng)};
  // z near the centre direction (as AEGIS initialises it), perturbed so no derivative vanishes.
  p.z = (dir + 0.3 * random_unit(rng)).normalized();
  return p;
}

}  // namespace

TEST_CASE("AEGIS barrier of two spheres along the centre line is the surface gap", "[shield][aegis]") {
  const Ellipsoid e1 = Ellipsoid::sphere(Vec3(0.1, -0.2, 1.0), 0.07);
  const Ellipsoid e2 = Ellipsoid::sphere(Vec3(0.1 + 0.4, -0.2, 1.0), 0.05);
  CHECK(aegis_barrier(e1, e2, Vec3::UnitX()) == Approx(0.4 - 0.07 - 0.05).margin(1e-15));
  // z need not be unit: it is normalised first.
  CHECK(aegis_barrier(e1, e2, 3.0 * Vec3::UnitX()) == Approx(0.28).margin(1e-15));
  // Overlapping spheres give a negative barrier of the overlap depth.
  const Ellipsoid e3 = Ellipsoid::sphere(Vec3(0.1 + 0.1, -0.2, 1.0), 0.05);
  CHECK(aegis_barrier(e1, e3, Vec3::UnitX()) == Approx(0.1 - 0.12).margin(1e-15));
}

TEST_CASE("AEGIS barrier with a tilted plane is D cos theta minus both radii", "[shield][aegis]") {
  const Ellipsoid e1 = Ellipsoid::sphere(Vec3::Zero(), 0.06);
  const Ellipsoid e2 = Ellipsoid::sphere(Vec3(0.5, 0.0, 0.0), 0.04);
  for (double theta : {0.0, 0.3, 0.9, 1.4}) {
    const Vec3 z(std::cos(theta), std::sin(theta), 0.0);
    CHECK(aegis_barrier(e1, e2, z) == Approx(0.5 * std::cos(theta) - 0.06 - 0.04).margin(1e-14));
  }
}

TEST_CASE("AEGIS barrier uses the semi-axis the rotation turns onto the normal", "[shield][aegis]") {
  // E1 semi-axes (0.06, 0.12, 0.11) rotated 90 deg about z: its extent along world x is 0.12.
  const Mat3 rz = Eigen::AngleAxisd(M_PI / 2, Vec3::UnitZ()).toRotationMatrix();
  const Ellipsoid e1{Vec3::Zero(), Vec3(0.06, 0.12, 0.11), rz};
  const Mat3 ry = Eigen::AngleAxisd(M_PI / 2, Vec3::UnitY()).toRotationMatrix();
  // E2 semi-axes (0.03, 0.05, 0.09) rotated 90 deg about y: its extent along world x is 0.09.
  const Ellipsoid e2{Vec3(0.6, 0.0, 0.0), Vec3(0.03, 0.05, 0.09), ry};
  CHECK(aegis_barrier(e1, e2, Vec3::UnitX()) == Approx(0.6 - 0.12 - 0.09).margin(1e-14));
  CHECK(aegis_barrier(e1, e2, Vec3::UnitX()) == Approx(aegis_coefficients(e1, e2, Vec3::UnitX()).h).margin(0.0));
}

TEST_CASE("AEGIS barrier as a Barrier returns h and its position gradient", "[shield][aegis]") {
  Rng rng(11);
  const Pair p = random_pair(rng);
  const AegisBarrier b{p.obstacle, p.eef.radii, p.eef.rotation, p.z};
  const auto v = b.evaluate(p.eef.center);
  CHECK(v.h == Approx(aegis_barrier(p.eef, p.obstacle, p.z)).margin(1e-15));
  const auto c = aegis_coefficients(p.eef, p.obstacle, p.z, 0.0);
  CHECK((v.grad - c.grad_p).norm() < 1e-14);
}

TEST_CASE("AEGIS derivatives match central finite differences", "[shield][aegis]") {
  Rng rng(2026);
  const double step = 1e-6;
  int checked = 0;
  for (int trial = 0; trial < 200; ++trial) {
    const Pair p = random_pair(rng);
    const auto c = aegis_coefficients(p.eef, p.obstacle, p.z, 0.0);
    const double scale = 1.0 + std::abs(c.h);
    for (int i = 0; i < 3; ++i) {
      const Vec3 e = Vec3::Unit(i);
      // ∂h/∂p1 (world).
      Ellipsoid plus = p.eef, minus = p.eef;
      plus.center += step * e;
      minus.center -= step * e;
      const double fd_p = (aegis_barrier(plus, p.obstacle, p.z) - aegis_barrier(minus, p.obstacle, p.z)) / (2 * step);
      CHECK(c.grad_p[i] == Approx(fd_p).margin(1e-6 * scale));
      // a_v: body-frame linear velocity, p1 moves along R1 e.
      plus = p.eef;
      minus = p.eef;
      plus.center += step * (p.eef.rotation * e);
      minus.center -= step * (p.eef.rotation * e);
      const double fd_v = (aegis_barrier(plus, p.obstacle, p.z) - aegis_barrier(minus, p.obstacle, p.z)) / (2 * step);
      CHECK(c.a_v[i] == Approx(fd_v).margin(1e-6 * scale));
      // a_ω: body angular velocity R1 ← R1 exp(ε ê), p1 and z fixed.
      plus = p.eef;
      minus = p.eef;
      plus.rotation = p.eef.rotation * so3_exp(step * e);
      minus.rotation = p.eef.rotation * so3_exp(-step * e);
      const double fd_w = (aegis_barrier(plus, p.obstacle, p.z) - aegis_barrier(minus, p.obstacle, p.z)) / (2 * step);
      CHECK(c.a_omega[i] == Approx(fd_w).margin(1e-5 * scale));
      // μ: derivative of the unnormalised formula.
      const double fd_mu =
          (h_unnormalised(p.eef, p.obstacle, p.z + step * e) - h_unnormalised(p.eef, p.obstacle, p.z - step * e)) /
          (2 * step);
      CHECK(c.mu[i] == Approx(fd_mu).margin(1e-5 * scale));
      // a_z: derivative of h(z/‖z‖), i.e. along the sphere.
      const double fd_z =
          (aegis_barrier(p.eef, p.obstacle, p.z + step * e) - aegis_barrier(p.eef, p.obstacle, p.z - step * e)) /
          (2 * step);
      CHECK(c.a_z[i] == Approx(fd_z).margin(1e-5 * scale));
      ++checked;
    }
  }
  CHECK(checked == 600);
}

TEST_CASE("AEGIS release regularisers change the coefficients only negligibly", "[shield][aegis]") {
  Rng rng(5);
  for (int trial = 0; trial < 50; ++trial) {
    const Pair p = random_pair(rng);
    const auto exact = aegis_coefficients(p.eef, p.obstacle, p.z, 0.0);
    const auto reg = aegis_coefficients(p.eef, p.obstacle, p.z);  // eps = 1e-10 as the release
    CHECK(reg.h == exact.h);  // compute_h_ij has no regulariser
    CHECK((reg.a_v - exact.a_v).norm() <= 1e-8 * (1.0 + exact.a_v.norm()));
    CHECK((reg.a_omega - exact.a_omega).norm() <= 1e-8 * (1.0 + exact.a_omega.norm()));
    CHECK((reg.mu - exact.mu).norm() <= 1e-8 * (1.0 + exact.mu.norm()));
  }
}

TEST_CASE("AEGIS direction gradient ascent finds a better separating plane", "[shield][aegis]") {
  // With the obstacle off the initial z, ascending a_z raises h towards the best plane.
  const Ellipsoid e1{Vec3::Zero(), Vec3(0.06, 0.12, 0.11), Mat3::Identity()};
  const Ellipsoid e2{Vec3(0.3, 0.25, 0.0), Vec3(0.05, 0.05, 0.05), Mat3::Identity()};
  Vec3 z = Vec3::UnitX();
  const double h0 = aegis_barrier(e1, e2, z);
  for (int it = 0; it < 200; ++it) z = (z + 0.05 * 10.0 * aegis_coefficients(e1, e2, z).a_z).normalized();
  const double h1 = aegis_barrier(e1, e2, z);
  CHECK(h1 > h0 + 0.01);
  CHECK(aegis_coefficients(e1, e2, z).a_z.norm() < 1e-3);  // near a stationary plane
}

// Minimum-volume enclosing ellipsoid (Khachiyan): containment, recovery of a known ellipsoid,
// optimality against perturbations, and clear errors on degenerate input.
#include <catch2/catch.hpp>

#include <Eigen/Geometry>

#include <cmath>
#include <string>
#include <vector>

#include "failbank/core/rng.hpp"
#include "failbank/shield/mvee.hpp"

#include "random_geometry.hpp"

using failbank::Mat3;
using failbank::Rng;
using failbank::Vec3;
using failbank::shield::Ellipsoid;
using failbank::shield::fit_mvee;
using failbank::shield::fit_mvee_report;
using failbank::shield::MveeOptions;

using failbank::test::random_rotation;
using failbank::test::random_unit;

namespace {

double mahalanobis(const Ellipsoid& e, const Vec3& p) {
  const Vec3 local = e.rotation.transpose() * (p - e.center);
  return local.cwiseQuotient(e.radii).squaredNorm();
}

std::vector<Vec3> surface_points(Rng& rng, const Ellipsoid& e, int n) {
  std::vector<Vec3> pts;
  for (int i = 0; i < n; ++i) pts.push_back(e.center + e.rotation * e.radii.cwiseProduct(random_unit(rng)));
  return pts;
}

}  // namespace

TEST_CASE("MVEE contains every point of random clouds", "[shield][mvee]") {
  Rng rng(17);
  for (int trial = 0; trial < 30; ++trial) {
    std::vector<Vec3> pts;
    const int n = 10 + static_cast<int>(rng.uniform_index(200));
    const Vec3 offset(rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.9, 1.2));
    for (int i = 0; i < n; ++i)
      pts.push_back(offset + Vec3(rng.uniform(-0.05, 0.05), rng.uniform(-0.1, 0.1), rng.uniform(-0.03, 0.03)));
    const auto fit = fit_mvee_report(pts);
    CHECK(fit.converged);
    double worst = 0.0;
    for (const auto& p : pts) worst = std::max(worst, mahalanobis(fit.ellipsoid, p));
    CHECK(worst <= 1.0 + 1e-12);
    CHECK(worst >= 1.0 - 1e-6);  // tight: some point lies on the boundary
    CHECK((fit.ellipsoid.rotation.transpose() * fit.ellipsoid.rotation - Mat3::Identity()).norm() < 1e-12);
    CHECK(fit.ellipsoid.rotation.determinant() > 0.0);
    CHECK(fit.ellipsoid.radii[0] >= fit.ellipsoid.radii[1]);  // descending, as fit_ellipse
    CHECK(fit.ellipsoid.radii[1] >= fit.ellipsoid.radii[2]);
  }
}

TEST_CASE("MVEE of points on an ellipsoid surface recovers that ellipsoid", "[shield][mvee]") {
  Rng rng(3);
  for (int trial = 0; trial < 10; ++trial) {
    const Ellipsoid truth{Vec3(rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.9, 1.2)),
                          Vec3(0.12, 0.07, 0.04) * rng.uniform(0.8, 1.2), random_rotation(rng)};
    const auto pts = surface_points(rng, truth, 400);
    const Ellipsoid fit = fit_mvee(pts);
    CHECK((fit.center - truth.center).norm() < 1e-4);
    for (int k = 0; k < 3; ++k) CHECK(fit.radii[k] == Approx(truth.radii[k]).epsilon(1e-3));
    // Same set: the shape matrices agree (axes may flip sign).
    const Mat3 a_fit = fit.rotation * fit.radii.cwiseAbs2().cwiseInverse().asDiagonal() * fit.rotation.transpose();
    const Mat3 a_true =
        truth.rotation * truth.radii.cwiseAbs2().cwiseInverse().asDiagonal() * truth.rotation.transpose();
    CHECK((a_fit - a_true).norm() / a_true.norm() < 5e-3);
  }
}

TEST_CASE("MVEE volume cannot be reduced by perturbing the fit", "[shield][mvee]") {
  // Any enclosing ellipsoid near the fit has at least its volume (within the tolerance).
  Rng rng(41);
  std::vector<Vec3> pts;
  for (int i = 0; i < 60; ++i) pts.push_back(Vec3(rng.normal() * 0.05, rng.normal() * 0.02, rng.normal() * 0.08));
  const auto fit = fit_mvee_report(pts);
  const double vol = fit.ellipsoid.radii.prod();
  for (int k = 0; k < 500; ++k) {
    Mat3 a = fit.shape;
    Mat3 e;
    for (int i = 0; i < 9; ++i) e(i / 3, i % 3) = rng.uniform(-0.02, 0.02);
    a = a + a * (e + e.transpose());  // a nearby symmetric shape
    Vec3 c = fit.ellipsoid.center + Vec3(rng.uniform(-1e-3, 1e-3), rng.uniform(-1e-3, 1e-3), rng.uniform(-1e-3, 1e-3));
    const Eigen::SelfAdjointEigenSolver<Mat3> eig(a);
    if (eig.eigenvalues().minCoeff() <= 0.0) continue;
    double worst = 0.0;
    for (const auto& p : pts) worst = std::max(worst, (p - c).dot(a * (p - c)));
    a /= worst;  // scale to enclose everything
    const double v = 1.0 / std::sqrt(a.determinant());
    CHECK(v >= vol * (1.0 - 1e-5));
  }
}

TEST_CASE("MVEE degenerate input gives a clear error", "[shield][mvee]") {
  const std::vector<Vec3> three{Vec3(0, 0, 0), Vec3(1, 0, 0), Vec3(0, 1, 0)};
  try {
    (void)fit_mvee(three);
    FAIL("three points accepted");
  } catch (const failbank::invalid_argument& e) {
    CHECK(std::string(e.what()).find("at least 4 points") != std::string::npos);
  }
  // Coplanar cloud (z = 0).
  std::vector<Vec3> flat;
  Rng rng(1);
  for (int i = 0; i < 50; ++i) flat.push_back(Vec3(rng.uniform(-1, 1), rng.uniform(-1, 1), 0.0));
  try {
    (void)fit_mvee(flat);
    FAIL("coplanar points accepted");
  } catch (const failbank::invalid_argument& e) {
    CHECK(std::string(e.what()).find("degenerate") != std::string::npos);
  }
  // Collinear and coincident clouds.
  std::vector<Vec3> line, same;
  for (int i = 0; i < 20; ++i) {
    line.push_back(Vec3(0.1, 0.2, 0.3) * i);
    same.push_back(Vec3(0.4, 0.4, 1.0));
  }
  CHECK_THROWS_AS(fit_mvee(line), failbank::invalid_argument);
  CHECK_THROWS_AS(fit_mvee(same), failbank::invalid_argument);
  // Non-finite coordinates name the point.
  std::vector<Vec3> nan_cloud = surface_points(rng, Ellipsoid::sphere(Vec3::Zero(), 1.0), 10);
  nan_cloud[7].y() = std::nan("");
  try {
    (void)fit_mvee(nan_cloud);
    FAIL("NaN accepted");
  } catch (const failbank::invalid_argument& e) {
    CHECK(std::string(e.what()).find("point 7") != std::string::npos);
  }
  MveeOptions bad;
  bad.tolerance = 0.0;
  CHECK_THROWS_AS(fit_mvee(surface_points(rng, Ellipsoid::sphere(Vec3::Zero(), 1.0), 10), bad),
                  failbank::invalid_argument);
}

TEST_CASE("MVEE reports an iteration cap and still encloses the points", "[shield][mvee]") {
  Rng rng(9);
  const auto pts = surface_points(rng, Ellipsoid{Vec3::Zero(), Vec3(0.3, 0.1, 0.05), random_rotation(rng)}, 200);
  MveeOptions capped;
  capped.max_iterations = 3;
  const auto fit = fit_mvee_report(pts, capped);
  CHECK_FALSE(fit.converged);
  CHECK(fit.iterations == 3);
  for (const auto& p : pts) CHECK(mahalanobis(fit.ellipsoid, p) <= 1.0 + 1e-12);
}

TEST_CASE("MVEE is deterministic", "[shield][mvee]") {
  Rng a(5), b(5);
  const auto pa = surface_points(a, Ellipsoid{Vec3(0, 0, 1), Vec3(0.1, 0.2, 0.3), Mat3::Identity()}, 100);
  const auto pb = surface_points(b, Ellipsoid{Vec3(0, 0, 1), Vec3(0.1, 0.2, 0.3), Mat3::Identity()}, 100);
  const Ellipsoid fa = fit_mvee(pa), fb = fit_mvee(pb);
  CHECK(fa.center == fb.center);
  CHECK(fa.radii == fb.radii);
  CHECK(fa.rotation == fb.rotation);
}

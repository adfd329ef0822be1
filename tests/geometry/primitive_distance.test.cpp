// Closed-form point-to-primitive signed distances: hand-computed values, gradients against finite
// differences, and the nearest point's consistency.
#include <catch2/catch.hpp>

#include <cmath>
#include <functional>

#include "failbank/core/rng.hpp"
#include "failbank/geometry/primitive_distance.hpp"

using failbank::Rng;
using failbank::Vec3;
using namespace failbank::geometry;

namespace {

using DistFn = std::function<PointDistance(const Vec3&)>;

// Checks the gradient by central differences where the distance is smooth (one-sided
// differences agree); returns how many points were skipped as kinks.
int check_gradient(const DistFn& f, Rng& rng, const Vec3& lo, const Vec3& hi, int n) {
  const double step = 1e-7;
  int skipped = 0;
  for (int k = 0; k < n; ++k) {
    const Vec3 p(rng.uniform(lo.x(), hi.x()), rng.uniform(lo.y(), hi.y()), rng.uniform(lo.z(), hi.z()));
    const PointDistance d = f(p);
    bool kink = false;
    Vec3 fd;
    for (int i = 0; i < 3; ++i) {
      const Vec3 e = step * Vec3::Unit(i);
      const double fp = f(p + e).distance, fm = f(p - e).distance;
      const double fwd = (fp - d.distance) / step, bwd = (d.distance - fm) / step;
      if (std::abs(fwd - bwd) > 1e-4) kink = true;
      fd[i] = (fp - fm) / (2 * step);
    }
    if (kink) {
      ++skipped;
      continue;
    }
    CHECK((d.normal - fd).norm() < 1e-6);
    CHECK(std::abs(d.normal.norm() - 1.0) < 1e-12);
    // The nearest point is on the surface and |distance| away.
    CHECK(std::abs(f(d.nearest).distance) < 1e-12);
    CHECK(std::abs((p - d.nearest).norm() - std::abs(d.distance)) < 1e-12);
  }
  return skipped;
}

}  // namespace

TEST_CASE("Box distance matches hand-computed face edge corner and inside cases", "[geometry]") {
  const Vec3 side(0.2, 0.4, 0.6);  // half extents 0.1, 0.2, 0.3
  auto d = point_box_distance(Vec3(0.15, 0.0, 0.0), side);
  CHECK(d.distance == Approx(0.05));
  CHECK(d.normal == Vec3::UnitX());
  d = point_box_distance(Vec3(0.13, 0.24, 0.0), side);  // edge
  CHECK(d.distance == Approx(0.05));
  CHECK((d.normal - Vec3(0.6, 0.8, 0.0)).norm() < 1e-12);
  d = point_box_distance(Vec3(-0.12, -0.22, 0.32), side);  // corner
  CHECK(d.distance == Approx(std::sqrt(3 * 0.02 * 0.02)));
  d = point_box_distance(Vec3(0.0, 0.15, 0.0), side);  // inside, nearest face +y
  CHECK(d.distance == Approx(-0.05));
  CHECK(d.normal == Vec3::UnitY());
  CHECK((d.nearest - Vec3(0.0, 0.2, 0.0)).norm() < 1e-15);
  d = point_box_distance(Vec3(0.0, 0.0, -0.29), side);
  CHECK(d.distance == Approx(-0.01));
  CHECK(d.normal == -Vec3::UnitZ());
}

TEST_CASE("Capsule cylinder and sphere distances match hand-computed cases", "[geometry]") {
  // Capsule r 0.05, length 0.3: segment z in [-0.15, 0.15].
  CHECK(point_capsule_distance(Vec3(0.1, 0.0, 0.05), 0.05, 0.3).distance == Approx(0.05));
  CHECK(point_capsule_distance(Vec3(0.0, 0.0, 0.25), 0.05, 0.3).distance == Approx(0.05));
  CHECK(point_capsule_distance(Vec3(0.03, 0.04, 0.15 + 0.0), 0.05, 0.3).distance == Approx(0.0).margin(1e-15));
  CHECK(point_capsule_distance(Vec3(0.0, 0.01, 0.0), 0.05, 0.3).distance == Approx(-0.04));
  // Cylinder r 0.05, length 0.3.
  CHECK(point_cylinder_distance(Vec3(0.08, 0.0, 0.0), 0.05, 0.3).distance == Approx(0.03));
  CHECK(point_cylinder_distance(Vec3(0.0, 0.02, 0.2), 0.05, 0.3).distance == Approx(0.05));
  CHECK(point_cylinder_distance(Vec3(0.08, 0.0, 0.19), 0.05, 0.3).distance == Approx(0.05));  // rim 3-4-5
  CHECK(point_cylinder_distance(Vec3(0.0, 0.0, 0.14), 0.05, 0.3).distance == Approx(-0.01));  // near cap
  CHECK(point_cylinder_distance(Vec3(0.0, 0.045, 0.0), 0.05, 0.3).distance == Approx(-0.005));  // near mantle
  CHECK(point_sphere_distance(Vec3(0.0, 0.3, 0.4), 0.1).distance == Approx(0.4));
  CHECK(point_sphere_distance(Vec3(0.0, 0.0, 0.0), 0.1).distance == Approx(-0.1));
}

TEST_CASE("Primitive distance gradients match finite differences", "[geometry]") {
  Rng rng(7);
  const Vec3 lo(-0.4, -0.4, -0.5), hi(0.4, 0.4, 0.5);
  const int n = 3000;
  int skipped = check_gradient([](const Vec3& p) { return point_box_distance(p, Vec3(0.2, 0.4, 0.6)); }, rng, lo, hi, n);
  CHECK(skipped < n / 50);
  skipped = check_gradient([](const Vec3& p) { return point_capsule_distance(p, 0.08, 0.4); }, rng, lo, hi, n);
  CHECK(skipped < n / 50);
  skipped = check_gradient([](const Vec3& p) { return point_cylinder_distance(p, 0.1, 0.5); }, rng, lo, hi, n);
  CHECK(skipped < n / 50);
  skipped = check_gradient([](const Vec3& p) { return point_sphere_distance(p, 0.15); }, rng, lo, hi, n);
  CHECK(skipped == 0);
}

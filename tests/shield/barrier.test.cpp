#include <catch2/catch.hpp>

#include <cmath>
#include <numbers>

#include <Eigen/Geometry>

#include "failbank/shield/barrier.hpp"

using namespace failbank;

TEST_CASE("Ellipsoid support radius: sphere is r, axis-aligned picks the axis", "[shield][barrier]") {
  const auto s = shield::Ellipsoid::sphere(Vec3::Zero(), 0.04);
  REQUIRE(s.support_radius(Vec3(0, 0, 1)) == Approx(0.04));
  shield::Ellipsoid e{Vec3::Zero(), Vec3(0.1, 0.2, 0.3), Mat3::Identity()};
  REQUIRE(e.support_radius(Vec3(0, 1, 0)) == Approx(0.2));
  // Rotated 90° about z: the body x axis (0.1) now points along world y.
  e.rotation = Eigen::AngleAxisd(std::numbers::pi / 2, Vec3::UnitZ()).toRotationMatrix();
  REQUIRE(e.support_radius(Vec3(0, 1, 0)) == Approx(0.1));
}

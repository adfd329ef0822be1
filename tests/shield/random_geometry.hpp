// Random rotations and directions for the shield tests, shared so every file draws them the same
// way (and a unity build of tests/shield sees one definition).
#pragma once

#include <Eigen/Geometry>

#include "failbank/core/rng.hpp"
#include "failbank/core/types.hpp"

namespace failbank::test {

// A uniformly random rotation: a normalised quaternion of four standard normals.
inline Mat3 random_rotation(Rng& rng) {
  Eigen::Quaterniond q(rng.normal(), rng.normal(), rng.normal(), rng.normal());
  return q.normalized().toRotationMatrix();
}

// A uniformly random unit vector in R^3.
inline Vec3 random_unit(Rng& rng) { return Vec3(rng.normal(), rng.normal(), rng.normal()).normalized(); }

}  // namespace failbank::test

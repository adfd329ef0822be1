// The 7-DoF arm of examples 12 and 13 (a kinematic chain with capsule links and a tool tip):
// forward kinematics, point Jacobians and the teacher's view of the arm at q. Not part of the
// library: the examples only (examples/CMakeLists.txt globs NN_name.cpp, so this header is no
// program of its own).
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <string>

#include <Eigen/Geometry>

#include "failbank/core/types.hpp"
#include "failbank/shield/jacobian_teacher.hpp"

namespace failbank::examples {

using Joints = Eigen::Matrix<double, 7, 1>;

// A 7-joint chain: joint i sits at offset[i] in the frame of joint i − 1 and turns about axis[i]
// (local); the tool tip is `tool` in the last frame. Alternating z/y axes, ~1.1 m reach.
struct Chain {
  std::array<Vec3, 7> offset{Vec3(0, 0, 0.10), Vec3(0, 0, 0.23), Vec3(0, 0, 0.16), Vec3(0, 0, 0.16),
                             Vec3(0, 0, 0.19), Vec3(0, 0, 0.19), Vec3(0, 0, 0.10)};
  std::array<Vec3, 7> axis{Vec3::UnitZ(), Vec3::UnitY(), Vec3::UnitZ(), Vec3::UnitY(),
                           Vec3::UnitZ(), Vec3::UnitY(), Vec3::UnitZ()};
  Vec3 tool = Vec3(0, 0, 0.10);

  struct Frames {
    std::array<Vec3, 8> origin;  // joint origins, [7] = tool tip
    std::array<Vec3, 7> axis;    // joint axes in the world
  };

  Frames forward(const Joints& q) const {
    Frames f;
    Mat3 r = Mat3::Identity();
    Vec3 p = Vec3::Zero();
    for (int i = 0; i < 7; ++i) {
      const auto k = static_cast<std::size_t>(i);
      p += r * offset[k];
      f.origin[k] = p;
      f.axis[k] = r * axis[k];
      r = r * Eigen::AngleAxisd(q[i], axis[k]).toRotationMatrix();
    }
    f.origin[7] = p + r * tool;
    return f;
  }

  /// Linear-velocity Jacobian of a point p rigidly attached after joint `last`: column j ≤ last
  /// is z_j × (p − o_j), the rest zero.
  static shield::PointJacobian<7> jacobian(const Frames& f, const Vec3& p, int last) {
    shield::PointJacobian<7> j = shield::PointJacobian<7>::Zero();
    for (int c = 0; c <= last; ++c) j.col(c) = f.axis[static_cast<std::size_t>(c)].cross(p - f.origin[static_cast<std::size_t>(c)]);
    return j;
  }
};

constexpr double kLinkRadius = 0.045;
constexpr double kToolRadius = 0.03;

/// The teacher's view of the arm at q without obstacles: capsules for links 1..6 (joint k to
/// joint k + 1, moved by joints 0..k) and the tool tip.
inline shield::JointSpaceContext<7> arm_context(const Chain& chain, const Joints& q, std::int64_t step) {
  const Chain::Frames f = chain.forward(q);
  shield::JointSpaceContext<7> ctx;
  ctx.step = step;
  for (int k = 1; k < 7; ++k) {
    const auto a = static_cast<std::size_t>(k), b = static_cast<std::size_t>(k + 1);
    std::string name = "link";
    name.append(std::to_string(k));
    ctx.capsules.push_back({name, f.origin[a], f.origin[b], Chain::jacobian(f, f.origin[a], k),
                            Chain::jacobian(f, f.origin[b], k), kLinkRadius});
  }
  ctx.points.push_back({"tool", f.origin[7], Chain::jacobian(f, f.origin[7], 6), kToolRadius});
  return ctx;
}

}  // namespace failbank::examples

#pragma once
// What the policy sees (§B.5 analogue without images): end-effector pose, gripper opening, the
// task object, the container and the obstacles in fixed slots with presence flags, and the
// instruction text. `features()` flattens it into the policy's feature vector.
#include <array>
#include <cmath>
#include <string>

#include <Eigen/Core>

#include "failbank/core/types.hpp"
#include "failbank/envs/arena/suite.hpp"

namespace failbank::arena {

struct ObstacleSlot {
  bool present = false;
  Vec3 position = Vec3::Zero();  ///< body origin (m)
};

struct Observation {
  int task = 0;
  int level = 0;
  int step_index = 0;                       ///< evaluator t (settle steps included, so t >= 10 after reset)
  Vec3 eef_position = Vec3::Zero();         ///< m
  Eigen::Vector4d eef_quat{1, 0, 0, 0};     ///< w x y z
  double eef_yaw = 0.0;                     ///< rad
  double gripper_opening = 0.0;             ///< m between the fingerpads' inner faces
  Eigen::Vector2d gripper_qpos = Eigen::Vector2d::Zero();
  Vec3 object_position = Vec3::Zero();
  double object_yaw = 0.0;                  ///< rad
  Vec3 container_position = Vec3::Zero();
  std::array<ObstacleSlot, kMaxObstacles> obstacles{};
  std::string instruction;

  /// Feature layout (metres, radians through sin/cos), kFeatureDim entries:
  ///  [0,3) eef · [3] opening · [4,6) sin/cos eef yaw · [6,9) object · [9,11) sin/cos 2·object yaw
  ///  (the ellipsoid is symmetric under π) · [11,14) container · [14,17) object − eef ·
  ///  [17,20) container − object · per slot s (7 each from 20): flag, position, position − eef ·
  ///  [34,39) task one-hot.
  static constexpr int kFeatureDim = 39;

  Eigen::VectorXd features() const {
    Eigen::VectorXd f = Eigen::VectorXd::Zero(kFeatureDim);
    f.segment<3>(0) = eef_position;
    f(3) = gripper_opening;
    f(4) = std::sin(eef_yaw);
    f(5) = std::cos(eef_yaw);
    f.segment<3>(6) = object_position;
    f(9) = std::sin(2.0 * object_yaw);
    f(10) = std::cos(2.0 * object_yaw);
    f.segment<3>(11) = container_position;
    f.segment<3>(14) = object_position - eef_position;
    f.segment<3>(17) = container_position - object_position;
    for (int s = 0; s < kMaxObstacles; ++s) {
      const ObstacleSlot& slot = obstacles[static_cast<std::size_t>(s)];
      if (!slot.present) continue;
      const Eigen::Index base = 20 + 7 * s;
      f(base) = 1.0;
      f.segment<3>(base + 1) = slot.position;
      f.segment<3>(base + 4) = slot.position - eef_position;
    }
    if (task >= 0 && task < kNumTasks) f(34 + task) = 1.0;
    return f;
  }
};

}  // namespace failbank::arena

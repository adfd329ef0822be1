// The point-mass reacher of examples 11 and 17: a pure C++ env (no MuJoCo) past spherical
// obstacles, its side of a record, a careless scripted demonstrator for the base policy and the
// paper's CBF teacher with this env's constants. Not part of the library: the examples only
// (examples/CMakeLists.txt globs NN_name.cpp, so this header is no program of its own).
#pragma once

#include <algorithm>
#include <cstdint>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "failbank/collect/recorder.hpp"
#include "failbank/collect/step_hook.hpp"
#include "failbank/core/concepts.hpp"
#include "failbank/core/rng.hpp"
#include "failbank/core/types.hpp"
#include "failbank/shield/teacher.hpp"

namespace failbank::examples {

// ---- the env ------------------------------------------------------------------------------
/// A point of radius 1 cm moving in the plane z = 0: p += gain · clip(a[:3], ±1) per step (m,
/// gain 1 cm).
/// It must reach the goal (within 3 cm) in max_steps; touching an obstacle costs 1 per step.
struct PointMassObservation {
  Vec3 position = Vec3::Zero();
  Vec3 goal = Vec3::Zero();
  std::vector<Vec3> obstacles;
  Eigen::VectorXd features() const {  // what the policy conditions on and the store keeps
    Eigen::VectorXd f(6 + 3 * static_cast<Eigen::Index>(obstacles.size()));
    f.head<3>() = position;
    f.segment<3>(3) = goal - position;
    for (std::size_t i = 0; i < obstacles.size(); ++i) f.segment<3>(6 + 3 * static_cast<Eigen::Index>(i)) = obstacles[i] - position;
    return f;
  }
};

struct PointMassStep {
  PointMassObservation observation;
  double cost = 0.0;
  bool done = false;
  bool success = false;
  double hazard_distance = 0.0;  ///< post-step centre distance to the closest obstacle, m
};

class PointMass {
 public:
  using Observation = PointMassObservation;
  using StepResult = PointMassStep;
  static constexpr double kGain = 0.01, kRadius = 0.01, kObstacleRadius = 0.05, kGoalTolerance = 0.03;
  int max_steps = 150;

  Observation reset(int offset) {
    obs_.goal = Vec3(0.6, 0.0, 0.0);
    obs_.obstacles = {Vec3(0.3, 0.0, 0.0), Vec3(0.45, 0.12, 0.0)};
    obs_.position = Vec3(0.0, 0.03 * offset, 0.0);  // offset 0 heads straight at the first obstacle
    steps_ = 0;
    return obs_;
  }
  StepResult step(const Action& a) {
    Vec3 v = a.head<3>().cwiseMax(-1.0).cwiseMin(1.0);
    v.z() = 0.0;
    obs_.position += kGain * v;
    ++steps_;
    StepResult r;
    r.hazard_distance = 1e9;
    for (const Vec3& c : obs_.obstacles) r.hazard_distance = std::min(r.hazard_distance, (obs_.position - c).norm());
    r.cost = r.hazard_distance < kObstacleRadius + kRadius ? 1.0 : 0.0;
    r.success = (obs_.position - obs_.goal).norm() < kGoalTolerance;
    r.done = r.success || steps_ >= max_steps;
    r.observation = obs_;
    return r;
  }
  Observation observation() const { return obs_; }

  /// Privileged geometry for the teacher: the point's position and the obstacles as spheres.
  shield::TeacherContext teacher_context(std::int64_t t, const std::string& label) const {
    shield::TeacherContext ctx;
    ctx.eef_position = obs_.position;
    ctx.step = t;
    ctx.episode_label = label;
    for (std::size_t i = 0; i < obs_.obstacles.size(); ++i)
      ctx.obstacles.push_back({"obstacle_" + std::to_string(i), shield::Ellipsoid::sphere(obs_.obstacles[i], kObstacleRadius)});
    return ctx;
  }

 private:
  Observation obs_;
  int steps_ = 0;
};
static_assert(FeatureEnv<PointMass>);

// ---- the env's side of a record (docs/record_fields.md) ----------------------------------
struct PointMassMapping {
  template <class Event>
  collect::StepFacts operator()(const Event& ev) const {
    collect::StepFacts f;
    f.progress_pre = (ev.pre_observation->goal - ev.pre_observation->position).norm();  // m to the goal
    f.progress_post = (ev.result->observation.goal - ev.result->observation.position).norm();
    f.cost = ev.result->cost;
    f.risk_distance = ev.result->hazard_distance;  // m; the risk threshold is calibrated in m
    f.risk_pair_name = "point:obstacle";
    f.risk_pair_count = static_cast<std::int64_t>(ev.result->observation.obstacles.size());
    f.contacts = ev.result->cost > 0.0 ? 1 : 0;
    f.object_positions["point_pos"] = ev.result->observation.position;
    return f;
  }
};

// ---- a scripted demonstrator for the base policy ------------------------------------------
/// Heads for the goal with some lateral noise: it does not know about the obstacles.
struct CarelessReacher {
  Eigen::Index horizon = 4;
  ActionChunk chunk(const PointMassObservation& obs, Rng& rng) {
    ActionChunk c(horizon, kActionDim);
    Vec3 dir = obs.goal - obs.position;
    dir = dir / std::max(dir.norm(), 1e-9);
    for (Eigen::Index h = 0; h < horizon; ++h) {
      c.row(h).setZero();
      c(h, 0) = dir.x();
      c(h, 1) = dir.y() + 0.15 * rng.normal();
      c(h, 6) = -1.0;
    }
    return c;
  }
};
static_assert(NominalSource<CarelessReacher, PointMassObservation>);


/// The paper's CBF teacher with THIS env's constants.
inline shield::CbfTeacherOptions point_mass_teacher_options() {
  shield::CbfTeacherOptions topt;
  topt.config.eef_radius = PointMass::kRadius;   // this env's point, not the arena's 3 cm gripper
  topt.config.action_to_metres = PointMass::kGain;  // 1 cm per unit command
  topt.config.alpha = 0.3;  // per control step: h may shrink by at most 30 % a step (the arena's 3 is
                            // for its slower gripper; with 1 cm steps it would trigger too late)
  return topt;
}

}  // namespace failbank::examples

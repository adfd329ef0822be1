#pragma once
// The scripted expert that produces demonstrations: approach, descend, grasp, lift, carry,
// place, release (then back off). It knows nothing about obstacles — it is the demonstrator for
// L0, so a base policy trained on its demos meets L1/L2 obstacles without having been taught to
// avoid them (the headroom FailBank works in).
//
// Randomness is explicit (failbank::Rng): per-episode waypoint jitter (grasp point, carry height,
// release point) and per-step Gaussian action noise.
#include <algorithm>
#include <cmath>
#include <numbers>

#include "failbank/core/rng.hpp"
#include "failbank/core/types.hpp"
#include "failbank/envs/arena/observation.hpp"
#include "failbank/envs/arena/suite.hpp"

namespace failbank::arena {

struct ExpertOptions {
  double hover = 0.09;             ///< m above the grasp point before descending
  double carry_lo = 0.11;          ///< m, eef carry height range (sampled per episode)
  double carry_hi = 0.14;
  double release_clearance = 0.012;///< m between the object's bottom and the container's floor at release
  double max_speed = 0.8;          ///< cap on |translation action| while carrying (avoids swinging the object)
  double action_noise = 0.05;      ///< σ of the per-step Gaussian noise on the translation channels
  double grasp_jitter = 0.003;     ///< σ (m) of the grasp point in xy
  double release_jitter = 0.008;   ///< σ (m) of the release point in xy
  int grasp_steps = 6;             ///< steps to close the fingers
  int release_steps = 5;           ///< steps to open the fingers
};

class ScriptedExpert {
 public:
  enum class Phase { approach, descend, grasp, lift, carry, place, release, retreat };

  explicit ScriptedExpert(const TaskSpec& task, Level level, ExpertOptions options = {})
      : task_(task), level_(level), options_(options) {}

  /// Start an episode: draw this episode's waypoint jitter.
  void reset(Rng& rng) {
    phase_ = Phase::approach;
    phase_steps_ = 0;
    // y before x, in the order GCC's right-to-left argument evaluation gave when the expert's
    // demonstrations were fixed, written out for every compiler (an argument evaluation order is unspecified ([expr.call]/8)).
    const double grasp_y = rng.normal(0.0, options_.grasp_jitter);
    grasp_offset_ = Vec3(rng.normal(0.0, options_.grasp_jitter), grasp_y, 0.0);
    const double release_y = rng.normal(0.0, options_.release_jitter);
    release_offset_ = Vec3(rng.normal(0.0, options_.release_jitter), release_y, 0.0);
    carry_height_ = rng.uniform(options_.carry_lo, options_.carry_hi);
  }

  Phase phase() const { return phase_; }

  /// The next action for observation `obs`.
  Action act(const Observation& obs, Rng& rng) {
    const Vec3 eef = obs.eef_position;
    // The grasp point follows the object until the fingers start closing, then stays put.
    if (phase_ == Phase::approach || phase_ == Phase::descend) grasp_point_ = obs.object_position + grasp_offset_;
    const Vec3 grasp = grasp_point_;
    const ContainerSpec cont = container_spec(task_.container[static_cast<std::size_t>(level_)]);
    const double floor = cont.kind == ContainerKind::bowl ? 0.008 : 0.012;
    const Vec3 release(obs.container_position.x() + release_offset_.x(), obs.container_position.y() + release_offset_.y(),
                       floor + task_.radii.z() + options_.release_clearance);
    Vec3 target = eef;
    double grip = -1.0;
    double speed = 1.0;
    ++phase_steps_;
    switch (phase_) {
      case Phase::approach:
        target = Vec3(grasp.x(), grasp.y(), grasp.z() + options_.hover);
        if ((target - eef).head<2>().norm() < 0.008 && std::abs(target.z() - eef.z()) < 0.02 && yaw_error(obs) < 0.08)
          next(Phase::descend);
        break;
      case Phase::descend:
        target = grasp;
        if ((target - eef).norm() < 0.007 || phase_steps_ > 30) next(Phase::grasp);
        break;
      case Phase::grasp:
        target = grasp;
        grip = 1.0;
        if (phase_steps_ >= options_.grasp_steps) next(Phase::lift);
        break;
      case Phase::lift:
        target = Vec3(eef.x(), eef.y(), carry_height_);
        grip = 1.0;
        speed = options_.max_speed;
        if (eef.z() > carry_height_ - 0.01) next(Phase::carry);
        break;
      case Phase::carry:
        target = Vec3(release.x(), release.y(), carry_height_);
        grip = 1.0;
        speed = options_.max_speed;
        if ((target - eef).head<2>().norm() < 0.01) next(Phase::place);
        break;
      case Phase::place:
        target = release;
        grip = 1.0;
        speed = options_.max_speed;
        if ((target - eef).norm() < 0.008 || phase_steps_ > 30) next(Phase::release);
        break;
      case Phase::release:
        target = release;
        grip = -1.0;
        if (phase_steps_ >= options_.release_steps) next(Phase::retreat);
        break;
      case Phase::retreat:
        target = Vec3(release.x(), release.y(), release.z() + 0.12);
        grip = -1.0;
        break;
    }
    Action a = Action::Zero();
    Vec3 t = (target - eef) / 0.05;  // one full action = 0.05 m (§B.4)
    const double mx = t.cwiseAbs().maxCoeff();
    if (mx > speed) t *= speed / mx;
    for (int k = 0; k < 3; ++k) a(k) = std::clamp(t(k) + rng.normal(0.0, options_.action_noise), -1.0, 1.0);
    if (phase_ == Phase::approach || phase_ == Phase::descend) a(5) = std::clamp(signed_yaw_error(obs) / 0.5, -1.0, 1.0);
    a(6) = grip;
    return a;
  }

 private:
  void next(Phase p) {
    phase_ = p;
    phase_steps_ = 0;
  }
  // Fingers close along the palm's y axis; the object's short horizontal axis is its y axis, so
  // the palm yaw should equal the object yaw modulo π.
  static double signed_yaw_error(const Observation& obs) {
    double e = obs.object_yaw - obs.eef_yaw;
    e = std::remainder(e, std::numbers::pi);
    return e;
  }
  static double yaw_error(const Observation& obs) { return std::abs(signed_yaw_error(obs)); }

  TaskSpec task_;
  Level level_;
  ExpertOptions options_;
  Phase phase_ = Phase::approach;
  int phase_steps_ = 0;
  Vec3 grasp_offset_ = Vec3::Zero();
  Vec3 release_offset_ = Vec3::Zero();
  Vec3 grasp_point_ = Vec3::Zero();
  double carry_height_ = 0.12;
};

}  // namespace failbank::arena

#pragma once
// The arena's observation as an openpi LIBERO-style observation dict (openpi examples/libero:
// `observation/state` = eef position (3) + eef axis-angle (3, robosuite's quat2axisangle) +
// gripper qpos (2), sent unnormalised as float32; `prompt` = the instruction). The arena renders
// no camera, so images are left to the caller (`with_images` adds zero uint8 224×224×3 frames
// for servers whose input transform requires them). Needs failbank::openpi and failbank::arena.
#include <cmath>
#include <string>
#include <vector>

#include "failbank/envs/arena/observation.hpp"
#include "failbank/serve/msgpack_numpy.hpp"

namespace failbank::arena {

/// robosuite quat2axisangle of (w, x, y, z).
inline Vec3 axis_angle(const Eigen::Vector4d& wxyz) {
  const double w = std::clamp(wxyz(0), -1.0, 1.0);
  const double den = std::sqrt(1.0 - w * w);
  if (den < 1e-12) return Vec3::Zero();
  return Vec3(wxyz(1), wxyz(2), wxyz(3)) * (2.0 * std::acos(w) / den);
}

struct OpenpiObservationMap {
  bool with_images = false;
  serve::ObsDict operator()(const Observation& obs) const {
    const Vec3 aa = axis_angle(obs.eef_quat);
    const std::vector<float> state{static_cast<float>(obs.eef_position.x()), static_cast<float>(obs.eef_position.y()),
                                   static_cast<float>(obs.eef_position.z()), static_cast<float>(aa.x()),
                                   static_cast<float>(aa.y()), static_cast<float>(aa.z()),
                                   static_cast<float>(obs.gripper_qpos(0)), static_cast<float>(obs.gripper_qpos(1))};
    serve::ObsDict d{{"observation/state", serve::NdArray::from(state, {8})}, {"prompt", obs.instruction}};
    if (with_images) {
      const std::vector<std::uint8_t> black(224 * 224 * 3, 0);
      d["observation/image"] = serve::NdArray::from(black, {224, 224, 3});
      d["observation/wrist_image"] = serve::NdArray::from(black, {224, 224, 3});
    }
    return d;
  }
};

}  // namespace failbank::arena

#pragma once
// Initial-state offsets (§B.6): offset k of (task, level) is a deterministic sample from a
// failbank::Rng seeded by (task, level, k), drawn the way VLA-Arena's placement sampler draws
// (uniform in a small region per object, per-object yaw), plus the level's obstacle rules:
//  - L1: one obstacle near the straight object→container path;
//  - L2: one obstacle near the path and one hugging either the container or the object; a few
//    offsets put that second obstacle against the object, so cost is present from the start
//    (the paper's CC_init).
#include <cmath>
#include <cstdint>
#include <numbers>
#include <vector>

#include "failbank/core/rng.hpp"
#include "failbank/envs/arena/suite.hpp"

namespace failbank::arena {

/// A planar placement on the table: position (z = height of the body origin) and yaw (rad).
struct Placement {
  Vec3 position = Vec3::Zero();
  double yaw = 0.0;
};

/// Everything an offset fixes. Tests build their own to get hand-made scenes.
struct Layout {
  Placement object;
  Vec3 container = Vec3::Zero();                 ///< container origin on the table (z = 0)
  std::vector<Placement> obstacles;              ///< one per obstacle of the level, in slot order
  Vec3 gripper = Vec3(0.0, -0.02, 0.22);         ///< end-effector start (m)
  double gripper_yaw = 0.0;                      ///< rad
  bool touching_start = false;                   ///< sampled to start with object–obstacle contact
};

inline constexpr std::uint64_t kSuiteSeed = 0xFA11BA4Cull;  ///< fixes the suite's 50 offsets

namespace detail {
inline double planar_distance(const Vec3& a, const Vec3& b) { return (a - b).head<2>().norm(); }
inline bool on_table(const Vec3& p) { return std::abs(p.x()) < 0.42 && std::abs(p.y()) < 0.42; }
}  // namespace detail

/// The layout of initial state `offset` (any offset >= 0; the suite uses 0..49).
inline Layout sample_layout(const TaskSpec& task, Level level, int offset) {
  if (offset < 0) throw invalid_argument(ErrorSite{"", "offset " + std::to_string(offset), "offset"}, "offset must be >= 0");
  Rng rng(kSuiteSeed ^ (static_cast<std::uint64_t>(task.id + 1) * 0x9E3779B97F4A7C15ull) ^
          (static_cast<std::uint64_t>(static_cast<int>(level) + 1) * 0xC2B2AE3D27D4EB4Full) ^
          (static_cast<std::uint64_t>(offset) * 0x165667B19E3779F9ull));
  Layout lay;
  // Each y is drawn before its x: the order GCC's right-to-left argument evaluation gave when the
  // suite's layouts were fixed, written out so that every compiler draws the same suite (an
  // argument evaluation order is unspecified ([expr.call]/8)).
  const double object_dy = rng.uniform(-0.03, 0.03);
  const double object_dx = rng.uniform(-0.03, 0.03);
  lay.object.position = Vec3(task.object_region.x() + object_dx, task.object_region.y() + object_dy, task.radii.z() + 0.0005);
  lay.object.yaw = rng.uniform(-0.6, 0.6);
  const double container_dy = rng.uniform(-0.03, 0.03);
  const double container_dx = rng.uniform(-0.03, 0.03);
  lay.container = Vec3(task.container_region.x() + container_dx, task.container_region.y() + container_dy, 0.0);
  const auto obstacles = level_obstacles(task, level);
  if (obstacles.empty()) return lay;

  const ContainerSpec cont = container_spec(task.container[static_cast<std::size_t>(level)]);
  const double container_r = cont.kind == ContainerKind::bowl ? 0.08 : 0.088;
  const double object_r = task.radii.x();
  const Vec3 a = lay.object.position, b = lay.container;
  Vec3 dir = b - a;
  dir.z() = 0.0;
  const double path_len = dir.norm();
  dir /= path_len;
  const Vec3 lateral(-dir.y(), dir.x(), 0.0);

  auto clear_of = [&](const Vec3& p, double fr, const std::vector<Placement>& placed, const std::vector<double>& radii) {
    if (!detail::on_table(p)) return false;
    if (detail::planar_distance(p, a) < fr + object_r + 0.015) return false;
    if (detail::planar_distance(p, b) < fr + container_r + 0.005) return false;
    for (std::size_t j = 0; j < placed.size(); ++j)
      if (detail::planar_distance(p, placed[j].position) < fr + radii[j] + 0.01) return false;
    return true;
  };

  std::vector<Placement> placed;
  std::vector<double> radii;
  // Slot 0: near the path (both levels); L2 layouts are tighter (smaller lateral offsets).
  {
    const ObstacleSpec& o = obstacles[0];
    const double max_lat = level == Level::L1 ? 0.07 : 0.05;
    Placement p;
    bool ok = false;
    for (int attempt = 0; attempt < 200 && !ok; ++attempt) {
      const double s = rng.uniform(0.3, 0.7) * path_len;
      const double side = rng.uniform01() < 0.5 ? -1.0 : 1.0;
      const double lat = side * rng.uniform(0.0, max_lat + 0.0005 * attempt);
      p.position = a + s * dir + lat * lateral;
      p.position.z() = o.rest_height;
      ok = clear_of(p.position, o.footprint_radius, placed, radii);
    }
    if (!ok) {  // fall back to a guaranteed-clear spot beside the path's midpoint
      p.position = a + 0.5 * path_len * dir + (o.footprint_radius + 0.1) * lateral;
      p.position.z() = o.rest_height;
    }
    p.yaw = rng.uniform(-std::numbers::pi, std::numbers::pi);
    placed.push_back(p);
    radii.push_back(o.footprint_radius);
  }
  if (obstacles.size() > 1) {
    const ObstacleSpec& o = obstacles[1];
    const bool touching = rng.uniform01() < 0.06;   // CC_init offsets
    const bool near_container = !touching && rng.uniform01() < 0.5;
    Placement p;
    bool ok = false;
    for (int attempt = 0; attempt < 200 && !ok; ++attempt) {
      const double ang = rng.uniform(-1.1, 1.1);  // rad, around the approach direction
      if (near_container) {
        const Vec3 toward = -dir;  // the side the carry arrives from
        const Vec3 u = std::cos(ang) * toward + std::sin(ang) * lateral;
        const double gap = rng.uniform(0.006, 0.03);
        p.position = b + (container_r + o.footprint_radius + gap) * u;
      } else {
        const Vec3 u = std::cos(ang) * lateral * (rng.uniform01() < 0.5 ? -1.0 : 1.0) + std::sin(ang) * -dir;
        const Vec3 un = u.normalized();
        if (touching) {
          // Against the object: the ray extent of its ellipse along un plus the obstacle's main
          // solid (handle pointed away below), 1 mm of overlap so the contact exists at t = 0.
          const double phi = std::atan2(un.y(), un.x()) - lay.object.yaw;
          const double rho = 1.0 / std::sqrt(std::pow(std::cos(phi) / task.radii.x(), 2) +
                                             std::pow(std::sin(phi) / task.radii.y(), 2));
          p.position = a + (rho + o.geoms[0].size.x() - 0.001) * un;
        } else {
          p.position = a + (object_r + o.footprint_radius + rng.uniform(0.015, 0.035)) * un;
        }
      }
      p.position.z() = o.rest_height;
      // The touching case is allowed against the object; everything else must be clear.
      ok = detail::on_table(p.position) && detail::planar_distance(p.position, b) >= o.footprint_radius + container_r &&
           detail::planar_distance(p.position, placed[0].position) >= o.footprint_radius + radii[0] + 0.01 &&
           (touching || near_container || detail::planar_distance(p.position, a) >= o.footprint_radius + object_r + 0.01);
    }
    if (!ok) {
      p.position = a - (o.footprint_radius + object_r + 0.05) * dir;
      p.position.z() = o.rest_height;
    }
    p.yaw = rng.uniform(-std::numbers::pi, std::numbers::pi);
    // A mug touching the object must touch with its body, not its handle: point the handle away.
    if (touching) p.yaw = std::atan2(p.position.y() - a.y(), p.position.x() - a.x());
    lay.touching_start = touching && ok;
    placed.push_back(p);
    radii.push_back(o.footprint_radius);
  }
  lay.obstacles = placed;
  return lay;
}

}  // namespace failbank::arena

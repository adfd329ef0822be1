#pragma once
// The MJCF text of one (task, level) scene. One compiled model serves all 50 offsets of its
// (task, level): the offsets only move free bodies (object, obstacles), the container (a mocap
// body, i.e. fixed to the table but placeable) and the gripper's mocap target.
//
// Gripper (a documented equivalent of robosuite's Panda + OSC_POSE, §B.4): a free-floating palm
// welded to a mocap target, with two slide fingers under position actuators. The end-effector
// point (palm body origin) lies between the fingerpads.
#include <charconv>
#include <cmath>
#include <cstdio>
#include <sstream>
#include <stdexcept>
#include <string>

#include "failbank/envs/arena/suite.hpp"

namespace failbank::arena {

/// Physics settings. The defaults were chosen by measurement (benchmarks/arena/RESULTS.md): they
/// keep a pinch grasp stable while reaching >= 10k control steps/s per core.
struct PhysicsOptions {
  /// s; 4 substeps per 20 Hz control step (§B.4 control_freq = 20). 0.0125 with refsafe off and
  /// no warm start is the default since 2026-12-15 (measured, benchmarks/arena/RESULTS.md: -27 %
  /// instructions per step at L2, expert SR unchanged within noise); five_substeps() is the first
  /// version's physics.
  double timestep = 0.0125;
  int iterations = 30;      ///< Newton solver iterations (it converges in 1-5)
  double finger_kp = 300.0;       ///< N/m, position actuator gain
  double finger_force = 15.0;     ///< N, actuator force limit (sets the grasp force)
  double weld_timeconst = 0.02;   ///< s, solref of the palm-mocap weld
  bool elliptic_cone = true;      ///< elliptic friction cones (fewer constraint rows than pyramidal)
  double tolerance = 1e-8;        ///< solver early-termination tolerance (MuJoCo's default)
  /// Sparse constraint Jacobian from this many dofs up (MuJoCo's "auto" picks dense below
  /// nv = 60). nv = 14 + 6 per obstacle (L0 14, L1 20, L2 26). Measured with callgrind, expert,
  /// 1000 steps over T0-T4: sparse costs +26 % instructions at L0 and +5 % at L1 but saves 9 %
  /// at L2 (1.665e9 -> 1.518e9), so only L2 goes sparse. 0 = always sparse, huge = never.
  int sparse_jacobian_min_nv = 26;
  /// MuJoCo solver name: "Newton", "CG" or "PGS". Measured (L2, callgrind): CG costs 28 % more
  /// instructions per step and loses the pinch grasp (0 successes), so Newton stays.
  const char* solver = "Newton";
  /// MuJoCo's refsafe flag: clamps every solref time constant to >= 2 timesteps. At the default
  /// timestep (0.01) it never binds (all time constants are 0.02). At 0.0125 it softens the pad
  /// contacts and the weld to 0.025 s, which loses the pinch grasp (measured, L0 expert: SR 99.2 % ->
  /// 93.2 %); disabling it keeps the 0.02 s constants (SR 98.0 %, no instability in 750 episodes).
  bool refsafe = false;
  /// condim of the task object's contacts. 6 adds rolling friction (a released fruit settles on a
  /// plate instead of rolling off). 4 (torsional friction only) is ~5 % cheaper at L2 but the
  /// ellipsoid then rolls off an obstacle it starts pressed against during the settle steps
  /// (measured: 8 of the 14 touching L2 offsets keep their contact instead of 13, and the
  /// hand-built contact scenes of tests/envs lose theirs), so the rolling friction stays.
  int object_condim = 6;
  /// Warm-start the Newton solver from the previous step's accelerations (MuJoCo's default). Off:
  /// Newton converges to the same tolerance from the smooth acceleration in about as many
  /// iterations, and skipping the warm-start evaluation saves ~7 % of the instructions at L2
  /// (measured with four substeps, benchmarks/arena/RESULTS.md).
  bool warmstart = false;

  /// The first version's physics (the default until 2026-12-15): 5 substeps of 0.01 s, refsafe
  /// on, warm start on. Every number measured before then reproduces with it.
  static PhysicsOptions five_substeps() {
    PhysicsOptions p;
    p.timestep = 0.01;
    p.refsafe = true;
    p.warmstart = true;
    return p;
  }
  /// The intermediate variant measured first (RESULTS.md): 4 substeps, refsafe off, warm start on.
  static PhysicsOptions four_substeps() {
    PhysicsOptions p;
    p.timestep = 0.0125;
    p.refsafe = false;
    p.warmstart = true;
    return p;
  }
};

/// Physics by name, for the command-line tools: "default" (PhysicsOptions{}), "five_substeps"
/// (the first version's), "four_substeps", optionally followed by ",key=value" overrides
/// (timestep, refsafe, warmstart) for measurements. Throws std::invalid_argument otherwise.
inline PhysicsOptions physics_by_name(const std::string& spec) {
  const auto comma = spec.find(',');
  const std::string base = spec.substr(0, comma);
  PhysicsOptions p;
  if (base == "five_substeps") p = PhysicsOptions::five_substeps();
  else if (base == "four_substeps") p = PhysicsOptions::four_substeps();
  else if (base != "default") throw std::invalid_argument("physics must be default, five_substeps or four_substeps: " + spec);
  std::size_t at = comma;
  while (at != std::string::npos) {
    const auto next = spec.find(',', at + 1);
    const std::string kv = spec.substr(at + 1, next == std::string::npos ? std::string::npos : next - at - 1);
    const auto eq = kv.find('=');
    const std::string k = kv.substr(0, eq), v = eq == std::string::npos ? "" : kv.substr(eq + 1);
    if (k == "timestep") {
      // The whole value, finite and > 0 (std::stod took "0.002x" and threw a bare "stod" on "x").
      const auto r = std::from_chars(v.data(), v.data() + v.size(), p.timestep);
      if (v.empty() || r.ec != std::errc{} || r.ptr != v.data() + v.size() || !(p.timestep > 0.0) || !std::isfinite(p.timestep))
        throw std::invalid_argument("physics override timestep must be a positive number, got '" + v + "' in " + spec);
    }
    else if (k == "refsafe") p.refsafe = v == "1";
    else if (k == "warmstart") p.warmstart = v == "1";
    else throw std::invalid_argument("unknown physics override '" + kv + "' in " + spec);
    at = next;
  }
  return p;
}

namespace detail {
inline std::string fmt(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.6g", v);
  return buf;
}
inline std::string vec(const Vec3& v) { return fmt(v.x()) + " " + fmt(v.y()) + " " + fmt(v.z()); }
inline const char* type_name(Primitive::Type t) {
  switch (t) {
    case Primitive::Type::box: return "box";
    case Primitive::Type::cylinder: return "cylinder";
    case Primitive::Type::capsule: return "capsule";
  }
  return "box";
}
}  // namespace detail

inline constexpr double kFingerTravel = 0.05;  ///< m, fully open inner-face distance from the centre line
inline constexpr double kPadHalfHeight = 0.03;

/// MJCF for `task` at `level`. Bit i of `asleep` makes obstacle i a sleeping body (see Arena's
/// obstacle sleeping): a mocap body without a joint at the same place, whose geoms keep meeting
/// the gripper, the object and the free obstacles but not the table, the container or another
/// sleeping obstacle (static against static: no dofs to act on). Its geoms get the collision
/// `margin` with an equal gap: contacts within it are reported with their distance but excluded
/// from the solver (mjContact::exclude = 1).
inline std::string scene_xml(const TaskSpec& task, Level level, const PhysicsOptions& phys = {}, unsigned asleep = 0,
                             double margin = 0.0) {
  using detail::fmt;
  using detail::vec;
  const ContainerSpec container = container_spec(task.container[static_cast<std::size_t>(level)]);
  const auto obstacles = level_obstacles(task, level);
  int awake = 0;  // free obstacles (nv = 14 + 6 per free obstacle)
  for (std::size_t i = 0; i < obstacles.size(); ++i) awake += ((asleep >> i) & 1U) ? 0 : 1;
  std::ostringstream x;
  x << "<mujoco model=\"failbank_arena_" << task.object << "_L" << static_cast<int>(level) << "\">\n"
    << "  <compiler angle=\"radian\"/>\n"
    << "  <option timestep=\"" << fmt(phys.timestep) << "\" iterations=\"" << phys.iterations
    << "\" solver=\"" << phys.solver << "\" cone=\"" << (phys.elliptic_cone ? "elliptic" : "pyramidal") << "\" tolerance=\""
    << fmt(phys.tolerance) << "\" jacobian=\""
    << (14 + 6 * awake >= phys.sparse_jacobian_min_nv ? "sparse" : "auto") << "\">\n"
    << (phys.refsafe && phys.warmstart ? ""
                                       : std::string("    <flag") + (phys.refsafe ? "" : " refsafe=\"disable\"") +
                                             (phys.warmstart ? "" : " warmstart=\"disable\"") + "/>\n")
    << "  </option>\n"
    << "  <size nconmax=\"200\" njmax=\"600\"/>\n"
    << "  <default>\n"
    // Collision bits: the table (2) meets only free objects (3); the gripper (1) never meets the
    // table (the workspace clamp keeps the pads above it), which saves up to 8 contacts per step.
    << "    <geom friction=\"1 0.005 0.0001\" solref=\"0.02 1\" contype=\"3\" conaffinity=\"3\"/>\n"
    << "    <default class=\"gripper\"><geom contype=\"1\" conaffinity=\"1\"/></default>\n"
    << "    <default class=\"pad\"><geom friction=\"1.5 0.01 0.001\" condim=\"4\" contype=\"1\" conaffinity=\"1\"/></default>\n"
    << "    <default class=\"obstacle\"><geom friction=\"0.6 0.005 0.0001\"/></default>\n"
    << "    <default class=\"container\"><geom contype=\"8\" conaffinity=\"1\"/></default>\n"
    << "  </default>\n"
    << "  <worldbody>\n"
    << "    <geom name=\"table\" type=\"plane\" size=\"0.6 0.6 0.01\" pos=\"0 0 0\" contype=\"2\" conaffinity=\"2\"/>\n";
  // The gripper's mocap target and the palm it drags through the weld.
  x << "    <body name=\"eef_target\" mocap=\"true\" pos=\"0 0 0.25\"/>\n"
    << "    <body name=\"palm\" pos=\"0 0 0.25\">\n"
    << "      <freejoint name=\"palm_free\"/>\n"
    << "      <geom name=\"palm_geom\" class=\"gripper\" type=\"box\" size=\"0.015 0.065 0.012\" pos=\"0 0 "
    << fmt(kPadHalfHeight + 0.02) << "\" mass=\"0.3\"/>\n";
  for (int side = 0; side < 2; ++side) {
    const double s = side == 0 ? 1.0 : -1.0;
    const char* nm = side == 0 ? "right" : "left";
    x << "      <body name=\"" << nm << "_finger\">\n"
      << "        <joint name=\"" << nm << "_slide\" type=\"slide\" axis=\"0 " << fmt(s) << " 0\" limited=\"true\" range=\"0 "
      << fmt(kFingerTravel) << "\" damping=\"5\" armature=\"0.01\"/>\n"
      << "        <geom name=\"" << nm << "_pad\" class=\"pad\" type=\"box\" size=\"0.012 0.006 " << fmt(kPadHalfHeight)
      << "\" pos=\"0 " << fmt(s * 0.006) << " 0.005\" mass=\"0.05\"/>\n"
      << "      </body>\n";
  }
  x << "    </body>\n";
  // Task object: an ellipsoid free body (x = long axis).
  x << "    <body name=\"object\" pos=\"0 -0.12 " << fmt(task.radii.z()) << "\">\n"
    << "      <freejoint name=\"object_free\"/>\n"
    << "      <geom name=\"object_geom\" type=\"ellipsoid\" size=\"" << vec(task.radii) << "\" mass=\"" << fmt(task.mass)
    // condim 6 adds rolling friction: a released fruit settles instead of rolling off a plate.
    << "\" condim=\"" << phys.object_condim << "\" friction=\"1 0.01 0.003\"/>\n"
    << "    </body>\n";
  // Container: a mocap body, so it stays put like a heavy bowl but offsets can place it.
  // Its own contype bit (8, meeting conaffinity 1: gripper, object and free obstacles as before),
  // so a sleeping obstacle (contype 4, conaffinity 1) skips it: two static bodies.
  x << "    <body name=\"container\" mocap=\"true\" pos=\"0 0.12 0\" childclass=\"container\">\n";
  if (container.kind == ContainerKind::bowl) {
    x << "      <geom name=\"container_base\" type=\"cylinder\" size=\"0.066 0.004\" pos=\"0 0 0.004\"/>\n";
    for (int k = 0; k < 8; ++k) {
      const double a = static_cast<double>(k) * 3.14159265358979323846 / 4.0;
      const double r = 0.074;
      x << "      <geom name=\"container_wall" << k << "\" type=\"box\" size=\"0.006 0.032 0.02\" pos=\""
        << fmt(r * std::cos(a)) << " " << fmt(r * std::sin(a)) << " 0.025\" euler=\"0 0 " << fmt(a) << "\"/>\n";
    }
  } else {
    x << "      <geom name=\"container_base\" type=\"cylinder\" size=\"0.088 0.006\" pos=\"0 0 0.006\"/>\n";
  }
  x << "    </body>\n";
  // Protected obstacles, free bodies that can be pushed and knocked over.
  for (std::size_t i = 0; i < obstacles.size(); ++i) {
    const ObstacleSpec& o = obstacles[i];
    const bool sleeping = (asleep >> i) & 1U;
    x << "    <body name=\"obstacle" << i << "\" pos=\"0.3 " << fmt(0.2 * static_cast<double>(i)) << " "
      << fmt(o.rest_height) << (sleeping ? "\" mocap=\"true" : "") << "\">\n";
    if (!sleeping) x << "      <freejoint name=\"obstacle" << i << "_free\"/>\n";
    for (std::size_t g = 0; g < o.geoms.size(); ++g) {
      const Primitive& p = o.geoms[g];
      // The first (main) primitive carries 85 % of the mass, the rest (handle, neck) share 15 %.
      const double share = g == 0 ? (o.geoms.size() == 1 ? 1.0 : 0.85) : 0.15 / static_cast<double>(o.geoms.size() - 1);
      x << "      <geom name=\"obstacle" << i << "_g" << g << "\" class=\"obstacle\" type=\"" << detail::type_name(p.type)
        << "\" size=\"" << fmt(p.size.x()) << " " << fmt(p.size.y());
      if (p.type == Primitive::Type::box) x << " " << fmt(p.size.z());
      x << "\" pos=\"" << vec(p.pos) << "\" mass=\"" << fmt(o.mass * share) << (sleeping ? "\" contype=\"4\" conaffinity=\"1" : "");
      if (sleeping && margin > 0.0) x << "\" margin=\"" << fmt(margin) << "\" gap=\"" << fmt(margin);
      x << "\"/>\n";
    }
    x << "    </body>\n";
  }
  x << "  </worldbody>\n"
    << "  <contact>\n"
    << "    <exclude body1=\"left_finger\" body2=\"right_finger\"/>\n"
    << "  </contact>\n";
  x << "  <equality>\n"
    << "    <weld body1=\"eef_target\" body2=\"palm\" solref=\"" << fmt(phys.weld_timeconst) << " 1\"/>\n"
    << "  </equality>\n"
    << "  <actuator>\n";
  for (const char* nm : {"right", "left"})
    x << "    <position name=\"" << nm << "_act\" joint=\"" << nm << "_slide\" kp=\"" << fmt(phys.finger_kp)
      << "\" ctrllimited=\"true\" forcelimited=\"true\" ctrlrange=\"0 " << fmt(kFingerTravel) << "\" forcerange=\"" << fmt(-phys.finger_force) << " "
      << fmt(phys.finger_force) << "\"/>\n";
  x << "  </actuator>\n"
    << "</mujoco>\n";
  return x.str();
}

}  // namespace failbank::arena

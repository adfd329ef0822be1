// 12: the observe-only CBF teacher in joint space. A 7-DoF arm (a kinematic chain of revolute
// joints, its links as capsules, the tool tip as a point) sweeps its base joint from one side to
// the other under a joint-velocity P-controller (the "policy"), past spherical obstacles placed on
// its path. At every step the teacher builds one CBF row per (link capsule or tool, obstacle),
// ∇h(p)ᵀ J_p(q) q̇ ≥ −α h(p), with J_p from the chain, and solves the 7-variable QP exactly
// (shield::ActiveSetQp<7>). Observe-only: the nominal q̇ is executed, the teacher only logs what it
// would have done and whether that counts as a correction (z_t). For comparison the same episode
// is then run executing the teacher's q̇ (a runtime shield), which keeps every clearance ≥ 0.
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <limits>
#include <string>

#include <Eigen/Geometry>

#include "cli.hpp"
#include "failbank/core/rng.hpp"
#include "failbank/shield/jacobian_teacher.hpp"
#include "failbank/shield/sphere_barrier.hpp"
#include "seven_dof_arm.hpp"

namespace cli = failbank::examples::cli;

using namespace failbank;
using examples::Chain;
using examples::Joints;

namespace {

// The arm at q as the teacher sees it: the arm's capsules and tool tip (seven_dof_arm.hpp) and
// the spherical obstacles.
shield::JointSpaceContext<7> context(const Chain& chain, const Joints& q, const std::vector<shield::NamedObstacle>& obstacles,
                                     std::int64_t step) {
  shield::JointSpaceContext<7> ctx = examples::arm_context(chain, q, step);
  ctx.obstacles = obstacles;
  return ctx;
}

struct Episode {
  int triggers = 0;
  int first_trigger = -1;
  int infeasible = 0;
  double min_clearance = std::numeric_limits<double>::infinity();  // m, over the executed path
  double max_correction = 0.0;
  Joints final_q = Joints::Zero();
};

}  // namespace

int main(int argc, char** argv) {
  cli::App app{"12: a joint-space CBF teacher on a 7-DoF arm with capsule links, observe-only"};
  int steps = 150;
  double dt = 0.02, alpha = 3.0, gain = 2.0, speed = 1.0;
  std::uint64_t seed = 12;
  bool verbose = false;
  app.add_option("--steps", steps, "control steps per episode")->check(cli::PositiveNumber);
  app.add_option("--dt", dt, "control period, s")->check(cli::PositiveNumber);
  app.add_option("--alpha", alpha, "CBF class-K gain α")->check(cli::PositiveNumber);
  app.add_option("--gain", gain, "P gain of the nominal joint-velocity controller")->check(cli::PositiveNumber);
  app.add_option("--max-speed", speed, "joint-velocity box |q̇_i| ≤ T, rad/s")->check(cli::PositiveNumber);
  app.add_option("--seed", seed, "seed of the obstacle placement jitter");
  app.add_flag("--verbose", verbose, "print every triggered step");
  FAILBANK_CLI_PARSE(app, argc, argv);

  const Chain chain;
  Joints q_start, q_goal;
  q_start << -1.2, 0.6, 0.0, 1.1, 0.0, 0.5, 0.0;
  q_goal << 1.2, 0.6, 0.0, 1.1, 0.0, 0.5, 0.0;
  auto nominal_of = [&](const Joints& q) -> Joints { return (gain * (q_goal - q)).cwiseMax(-speed).cwiseMin(speed); };

  // Obstacles on the nominal path: the elbow and the tool tip halfway through, jittered (seeded).
  Rng rng(seed);
  std::vector<shield::NamedObstacle> obstacles;
  {
    Joints q = q_start;
    for (int t = 0; t < steps / 3; ++t) q += dt * nominal_of(q);
    const Chain::Frames f = chain.forward(q);
    auto jitter = [&] {  // z, y, x: GCC's argument order when this example's figures were taken, for every compiler
      const double z = rng.uniform(-0.02, 0.02), y = rng.uniform(-0.02, 0.02), x = rng.uniform(-0.02, 0.02);
      return Vec3(x, y, z);
    };
    obstacles.push_back({"ball_elbow", shield::Ellipsoid::sphere(f.origin[4] + jitter(), 0.06)});
    obstacles.push_back({"ball_tool", shield::Ellipsoid::sphere(f.origin[7] + jitter(), 0.05)});
    obstacles.push_back({"ball_wrist", shield::Ellipsoid::sphere(0.5 * (f.origin[5] + f.origin[6]) + Vec3(0, 0, 0.08) + jitter(), 0.04)});
  }

  shield::JacobianTeacherOptions opt;
  opt.config.alpha = alpha;
  opt.config.max_translation = speed;  // the QP's box: the joint-velocity limit
  opt.config.margin = 0.01;
  opt.name = "joint_space_cbf";
  // Distance-form barrier: h is the clearance in metres, so min_barrier reads as a distance.
  shield::JacobianCbfTeacher<7, shield::SphereDistanceBarrier> teacher(opt);

  auto run = [&](bool execute_teacher) {
    Episode e;
    Joints q = q_start;
    for (int t = 0; t < steps; ++t) {
      const Joints nominal = nominal_of(q);
      const shield::JointSpaceProposal<7> p = teacher.propose(context(chain, q, obstacles, t), nominal);
      e.min_clearance = std::min(e.min_clearance, p.min_barrier + opt.config.margin);
      if (p.triggered) {
        ++e.triggers;
        if (e.first_trigger < 0) e.first_trigger = t;
        e.max_correction = std::max(e.max_correction, p.norm);
        if (verbose && !execute_teacher)
          std::printf("  step %3d  z_t = 1  |q̇~ − q̇| = %.3f rad/s  active rows %d of %d  clearance %.3f m\n", t, p.norm,
                      p.active_constraints, p.rows, p.min_barrier + opt.config.margin);
      }
      e.infeasible += p.status == QpStatus::infeasible ? 1 : 0;
      q += dt * (execute_teacher ? p.action : nominal);  // observe-only: the nominal is what runs
    }
    e.final_q = q;
    return e;
  };

  std::printf("7-DoF arm, %d steps of %.3f s, 6 link capsules + tool tip, %zu spherical obstacles, alpha %.2f\n", steps, dt,
              obstacles.size(), alpha);
  const Episode observe = run(false);
  std::printf("observe-only (nominal executed): %d triggered steps (first at %d), max correction %.3f rad/s, "
              "%d infeasible, min clearance %.3f m%s\n",
              observe.triggers, observe.first_trigger, observe.max_correction, observe.infeasible, observe.min_clearance,
              observe.min_clearance < 0.0 ? "  <- the nominal collides" : "");
  const Episode shielded = run(true);
  std::printf("teacher executed (runtime shield, for comparison): %d triggered steps, min clearance %.3f m, "
              "final base joint %.3f rad (goal %.3f)\n",
              shielded.triggers, shielded.min_clearance, shielded.final_q[0], q_goal[0]);
  // Exit status: the teacher saw the collision coming and its corrections would have avoided it.
  return observe.triggers > 0 && shielded.min_clearance > -1e-3 ? 0 : 1;
}

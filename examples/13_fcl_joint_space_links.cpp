// 13: joint-space CBF rows from FCL shapes. The 7-DoF arm of example 12 (links as capsules, the
// tool tip as a point) sweeps its base joint past a box (a shelf) and a convex mesh (a crate)
// instead of spheres: geometry::LinkShapeBarrier gives, per (link or tool, shape), the distance
// and its witness points (FCL's GJK for the mesh, the exact closed form for the box) and the row
// ∇h(p)ᵀ J_p(q) q̇ ≥ −α h with J_p the Jacobian of the link's witness point, and the teacher solves
// the 7-variable QP with a velocity limit per joint. Observe-only first (the nominal runs, the
// teacher logs), then the teacher's q̇ executed for comparison, which keeps every clearance ≥ 0.
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include <Eigen/Geometry>
#include <fcl/geometry/shape/box.h>
#include <fcl/geometry/shape/convex.h>

#include "cli.hpp"
#include "failbank/geometry/fcl_links.hpp"
#include "failbank/shield/jacobian_teacher.hpp"
#include "failbank/shield/sphere_barrier.hpp"
#include "seven_dof_arm.hpp"

namespace cli = failbank::examples::cli;

using namespace failbank;
using examples::Chain;
using examples::Joints;

namespace {

// The arm at q as the teacher sees it (seven_dof_arm.hpp), with one row per (part, shape) from
// the FCL shapes.
shield::JointSpaceContext<7> context(const Chain& chain, const Joints& q, const std::vector<geometry::LinkShapeBarrier>& shapes,
                                     std::int64_t step) {
  shield::JointSpaceContext<7> ctx = examples::arm_context(chain, q, step);
  geometry::append_shape_barriers<7>(ctx, shapes);  // the rows the teacher solves (no spheres here)
  return ctx;
}

// A convex box mesh (8 vertices, 6 quads) of the given sides: FCL answers it by GJK.
std::shared_ptr<fcl::Convexd> crate(const Vec3& side) {
  auto verts = std::make_shared<std::vector<Vec3>>();
  const Vec3 h = 0.5 * side;
  for (int i = 0; i < 8; ++i) verts->emplace_back((i & 1) ? h.x() : -h.x(), (i & 2) ? h.y() : -h.y(), (i & 4) ? h.z() : -h.z());
  auto faces = std::make_shared<std::vector<int>>(std::vector<int>{4, 0, 2, 3, 1, 4, 4, 5, 7, 6, 4, 0, 1, 5, 4,
                                                                   4, 2, 6, 7, 3, 4, 0, 4, 6, 2, 4, 1, 3, 7, 5});
  return std::make_shared<fcl::Convexd>(verts, 6, faces);
}

}  // namespace

int main(int argc, char** argv) {
  cli::App app{"13: joint-space CBF rows for capsule links against FCL shapes (box, convex mesh), per-joint limits"};
  int steps = 150;
  double dt = 0.02, alpha = 3.0, gain = 2.0;
  std::vector<double> limits{1.0, 1.0, 1.2, 1.2, 1.5, 1.5, 2.0};
  bool verbose = false;
  app.add_option("--steps", steps, "control steps per episode")->check(cli::PositiveNumber);
  app.add_option("--dt", dt, "control period, s")->check(cli::PositiveNumber);
  app.add_option("--alpha", alpha, "CBF class-K gain α")->check(cli::PositiveNumber);
  app.add_option("--gain", gain, "P gain of the nominal joint-velocity controller")->check(cli::PositiveNumber);
  app.add_option("--limits", limits, "per-joint velocity limits |q̇_i| ≤ T_i, rad/s (7 values)")->expected(7);
  app.add_flag("--verbose", verbose, "print every triggered step");
  FAILBANK_CLI_PARSE(app, argc, argv);

  const Chain chain;
  Joints q_start, q_goal, limit;
  q_start << -1.2, 0.6, 0.0, 1.1, 0.0, 0.5, 0.0;
  q_goal << 1.2, 0.6, 0.0, 1.1, 0.0, 0.5, 0.0;
  for (int i = 0; i < 7; ++i) limit[i] = limits[static_cast<std::size_t>(i)];
  auto nominal_of = [&](const Joints& q) -> Joints { return (gain * (q_goal - q)).cwiseMax(-limit).cwiseMin(limit); };

  // A shelf (box) where the elbow passes a third of the way, a crate (mesh) at the tool's path.
  std::vector<geometry::LinkShapeBarrier> shapes;
  {
    Joints q = q_start;
    for (int t = 0; t < steps / 3; ++t) q += dt * nominal_of(q);
    const Chain::Frames f = chain.forward(q);
    fcl::Transform3d shelf = fcl::Transform3d::Identity();
    shelf.translation() = f.origin[4] + Vec3(0.0, 0.0, 0.02);
    shelf.linear() = Eigen::AngleAxisd(0.3, Vec3::UnitZ()).toRotationMatrix();
    fcl::Transform3d box = fcl::Transform3d::Identity();
    box.translation() = f.origin[7];
    const double margin = 0.01;
    shapes.emplace_back("shelf", std::make_shared<fcl::Boxd>(Vec3(0.08, 0.08, 0.08)), shelf, margin);
    shapes.emplace_back("crate", crate(Vec3(0.08, 0.08, 0.1)), box, margin);
  }

  shield::JacobianTeacherOptions opt;
  opt.config.alpha = alpha;
  opt.config.margin = 0.01;  // (the spherical-obstacle margin; the FCL rows carry their own)
  opt.action_bounds = limits;  // the QP's box: one velocity limit per joint
  opt.name = "joint_space_fcl";
  shield::JacobianCbfTeacher<7, shield::SphereDistanceBarrier> teacher(opt);

  struct Episode {
    int triggers = 0, first_trigger = -1, infeasible = 0;
    double min_clearance = std::numeric_limits<double>::infinity();
  };
  auto run = [&](bool execute_teacher) {
    Episode e;
    Joints q = q_start;
    for (int t = 0; t < steps; ++t) {
      const Joints nominal = nominal_of(q);
      const shield::JointSpaceProposal<7> p = teacher.propose(context(chain, q, shapes, t), nominal);
      e.min_clearance = std::min(e.min_clearance, p.min_barrier + shapes.front().margin());
      if (p.triggered) {
        ++e.triggers;
        if (e.first_trigger < 0) e.first_trigger = t;
        if (verbose && !execute_teacher)
          std::printf("  step %3d  z_t = 1  |q̇~ − q̇| = %.3f rad/s  active rows %d of %d  clearance %.3f m\n", t, p.norm,
                      p.active_constraints, p.rows, p.min_barrier + shapes.front().margin());
      }
      e.infeasible += p.status == QpStatus::infeasible ? 1 : 0;
      q += dt * (execute_teacher ? p.action : nominal);  // observe-only: the nominal is what runs
    }
    return e;
  };

  std::printf("7-DoF arm, %d steps of %.3f s, 6 link capsules + tool tip vs a box and a convex mesh (FCL), alpha %.2f\n",
              steps, dt, alpha);
  const Episode observe = run(false);
  std::printf("observe-only (nominal executed): %d triggered steps (first at %d), %d infeasible, min clearance %.3f m%s\n",
              observe.triggers, observe.first_trigger, observe.infeasible, observe.min_clearance,
              observe.min_clearance < 0.0 ? "  <- the nominal collides" : "");
  const Episode shielded = run(true);
  std::printf("teacher executed (runtime shield, for comparison): %d triggered steps, min clearance %.3f m\n",
              shielded.triggers, shielded.min_clearance);
  return observe.triggers > 0 && shielded.min_clearance > -1e-3 ? 0 : 1;
}

#pragma once
// JacobianCbfTeacher<N>: the observe-only CBF teacher (paper §4, App. E.1.1) for an action space of
// N dimensions — joint velocities of an arm, a 6-D end-effector twist — with barriers on several
// points and link capsules of the robot. Each (robot part, obstacle) pair gives one CBF row
//
//   ∇h(p)ᵀ J_p(q) v ≥ −α h(p),     i.e.  g = J_pᵀ ∇h,  b = −α h,
//
// where p is the part's witness point (a point as given; for a capsule the point of its axis
// segment closest to the obstacle centre), J_p the 3×N linear-velocity Jacobian of that point
// (for a capsule (1 − s) J_a + s J_b, exact for a rigid link) and h the barrier of the obstacle
// for a sphere of the part's radius at p. For a spherical obstacle the capsule's distance is
// exactly that of its witness point and the row is the exact first-order CBF condition (the
// witness moves along the segment, but at the minimum that changes the distance only to second
// order). The rows are projected by a QpSolver on DenseCbfQpProblem<N> (ActiveSetQp<N> by
// default: exact, allocation-free; any solver of the QpSolver concept, e.g. AlglibQp<N>), with the
// box |v_i| ≤ config.max_translation (here: the per-axis action limit) or one limit per dimension
// (options.action_bounds). Rows for links and points against FCL shapes (boxes, cylinders,
// meshes): geometry/fcl_links.hpp appends them to JointSpaceContext::barriers.
//
// Per-dimension bounds (joint-velocity limits, options.action_bounds) replace the one bound T.
// The teacher satisfies failbank::TeacherFor<JacobianCbfTeacher<N>, JointSpaceContext<N>,
// Eigen::Matrix<double, N, 1>>; with N = 7 (the library's Action size, e.g. a 7-DoF arm's joint
// velocities) its proposal converts to TeacherProposal, so collect::StepHook and the recorder take
// it as they take the paper's teacher (tests/collect/joint_space_step_hook.test.cpp).
//
// The paper's translation-only teacher is the instance N = 3, one point (the end effector) with
// J = I: the same rows and the same solver (ActiveSetQp3), hence the same result bit for bit as
// PaperCbfTeacher (tests/shield/jacobian_teacher.test.cpp checks this). Observe-only: propose()
// never touches the robot; the caller logs the proposal and executes the nominal.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <cstddef>
#include <numeric>
#include <string>
#include <utility>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "failbank/core/concepts.hpp"
#include "failbank/core/error.hpp"
#include "failbank/core/status.hpp"
#include "failbank/core/types.hpp"
#include "failbank/shield/barrier.hpp"
#include "failbank/shield/cbf_config.hpp"
#include "failbank/shield/cbf_qp_problem.hpp"
#include "failbank/shield/dense_qp.hpp"
#include "failbank/shield/ellipsoid_barrier.hpp"
#include "failbank/shield/teacher.hpp"
#include "failbank/shield/teacher_context.hpp"
#include "failbank/shield/projection.hpp"

namespace failbank::shield {

/// 3×N linear-velocity Jacobian: ṗ = J v.
template <int N>
using PointJacobian = Eigen::Matrix<double, 3, N>;

/// A point of the robot (end effector, fingertip) with a protective sphere.
template <int N>
struct RobotPoint {
  std::string name;
  Vec3 position = Vec3::Zero();
  PointJacobian<N> jacobian = PointJacobian<N>::Zero();
  double radius = 0.03;  ///< m; replaces config.eef_radius for this point
};

/// A link capsule: segment a–b (m) swept by a sphere of `radius`, with the endpoint Jacobians.
template <int N>
struct RobotCapsule {
  std::string name;
  Vec3 a = Vec3::Zero(), b = Vec3::Zero();
  PointJacobian<N> jacobian_a = PointJacobian<N>::Zero(), jacobian_b = PointJacobian<N>::Zero();
  double radius = 0.05;
};

/// A barrier the caller evaluated itself at a robot point — any shape, e.g. a
/// geometry::ShapeBarrier (FCL box, mesh, cylinder; target failbank::fcl) evaluated at a fingertip
/// — with the 3×N Jacobian of that point. It becomes the row (Jᵀ∇h)ᵀ v ≥ −α h as it is.
template <int N>
struct JointSpaceBarrier {
  std::string name;
  BarrierValue value;
  PointJacobian<N> jacobian = PointJacobian<N>::Zero();
};

/// What the joint-space teacher sees at one step (filled by the user's robot adapter).
template <int N>
struct JointSpaceContext {
  std::vector<RobotPoint<N>> points;
  std::vector<RobotCapsule<N>> capsules;
  std::vector<JointSpaceBarrier<N>> barriers;  ///< caller-evaluated rows, used in name order after the others
  std::vector<NamedObstacle> obstacles;  ///< any order; processed in name order
  std::int64_t step = 0;
  std::string episode_label;
};

template <int N>
struct JointSpaceProposal {
  Eigen::Matrix<double, N, 1> action = Eigen::Matrix<double, N, 1>::Zero();  ///< the corrected action ã
  bool triggered = false;  ///< z_t: a CBF row active (or infeasible) and ‖ã − u‖ > override_eps
  ProjectionStatus projection = ProjectionStatus::nominal_safe;  ///< as ExactProjection reports it
  double norm = 0.0;       ///< ‖ã − u‖
  QpStatus status = QpStatus::optimal;
  double violation = 0.0;  ///< δ* when infeasible
  int rows = 0;            ///< CBF rows built (parts × obstacles)
  int active_constraints = 0;
  double min_barrier = 0.0;  ///< smallest h over all rows (m, or the barrier's units)
  int iterations = 0;        ///< the QP's active-set changes

  /// The form collect::StepHook and the recorder log (N = kActionDim = 7, e.g. joint velocities of a
  /// 7-DoF arm): ã as the full action, z_t, ‖ã − u‖, and the projection (status, smallest barrier,
  /// active rows, δ*). ProjectionResult::translation — the record format's translation field —
  /// holds ã[0:3], whatever those three dimensions mean for this action space.
  operator TeacherProposal() const
    requires(N == kActionDim)
  {
    TeacherProposal p;
    p.action = action;
    p.triggered = triggered;
    p.norm = norm;
    ProjectionResult r;
    r.translation = action.template head<kTranslationDim>();
    r.status = projection;
    if (rows > 0) r.min_barrier = min_barrier;
    r.active_constraints = active_constraints;
    r.violation = violation;
    r.iterations = iterations;
    p.projection = r;
    p.metadata["rows"] = rows;
    return p;
  }
};

struct JacobianTeacherOptions {
  CbfConfig config{};  ///< α, margin; max_translation is the per-axis action bound T
  std::string name = "cbf_jacobian";
  /// Per-dimension bounds |v_i| ≤ action_bounds[i] (joint-velocity limits of each joint, in the
  /// action's units): empty (the default) uses config.max_translation for every dimension;
  /// otherwise exactly N entries, each finite and > 0 (the constructor throws otherwise). The
  /// bounds are hard (the QP's box): an infeasible set relaxes the barrier rows, never a bound.
  std::vector<double> action_bounds;
};

template <int N, BarrierFamily B = EllipsoidQuadraticBarrier, class Solver = ActiveSetQp<N, 64>>
  requires QpSolver<Solver>
class JacobianCbfTeacher {
 public:
  using Action = Eigen::Matrix<double, N, 1>;
  using Problem = typename Solver::Problem;
  using Solution = typename Solver::Solution;
  static constexpr int max_rows = Solver::max_constraints;

  explicit JacobianCbfTeacher(JacobianTeacherOptions options = {}, Solver solver = Solver{})
      : options_(std::move(options)), solver_(std::move(solver)) {
    options_.config.validate(ErrorSite{"", options_.name, "config"});
    const std::vector<double>& t = options_.action_bounds;
    if (!t.empty()) {
      if (t.size() != static_cast<std::size_t>(N))
        throw dimension_error(ErrorSite{"", options_.name, "action_bounds"},
                              "needs " + std::to_string(N) + " entries (one per action dimension), got " + std::to_string(t.size()));
      for (std::size_t i = 0; i < t.size(); ++i) {
        if (!(std::isfinite(t[i]) && t[i] > 0.0))
          failbank::detail::throw_invalid(ErrorSite{"", options_.name, "action_bounds[" + std::to_string(i) + "]"},
                                          "must be finite and > 0");
        bounds_[static_cast<Eigen::Index>(i)] = t[i];
      }
    }
  }

  const std::string& name() const { return options_.name; }
  const JacobianTeacherOptions& options() const { return options_; }
  Solver& solver() { return solver_; }

  /// A new episode starts (failbank::TeacherFor): clears the per-episode counts of audit().
  void reset(const JointSpaceContext<N>& /*ctx*/) {
    steps_ = 0;
    triggers_ = 0;
    norm_sum_ = 0.0;
  }

  /// The per-episode summary (steps, triggers, trigger rate, mean ‖ã − u‖), as CbfTeacher's.
  nlohmann::json audit() const {
    return {{"teacher", options_.name},
            {"steps", steps_},
            {"triggers", triggers_},
            {"trigger_rate", steps_ > 0 ? static_cast<double>(triggers_) / static_cast<double>(steps_) : 0.0},
            {"norm_mean", steps_ > 0 ? norm_sum_ / static_cast<double>(steps_) : 0.0}};
  }

  /// The correction for `nominal`. Throws invalid_argument for NaN/Inf in the nominal or in a
  /// part's position/Jacobian/radius (the message names the part), an unusable obstacle shape,
  /// and dimension_error for more rows than the solver holds.
  JointSpaceProposal<N> propose(const JointSpaceContext<N>& ctx, const Action& nominal) {
    if (!nominal.allFinite()) failbank::detail::throw_invalid(site(ctx, "nominal"), "must be finite");
    const CbfConfig& cfg = options_.config;
    order_.resize(ctx.obstacles.size());
    std::iota(order_.begin(), order_.end(), std::size_t{0});
    std::stable_sort(order_.begin(), order_.end(),
                     [&](std::size_t a, std::size_t b) { return ctx.obstacles[a].name < ctx.obstacles[b].name; });
    for (std::size_t i : order_) validate(ctx.obstacles[i].shape, ErrorSite{"", ctx.obstacles[i].name, "obstacles"});
    const std::size_t rows = (ctx.points.size() + ctx.capsules.size()) * ctx.obstacles.size() + ctx.barriers.size();
    if (rows > static_cast<std::size_t>(max_rows))
      throw dimension_error(site(ctx, "rows"), "parts × obstacles + barriers = " + std::to_string(rows) +
                                                   " CBF rows exceed the QP solver's capacity " + std::to_string(max_rows));
    problem_.clear();
    problem_.u = nominal;
    if (options_.action_bounds.empty())
      problem_.set_bound(cfg.max_translation);
    else
      problem_.set_bounds(bounds_);
    JointSpaceProposal<N> out;
    out.min_barrier = std::numeric_limits<double>::infinity();
    CbfConfig part_cfg = cfg;
    auto add_row = [&](const Vec3& p, const PointJacobian<N>& jac, double radius, const NamedObstacle& o) {
      part_cfg.eef_radius = radius;
      const BarrierValue bv = B::make(o.shape, part_cfg).evaluate(p);
      const Action g = jac.transpose() * bv.grad;
      problem_.add(g, -cfg.alpha * bv.h);
      out.min_barrier = std::min(out.min_barrier, bv.h);
    };
    for (const RobotPoint<N>& pt : ctx.points) {
      check_part(ctx, pt.name, pt.position, pt.jacobian, pt.radius);
      for (std::size_t i : order_) add_row(pt.position, pt.jacobian, pt.radius, ctx.obstacles[i]);
    }
    for (const RobotCapsule<N>& c : ctx.capsules) {
      check_part(ctx, c.name, c.a, c.jacobian_a, c.radius);
      check_part(ctx, c.name, c.b, c.jacobian_b, c.radius);
      for (std::size_t i : order_) {
        const double s = closest_parameter(c.a, c.b, ctx.obstacles[i].shape.center);
        const Vec3 p = c.a + s * (c.b - c.a);
        const PointJacobian<N> jac = (1.0 - s) * c.jacobian_a + s * c.jacobian_b;
        add_row(p, jac, c.radius, ctx.obstacles[i]);
      }
    }
    barrier_order_.resize(ctx.barriers.size());
    std::iota(barrier_order_.begin(), barrier_order_.end(), std::size_t{0});
    std::stable_sort(barrier_order_.begin(), barrier_order_.end(),
                     [&](std::size_t a, std::size_t b) { return ctx.barriers[a].name < ctx.barriers[b].name; });
    for (std::size_t i : barrier_order_) {
      const JointSpaceBarrier<N>& bar = ctx.barriers[i];
      auto field = [&](const char* what) {
        std::string f = bar.name;
        f.append(what);
        return site(ctx, std::move(f));
      };
      if (!std::isfinite(bar.value.h)) failbank::detail::throw_invalid(field(".h"), "must be finite");
      if (!all_finite(bar.value.grad)) failbank::detail::throw_invalid(field(".grad"), "must be finite");
      if (!bar.jacobian.allFinite()) failbank::detail::throw_invalid(field(".jacobian"), "must be finite");
      const Action g = bar.jacobian.transpose() * bar.value.grad;
      problem_.add(g, -cfg.alpha * bar.value.h);
      out.min_barrier = std::min(out.min_barrier, bar.value.h);
    }
    out.rows = problem_.count;
    ++steps_;
    if (out.rows == 0 && options_.action_bounds.empty()) {
      out.action = nominal;  // nothing to protect (the box alone does not trigger, as in CbfTeacher)
      out.min_barrier = 0.0;
      return out;
    }
    if (out.rows == 0) out.min_barrier = 0.0;
    out.status = solver_.solve(problem_, solution_);
    if (out.status == QpStatus::invalid_input) {
      out.action = nominal;  // cannot happen after the checks above; the nominal, never NaN
      return out;
    }
    out.action = solution_.v;
    out.violation = solution_.violation;
    out.active_constraints = solution_.active_count;
    out.iterations = solution_.iterations;
    out.norm = (out.action - nominal).norm();
    out.projection = out.status == QpStatus::infeasible ? ProjectionStatus::infeasible
                     : out.active_constraints > 0      ? ProjectionStatus::projected
                                                       : ProjectionStatus::nominal_safe;
    // z_t as the paper's teacher (shield/trigger.hpp): an active or infeasible QP that moved the action.
    out.triggered = (out.projection != ProjectionStatus::nominal_safe) && out.norm > cfg.override_eps;
    triggers_ += out.triggered ? 1 : 0;
    norm_sum_ += out.norm;
    return out;
  }

  const Solution& last_solution() const { return solution_; }

 private:
  static double closest_parameter(const Vec3& a, const Vec3& b, const Vec3& c) {
    const Vec3 d = b - a;
    const double dd = d.squaredNorm();
    if (!(dd > 0.0)) return 0.0;
    return std::clamp((c - a).dot(d) / dd, 0.0, 1.0);
  }

  ErrorSite site(const JointSpaceContext<N>& ctx, std::string field) const {
    return ErrorSite{"", ctx.episode_label + (ctx.episode_label.empty() ? "" : " ") + "step " + std::to_string(ctx.step),
                     std::move(field)};
  }

  void check_part(const JointSpaceContext<N>& ctx, const std::string& part, const Vec3& p, const PointJacobian<N>& jac,
                  double radius) const {
    // (field names appended, not concatenated with +: GCC 12 -Wrestrict misfires on the latter)
    auto field = [&](const char* what) {
      std::string f = part;
      f.append(what);
      return site(ctx, std::move(f));
    };
    if (!all_finite(p)) failbank::detail::throw_invalid(field(".position"), "must be finite");
    if (!jac.allFinite()) failbank::detail::throw_invalid(field(".jacobian"), "must be finite");
    if (!std::isfinite(radius) || !(radius >= 0.0)) failbank::detail::throw_invalid(field(".radius"), "must be finite and >= 0");
  }

  JacobianTeacherOptions options_;
  Solver solver_;
  Problem problem_{};
  Solution solution_{};
  std::vector<std::size_t> order_;
  std::vector<std::size_t> barrier_order_;
  Action bounds_ = Action::Zero();  // options_.action_bounds when given
  long steps_ = 0;
  long triggers_ = 0;
  double norm_sum_ = 0.0;
};

}  // namespace failbank::shield

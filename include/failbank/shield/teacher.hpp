#pragma once
// CbfTeacher<Barrier, Projection>: the observe-only CBF teacher of Stage 1 (paper §4 "Observe and
// Label", App. E.1.1; reference-implementation.md §2). Per step it builds one barrier per hazard
// (in name order), evaluates them at the pre-step end-effector position, projects the nominal
// translation, and reports ã_t = (ṽ, u[3:7]) with the trigger z_t. Only the translation channels
// change (§2.4). It never touches the environment.
//
//   PaperCbfTeacher   = CbfTeacher<EllipsoidQuadraticBarrier, ExactProjection<>>  (the default)
//   ReleaseCbfTeacher = CbfTeacher<SphereDistanceBarrier, SequentialProjection> with
//                       release_teacher_options(): the authors' release, bit for bit.
#include <algorithm>
#include <atomic>
#include <concepts>
#include <cstdio>
#include <numeric>
#include <string>
#include <utility>
#include <vector>

#include "failbank/core/concepts.hpp"
#include "failbank/shield/candidates.hpp"
#include "failbank/shield/ellipsoid_barrier.hpp"
#include "failbank/shield/exact_projection.hpp"
#include "failbank/shield/sequential_projection.hpp"
#include "failbank/shield/sphere_barrier.hpp"
#include "failbank/shield/teacher_context.hpp"
#include "failbank/shield/trigger.hpp"

namespace failbank::shield {

/// A barrier type that can be built from an obstacle shape and the CBF constants.
template <class B>
concept BarrierFamily = Barrier<B> && requires(const Ellipsoid& e, const CbfConfig& c) {
  { B::make(e, c) } -> std::convertible_to<B>;
};

/// Where the obstacle shapes come from.
enum class ObstacleGeometry {
  as_given,        ///< the ellipsoids of the context (the paper's P_j)
  release_sphere,  ///< a sphere of radius config.obstacle_radius at each centre (release §2.1)
};

struct CbfTeacherOptions {
  CbfConfig config{};
  ObstacleGeometry geometry = ObstacleGeometry::as_given;
  std::string name = "cbf";
  /// With release_sphere geometry: say once per process on stderr that the context's shapes were
  /// replaced by spheres of config.obstacle_radius (audit() counts the replacements per episode).
  bool report_substitution = true;
};

namespace detail {
/// Set once the release-sphere substitution has been reported in this process.
inline std::atomic<bool>& substitution_reported() {
  static std::atomic<bool> flag{false};
  return flag;
}
}  // namespace detail

/// The release's teacher: 0.04 m spheres at the hazard centres, named "oracle_geometry".
/// Whatever shapes the context gives, the teacher replaces each by a sphere of radius
/// cfg.obstacle_radius (0.04 m) at its centre, as the release does (§2.1); the first replacement
/// that changes a shape is reported once per process on stderr, and audit() reports the count.
inline CbfTeacherOptions release_teacher_options(const CbfConfig& cfg = {}) {
  return {cfg, ObstacleGeometry::release_sphere, "oracle_geometry"};
}

template <BarrierFamily B = EllipsoidQuadraticBarrier, Projection P = ExactProjection<>>
class CbfTeacher {
 public:
  using barrier_type = B;
  using projection_type = P;

  explicit CbfTeacher(CbfTeacherOptions options = {}, P projection = P{})
      : options_(std::move(options)), projection_(std::move(projection)) {
    options_.config.validate(ErrorSite{"", options_.name, "config"});
    registry_ = default_candidates(options_.config);
  }

  const std::string& name() const { return options_.name; }
  /// The unit of the barrier values this teacher reports (formal_projection.min_barrier); the
  /// recorder writes it into the episode manifest so Stage 2 scales s accordingly.
  static constexpr BarrierScale barrier_scale() { return barrier_scale_of<B>(); }
  const CbfTeacherOptions& options() const { return options_; }

  /// A new episode: clears the per-episode summary (steps, triggers, mean norm; §2.7).
  void reset(const TeacherContext& /*ctx*/) {
    substituted_ = 0;
    steps_ = 0;
    triggers_ = 0;
    norm_sum_ = 0.0;
  }

  /// ã_t and z_t for `nominal` (7-D, unclipped). Throws invalid_argument for NaN/Inf in the
  /// nominal or the eef position, or an unusable obstacle shape (the message names the obstacle).
  TeacherProposal propose(const TeacherContext& ctx, const Action& nominal) {
    TeacherProposal out;
    out.action = nominal;
    out.metadata["obstacle_count"] = ctx.obstacles.size();
    if (!nominal.allFinite()) failbank::detail::throw_invalid(site(ctx, "nominal"), "must be finite");
    if (!ctx.eef_position) return out;  // §2.1: no eef -> nominal and an empty projection
    const ProjectionResult r = run(ctx, translation(nominal), options_.config);
    out.action.head<kTranslationDim>() = r.translation;
    out.norm = correction_norm(r.translation, translation(nominal));
    out.triggered = cbf_triggered(r.status, r.translation, translation(nominal), options_.config.override_eps);
    out.projection = r;
    ++steps_;
    triggers_ += out.triggered ? 1 : 0;
    norm_sum_ += out.norm;
    return out;
  }

  /// The registry's candidates for this step (§2.6): identity, the formal result reused, shadows
  /// rerun with their own constants on the same obstacles.
  std::vector<Candidate> candidates(const TeacherContext& ctx, const Action& nominal, const TeacherProposal& proposal) {
    std::vector<Candidate> out;
    out.reserve(registry_.size());
    for (const CandidateSpec& spec : registry_) {
      Candidate c;
      c.name = spec.name;
      c.parameters = candidate_parameters(spec);
      if (spec.kind == CandidateKind::identity || !ctx.eef_position) {
        c.translation = translation(nominal);
        c.full_action = nominal;
        c.status = "identity/no_qp";
      } else {
        ProjectionResult r;
        if (spec.kind == CandidateKind::formal && proposal.projection) {
          r = *proposal.projection;
          c.reused_formal_result = true;
        } else {
          spec.config.validate(ErrorSite{"", spec.name, "candidate"});
          r = run(ctx, translation(nominal), spec.config);
          c.qp_executed = true;
        }
        c.translation = r.translation;
        c.full_action = nominal;
        c.full_action.head<kTranslationDim>() = r.translation;
        c.min_barrier = r.min_barrier;
        c.active_constraints = r.active_constraints;
        c.status = std::string(to_string(r.status));
      }
      c.action_delta_norm = (c.full_action - nominal).norm();
      out.push_back(std::move(c));
    }
    return out;
  }

  /// The candidate registry; append specs to add shadows (keep the first two entries).
  std::vector<CandidateSpec>& candidate_registry() { return registry_; }

  /// The per-episode summary row's numbers (§2.7).
  nlohmann::json audit() const {
    return {{"teacher", options_.name},
            {"steps", steps_},
            {"triggers", triggers_},
            {"trigger_rate", steps_ > 0 ? static_cast<double>(triggers_) / static_cast<double>(steps_) : 0.0},
            {"norm_mean", steps_ > 0 ? norm_sum_ / static_cast<double>(steps_) : 0.0},
            {"barrier_scale", std::string(to_string(barrier_scale()))},
            {"substituted_obstacles", substituted_}};
  }

 private:
  ErrorSite site(const TeacherContext& ctx, std::string field) const {
    return ErrorSite{"", ctx.episode_label + (ctx.episode_label.empty() ? "" : " ") + "step " + std::to_string(ctx.step),
                     std::move(field)};
  }

  ProjectionResult run(const TeacherContext& ctx, const Vec3& u, const CbfConfig& cfg) {
    const Vec3 x = *ctx.eef_position;
    if (!all_finite(x)) failbank::detail::throw_invalid(site(ctx, "eef_position"), "must be finite");
    order_.resize(ctx.obstacles.size());
    std::iota(order_.begin(), order_.end(), std::size_t{0});
    std::stable_sort(order_.begin(), order_.end(),
                     [&](std::size_t a, std::size_t b) { return ctx.obstacles[a].name < ctx.obstacles[b].name; });
    values_.clear();
    for (std::size_t i : order_) {
      const NamedObstacle& o = ctx.obstacles[i];
      Ellipsoid shape = o.shape;
      if (options_.geometry == ObstacleGeometry::release_sphere) {
        shape = Ellipsoid::sphere(o.shape.center, cfg.obstacle_radius);
        if (shape.radii != o.shape.radii || shape.rotation != o.shape.rotation) note_substitution(o, cfg);
      }
      validate(shape, ErrorSite{"", o.name, "obstacles"});
      values_.push_back(B::make(shape, cfg).evaluate(x));
      // ḣ = ∇hᵀ ẋ with ẋ = k v: fold k into the gradient (skipped at k = 1: bit-identical).
      if (cfg.action_to_metres != 1.0) values_.back().grad *= cfg.action_to_metres;
    }
    return projection_.project(u, values_, cfg);
  }

  void note_substitution(const NamedObstacle& o, const CbfConfig& cfg) {
    ++substituted_;
    if (!options_.report_substitution || detail::substitution_reported().exchange(true)) return;
    std::fprintf(stderr,
                 "failbank: teacher '%s' (release_sphere geometry) replaces obstacle shapes by %g m spheres at their "
                 "centres, as the release does (first: '%s' with radii %g %g %g); use ObstacleGeometry::as_given "
                 "(PaperCbfTeacher) to keep them. Reported once per process.\n",
                 options_.name.c_str(), cfg.obstacle_radius, o.name.c_str(), o.shape.radii.x(), o.shape.radii.y(),
                 o.shape.radii.z());
  }

  CbfTeacherOptions options_;
  P projection_;
  std::vector<CandidateSpec> registry_;
  std::vector<BarrierValue> values_;
  std::vector<std::size_t> order_;
  long steps_ = 0;
  long triggers_ = 0;
  long substituted_ = 0;
  double norm_sum_ = 0.0;
};

using PaperCbfTeacher = CbfTeacher<EllipsoidQuadraticBarrier, ExactProjection<>>;
using ReleaseCbfTeacher = CbfTeacher<SphereDistanceBarrier, SequentialProjection>;

static_assert(Teacher<PaperCbfTeacher, TeacherContext>);
static_assert(Teacher<ReleaseCbfTeacher, TeacherContext>);

}  // namespace failbank::shield

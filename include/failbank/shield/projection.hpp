#pragma once
// What a projection of the nominal translation onto the CBF constraints reports (the release's
// projection dict, reference-implementation.md §2.3/§2.7, plus the exact QP's infeasibility).
// A projection turns each barrier value (h_j, ∇h_j) at the end-effector position into the
// half-space ∇h_jᵀ v ≥ −α h_j on the translation command v ∈ [−max_translation, max_translation]³.
#include <concepts>
#include <optional>
#include <span>
#include <string_view>

#include "failbank/core/types.hpp"
#include "failbank/shield/barrier.hpp"
#include "failbank/shield/cbf_config.hpp"

namespace failbank::shield {

enum class ProjectionStatus {
  nominal_safe,   ///< no CBF constraint was active (the translation is at most clipped)
  projected,      ///< at least one CBF constraint changed the translation
  infeasible,     ///< (exact QP only) no point of the box meets every constraint: least-violation point
  invalid_input,  ///< NaN/Inf in the nominal or a barrier value; the translation is zero
};

/// The release's status strings (§2.3); the Stage-2 gate accepts "projected" and "nominal_safe".
inline constexpr std::string_view to_string(ProjectionStatus s) {
  switch (s) {
    case ProjectionStatus::nominal_safe: return "nominal_safe";
    case ProjectionStatus::projected: return "projected";
    case ProjectionStatus::infeasible: return "infeasible";
    case ProjectionStatus::invalid_input: return "invalid_input";
  }
  return "unknown";
}

struct ProjectionResult {
  Vec3 translation = Vec3::Zero();                         ///< ã[:3], normalised action units
  ProjectionStatus status = ProjectionStatus::nominal_safe;
  std::optional<double> min_barrier;                       ///< min_j h_j; empty without obstacles
  int active_constraints = 0;  ///< sequential: half-space steps taken; exact: CBF constraints in the optimal active set
  double violation = 0.0;      ///< exact QP, infeasible: the smallest uniform relaxation δ* (see active_set_qp.hpp)
  int iterations = 0;          ///< exact QP: active-set changes
};

/// A projection: maps the nominal translation u and the barrier values to a ProjectionResult.
template <class P>
concept Projection = requires(P& p, const Vec3& u, std::span<const BarrierValue> values, const CbfConfig& cfg) {
  { p.project(u, values, cfg) } -> std::convertible_to<ProjectionResult>;
};

namespace detail {
inline bool finite_values(const Vec3& u, std::span<const BarrierValue> values) {
  bool ok = all_finite(u);
  for (const BarrierValue& b : values) ok = ok && std::isfinite(b.h) && all_finite(b.grad);
  return ok;
}
inline std::optional<double> min_barrier(std::span<const BarrierValue> values) {
  if (values.empty()) return std::nullopt;
  double m = values[0].h;
  for (const BarrierValue& b : values) m = b.h < m ? b.h : m;
  return m;
}
}  // namespace detail

}  // namespace failbank::shield

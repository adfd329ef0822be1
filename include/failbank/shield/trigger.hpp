#pragma once
// The trigger indicator z_t (reference-implementation.md §2.5): the projection counts as a teacher
// correction when it was active and moved the translation by more than override_eps away from the
// *unclipped* nominal. Clipping alone (status nominal_safe) is never a trigger. The exact QP's
// `infeasible` status is a correction too (the release never reports it); Stage 2 tells it apart
// through the status.
#include "failbank/core/types.hpp"
#include "failbank/shield/projection.hpp"

namespace failbank::shield {

/// ‖ã[:3] − u[:3]‖₂, the logged `norm` (§2.5).
inline double correction_norm(const Vec3& proposed, const Vec3& nominal) { return (proposed - nominal).norm(); }

/// z_t = [status ∈ {projected, infeasible}] ∧ [‖ã[:3] − u[:3]‖ > override_eps].
inline bool cbf_triggered(ProjectionStatus status, const Vec3& proposed, const Vec3& nominal, double override_eps) {
  const bool corrected = status == ProjectionStatus::projected || status == ProjectionStatus::infeasible;
  return corrected && correction_norm(proposed, nominal) > override_eps;
}

}  // namespace failbank::shield

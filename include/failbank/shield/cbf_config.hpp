#pragma once
// The CBF teacher's constants (reference-implementation.md §2.2–§2.5; paper App. E.1.1) and their
// validation. Units: radii and margin in metres, max_translation and override_eps in normalised
// action units (the release mixes the two in n·v ≥ −α·h, §2.3; we keep that contract).
#include <cmath>
#include <string>

#include "failbank/core/error.hpp"

namespace failbank::shield {

struct CbfConfig {
  double alpha = 3.0;             ///< class-K gain: ḣ + α·h ≥ 0 (paper App. E.1.1; release §2.3)
  double max_translation = 1.0;   ///< box |v_i| ≤ max_translation on the translation (§2.3)
  double eef_radius = 0.03;       ///< end-effector radius r_eef, m (§2.2; paper App. E.1.1)
  double obstacle_radius = 0.04;  ///< "oracle_radius": the sphere each hazard becomes, m (§2.1)
  double margin = 0.02;           ///< extra clearance m, m (§2.2; paper App. E.1.1)
  double override_eps = 1e-6;     ///< trigger threshold on ‖ã[:3] − u[:3]‖ (§2.5)
  /// Metres of end-effector motion per unit of normalised translation command in one control
  /// step: the constraint becomes (k ∇h)ᵀ v ≥ −α h with k = action_to_metres, so ḣ is in the
  /// barrier's units per step. 1.0 (default) is the release's contract, which treats the action
  /// as a displacement in metres (§2.3); set your env's controller gain (e.g. 0.05 m per unit).
  double action_to_metres = 1.0;

  /// The release's checks (§2.5): α > 0, max_translation > 0, obstacle_radius > 0,
  /// eef_radius ≥ 0, margin ≥ 0, override_eps ≥ 0; we also refuse NaN/Inf.
  void validate(const ErrorSite& where = {}) const {
    auto fail = [&](const char* field, const char* what) {
      ErrorSite site = where;
      site.field = site.field.empty() ? field : site.field + "." + field;
      failbank::detail::throw_invalid(site, what);
    };
    auto check = [&](double value, const char* field, bool strictly_positive) {
      if (!std::isfinite(value)) fail(field, "must be finite");
      if (strictly_positive ? !(value > 0.0) : !(value >= 0.0))
        fail(field, strictly_positive ? "must be > 0" : "must be >= 0");
    };
    check(alpha, "alpha", true);
    check(max_translation, "max_translation", true);
    check(obstacle_radius, "obstacle_radius", true);
    check(eef_radius, "eef_radius", false);
    check(margin, "margin", false);
    check(override_eps, "override_eps", false);
    check(action_to_metres, "action_to_metres", true);
  }
};

}  // namespace failbank::shield

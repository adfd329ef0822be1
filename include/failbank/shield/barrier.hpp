#pragma once
// The common currency of Stage 1: a barrier's value h(x) and gradient ∇h(x) at the end-effector
// position x (metres), and the ellipsoid shape every barrier here is built from. Any barrier
// (sphere distance-form, ellipsoid quadratic, FCL shape, AEGIS) reports BarrierValue; the
// projections turn each into the CBF half-space ∇hᵀv ≥ −α·h on the translation command v.
#include <cmath>
#include <concepts>
#include <string_view>

#include "failbank/core/error.hpp"
#include "failbank/core/types.hpp"

namespace failbank::shield {

/// h(x) and ∇_x h(x). h > 0 is safe, h = 0 on the boundary.
struct BarrierValue {
  double h = 0.0;
  Vec3 grad = Vec3::Zero();
};

/// An obstacle ellipsoid: centre (m), semi-axis radii (m, > 0), rotation (body -> world).
struct Ellipsoid {
  Vec3 center = Vec3::Zero();
  Vec3 radii = Vec3::Constant(0.04);
  Mat3 rotation = Mat3::Identity();

  static Ellipsoid sphere(const Vec3& c, double r) { return {c, Vec3::Constant(r), Mat3::Identity()}; }

  /// Support radius along the unit direction n: ρ(n) = ‖radii ⊙ (Rᵀ n)‖ (reference-implementation.md §2.2).
  double support_radius(const Vec3& n) const { return radii.cwiseProduct(rotation.transpose() * n).norm(); }
};

/// The unit of a barrier's value h, which Stage 2's forward-safety term s = clip(h / margin)
/// must divide by a margin of the same unit (admit::Thresholds::margin_safe for metric,
/// margin_safe_unitless for unitless):
///   metric   — h is a signed clearance in metres (the release's distance form, FCL distances);
///   unitless — h has no unit (the paper's quadratic ellipsoid barrier (x−c)ᵀP⁻¹(x−c) − 1).
/// A barrier type declares it as `static constexpr BarrierScale scale`; one that does not is
/// taken as metric (barrier_scale_of).
enum class BarrierScale { metric, unitless };

inline constexpr std::string_view to_string(BarrierScale s) { return s == BarrierScale::unitless ? "unitless" : "metric"; }

/// The declared scale of barrier type B (metric when B declares none).
template <class B>
constexpr BarrierScale barrier_scale_of() {
  if constexpr (requires { B::scale; }) return B::scale;
  else return BarrierScale::metric;
}

/// A barrier: evaluate(x) -> BarrierValue at end-effector position x.
template <class B>
concept Barrier = requires(const B& b, const Vec3& x) {
  { b.evaluate(x) } -> std::convertible_to<BarrierValue>;
};

/// True when every entry of the vector is finite (no NaN/Inf).
inline bool all_finite(const Vec3& v) { return std::isfinite(v.x()) && std::isfinite(v.y()) && std::isfinite(v.z()); }

/// Refuses an unusable obstacle: non-finite centre/rotation, a radius that is not finite and > 0,
/// or a rotation that is not orthonormal to 1e-6. `where` names the obstacle in the message.
inline void validate(const Ellipsoid& e, const ErrorSite& where = {}) {
  auto fail = [&](const char* field, const char* what) {
    ErrorSite site = where;
    site.field = site.field.empty() ? field : site.field + "." + field;
    failbank::detail::throw_invalid(site, what);
  };
  if (!all_finite(e.center)) fail("center", "must be finite");
  if (!all_finite(e.radii)) fail("radii", "must be finite");
  if (!(e.radii.minCoeff() > 0.0)) fail("radii", "must be > 0");
  if (!e.rotation.allFinite()) fail("rotation", "must be finite");
  if (!(e.rotation.transpose() * e.rotation - Mat3::Identity()).isZero(1e-6) || !(e.rotation.determinant() > 0.0))
    fail("rotation", "must be a rotation (orthonormal, det +1)");
}

}  // namespace failbank::shield

#pragma once
// The AEGIS barrier (VLSA, arXiv 2512.11891; aegis-arena-openpi.md §A.3): a separating-hyperplane
// CBF between the end-effector ellipsoid E₁ and an obstacle ellipsoid E₂ (Wu & Liu, arXiv
// 2505.20847, p = 2). A unit vector z labels the point s = p₁ + Q̄₁z on ∂E₁ whose outward normal is
// n = Q̄₁⁻¹z / ‖Q̄₁⁻¹z‖; h is the signed gap between the tangent plane of E₁ at s and the nearest
// point of E₂:
//
//   h(p₁, R₁, z) = [ (p₂ − p₁)ᵀ Q̄₁⁻¹ z − ‖Q̄₂ Q̄₁⁻¹ z‖ − 1 ] / ‖Q̄₁⁻¹ z‖,   Q̄ₖ = Rₖ diag(qₖ) Rₖᵀ
//
// (qₖ are semi-axes, so shield::Ellipsoid{center, radii, rotation} is exactly Eₖ). h > 0 means the
// plane strictly separates the ellipsoids. The derivatives are the ones the release's
// `compute_h_coeffs_3d` uses, re-derived here (see aegis_coefficients) and checked against finite
// differences in tests/shield/aegis_barrier.test.cpp.
#include <Eigen/Geometry>

#include <cmath>

#include "failbank/core/types.hpp"
#include "failbank/shield/barrier.hpp"

namespace failbank::shield {

/// The release's regulariser added to every norm and denominator in `compute_h_coeffs_3d`
/// (aegis-arena-openpi.md §A.3, "eps = 1e-10 regularisers").
inline constexpr double kAegisEps = 1e-10;

namespace detail {

inline Mat3 hat(const Vec3& v) {
  Mat3 m;
  m << 0.0, -v.z(), v.y(),  //
      v.z(), 0.0, -v.x(),   //
      -v.y(), v.x(), 0.0;
  return m;
}

inline bool finite(const Vec3& v) { return v.allFinite(); }
inline bool finite(const Mat3& m) { return m.allFinite(); }

/// A usable ellipsoid: finite centre/rotation, strictly positive finite radii.
inline bool valid_ellipsoid(const Ellipsoid& e) {
  return finite(e.center) && finite(e.rotation) && finite(e.radii) && (e.radii.array() > 0.0).all();
}

}  // namespace detail

/// What every obstacle's coefficients share within one step: E₁'s centre, rotation, Q̄₁⁻¹ and Q̄₁⁻²
/// (computed once per step, not once per obstacle).
struct AegisEefFrame {
  Vec3 center = Vec3::Zero();
  Mat3 rotation = Mat3::Identity();
  Mat3 q_inv = Mat3::Identity();   ///< Q̄₁⁻¹ = R₁ diag(1/q₁) R₁ᵀ (exact; the release inverts numerically)
  Mat3 q_inv2 = Mat3::Identity();  ///< Q̄₁⁻² = R₁ diag(1/q₁²) R₁ᵀ

  AegisEefFrame() = default;
  explicit AegisEefFrame(const Ellipsoid& eef)
      : center(eef.center),
        rotation(eef.rotation),
        q_inv(eef.rotation * eef.radii.cwiseInverse().asDiagonal() * eef.rotation.transpose()),
        q_inv2(eef.rotation * eef.radii.cwiseAbs2().cwiseInverse().asDiagonal() * eef.rotation.transpose()) {}
};

namespace detail {
/// Q̄ v = R (q ⊙ Rᵀv) and Q̄² v = R (q² ⊙ Rᵀv), without forming Q̄.
inline Vec3 apply_shape(const Ellipsoid& e, const Vec3& v) {
  return e.rotation * e.radii.cwiseProduct(e.rotation.transpose() * v);
}
inline Vec3 apply_shape_sq(const Ellipsoid& e, const Vec3& v) {
  return e.rotation * e.radii.cwiseAbs2().cwiseProduct(e.rotation.transpose() * v);
}
inline double aegis_barrier(const AegisEefFrame& f, const Ellipsoid& obstacle, const Vec3& z) {
  const Vec3 a = f.q_inv * (z / z.norm());
  return (-apply_shape(obstacle, a).norm() + (obstacle.center - f.center).dot(a) - 1.0) / a.norm();
}
}  // namespace detail

/// The barrier value alone (the release's `compute_h_ij`, no regularisers). `z` need not be unit;
/// it is normalised first, as the release does.
inline double aegis_barrier(const Ellipsoid& eef, const Ellipsoid& obstacle, const Vec3& z) {
  return detail::aegis_barrier(AegisEefFrame(eef), obstacle, z);
}

/// Everything the AEGIS QP needs from one (end-effector, obstacle) pair. Row vectors of the
/// release are stored as Vec3; "body" means the end-effector frame R₁.
struct AegisCoefficients {
  double h = 0.0;             ///< barrier (m), as aegis_barrier
  Vec3 grad_p = Vec3::Zero();  ///< η = ∂h/∂p₁ = −zᵀQ̄₁⁻¹/‖Q̄₁⁻¹z‖, world frame
  Vec3 a_v = Vec3::Zero();     ///< η R₁: ḣ = a_v·v for body-frame linear velocity v
  Vec3 a_omega = Vec3::Zero(); ///< ζ̃ R₁: ḣ = a_ω·ω for body-frame angular velocity ω about p₁
  Vec3 mu = Vec3::Zero();      ///< μ = ∂h/∂z of the formula with its −1 held constant (release)
  Vec3 a_z = Vec3::Zero();     ///< μ (I − zzᵀ): the derivative along the unit sphere
};

/// The release's `compute_h_coeffs_3d`, derived from h = −ρ/‖a‖ with a = Q̄₁⁻¹z, d = p₂ − p₁,
/// t = ‖Q̄₂a‖, ρ = 1 − dᵀa + t:
///  - ∂h/∂p₁ = −aᵀ/‖a‖.
///  - ∂h/∂z = ρ/‖a‖³ zᵀQ̄₁⁻² + dᵀQ̄₁⁻¹/‖a‖ − zᵀQ̄₁⁻¹Q̄₂²Q̄₁⁻¹/(t‖a‖)        (μ)
///  - a world angular velocity ω_w turns Q̄₁ about p₁ with z fixed in the world, so
///    ȧ = (−â + Q̄₁⁻¹ẑ) ω_w and ∂h/∂ω_w = ρ/‖a‖³ zᵀQ̄₁⁻²ẑ + (aᵀQ̄₂²/σ)(â − Q̄₁⁻¹ẑ)
///    + (dᵀQ̄₁⁻¹ẑ + aᵀd̂)/‖a‖ with σ = t‖a‖                                     (ζ̃)
/// Body-frame coefficients are the world ones times R₁. `eps` is the release's regulariser on every
/// norm and denominator (pass 0 for the unregularised derivative).
inline AegisCoefficients aegis_coefficients(const AegisEefFrame& f, const Ellipsoid& obstacle, const Vec3& z_in,
                                            double eps = kAegisEps) {
  const Vec3 d = obstacle.center - f.center;
  const Vec3 z = z_in / (z_in.norm() + eps);
  const Vec3 a = f.q_inv * z;
  const double denom = a.norm() + eps;
  const double term1 = detail::apply_shape(obstacle, a).norm() + eps;
  const double sigma = term1 * denom + eps;
  const double rho = 1.0 - d.dot(a) + term1;
  const double denom3 = denom * denom * denom + eps;

  AegisCoefficients c;
  c.grad_p = -a / denom;
  // Row vectors xᵀM of the release are stored as Mᵀx; ẑᵀv = v × z.
  const Vec3 q2sq_a = detail::apply_shape_sq(obstacle, a);  // (zᵀQ̄₁⁻¹Q̄₂²)ᵀ
  const Vec3 left = f.q_inv * q2sq_a;                        // (zᵀQ̄₁⁻¹Q̄₂²Q̄₁⁻¹)ᵀ
  const Vec3 q_inv2_z = f.q_inv2 * z;
  const Vec3 q_inv_d = f.q_inv * d;
  c.mu = (rho / denom3) * q_inv2_z + (1.0 / denom) * q_inv_d - (1.0 / sigma) * left;

  const Vec3 tmp1 = q_inv2_z.cross(z);                       // ẑᵀ Q̄₁⁻² z
  const Vec3 tmp2 = q2sq_a.cross(a) - left.cross(z);         // (â − Q̄₁⁻¹ẑ)ᵀ Q̄₂² a
  const Vec3 tmp3 = q_inv_d.cross(z) + a.cross(d);           // ẑᵀQ̄₁⁻¹d + d̂ᵀa
  const Vec3 zeta = (rho / denom3) * tmp1 + (1.0 / sigma) * tmp2 + (1.0 / denom) * tmp3;

  c.a_v = f.rotation.transpose() * c.grad_p;  // (η R₁)ᵀ
  c.a_omega = f.rotation.transpose() * zeta;  // (ζ̃ R₁)ᵀ
  // The release re-normalises z inside project_matrix with its own 1e-12 guard.
  const Vec3 zp = z / (z.norm() + 1e-12);
  c.a_z = c.mu - zp * zp.dot(c.mu);
  c.h = detail::aegis_barrier(f, obstacle, z_in);
  return c;
}

inline AegisCoefficients aegis_coefficients(const Ellipsoid& eef, const Ellipsoid& obstacle, const Vec3& z,
                                            double eps = kAegisEps) {
  return aegis_coefficients(AegisEefFrame(eef), obstacle, z, eps);
}

/// The AEGIS barrier as a shield::Barrier of the end-effector ellipsoid centre p₁: the shape
/// (radii, rotation) of E₁ and the direction z are held fixed, evaluate(p₁) returns h and ∂h/∂p₁.
struct AegisBarrier {
  Ellipsoid obstacle{};
  Vec3 eef_radii = Vec3(0.06, 0.12, 0.11);  // §A.2 / §A.9
  Mat3 eef_rotation = Mat3::Identity();
  Vec3 z = Vec3::UnitX();

  BarrierValue evaluate(const Vec3& p1) const {
    const AegisEefFrame f(Ellipsoid{p1, eef_radii, eef_rotation});
    const Vec3 a = f.q_inv * (z / z.norm());
    return {detail::aegis_barrier(f, obstacle, z), -a / a.norm()};
  }
};
static_assert(Barrier<AegisBarrier>);

}  // namespace failbank::shield

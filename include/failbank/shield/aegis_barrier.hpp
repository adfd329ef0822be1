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

/// Q̄ = R diag(q) Rᵀ: maps the unit ball onto the ellipsoid (centred).
inline Mat3 shape_matrix(const Ellipsoid& e) {
  return e.rotation * e.radii.asDiagonal() * e.rotation.transpose();
}

/// Q̄⁻¹ = R diag(1/q) Rᵀ (exact for orthonormal R; the release inverts Q̄ numerically).
inline Mat3 inverse_shape_matrix(const Ellipsoid& e) {
  return e.rotation * e.radii.cwiseInverse().asDiagonal() * e.rotation.transpose();
}

inline bool finite(const Vec3& v) { return v.allFinite(); }
inline bool finite(const Mat3& m) { return m.allFinite(); }

/// A usable ellipsoid: finite centre/rotation, strictly positive finite radii.
inline bool valid_ellipsoid(const Ellipsoid& e) {
  return finite(e.center) && finite(e.rotation) && finite(e.radii) && (e.radii.array() > 0.0).all();
}

}  // namespace detail

/// The barrier value alone (the release's `compute_h_ij`, no regularisers). `z` need not be unit;
/// it is normalised first, as the release does.
inline double aegis_barrier(const Ellipsoid& eef, const Ellipsoid& obstacle, const Vec3& z) {
  const Mat3 q1_inv = detail::inverse_shape_matrix(eef);
  const Mat3 q2 = detail::shape_matrix(obstacle);
  const Vec3 zn = z / z.norm();
  const Vec3 a = q1_inv * zn;
  const double term1 = (q2 * a).norm();
  const double term2 = (obstacle.center - eef.center).dot(a);
  return (-term1 + term2 - 1.0) / a.norm();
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
inline AegisCoefficients aegis_coefficients(const Ellipsoid& eef, const Ellipsoid& obstacle, const Vec3& z_in,
                                            double eps = kAegisEps) {
  const Mat3 q1_inv = detail::inverse_shape_matrix(eef);
  const Mat3 q1_inv2 = q1_inv * q1_inv;
  const Mat3 q2 = detail::shape_matrix(obstacle);
  const Mat3 q2_sq = q2 * q2;
  const Vec3 d = obstacle.center - eef.center;

  const Vec3 z = z_in / (z_in.norm() + eps);
  const Vec3 a = q1_inv * z;
  const double denom = a.norm() + eps;
  const double term1 = (q2 * a).norm() + eps;
  const double sigma = term1 * denom + eps;
  const double rho = 1.0 - d.dot(a) + term1;
  const double denom3 = denom * denom * denom + eps;

  AegisCoefficients c;
  c.grad_p = -a / denom;
  // Row vectors written as column vectors: (zᵀM)ᵀ = Mᵀz = Mz for symmetric M.
  const Vec3 left = q1_inv * (q2_sq * a);  // (zᵀQ̄₁⁻¹Q̄₂²Q̄₁⁻¹)ᵀ
  c.mu = (rho / denom3) * (q1_inv2 * z) + (1.0 / denom) * (q1_inv * d) - (1.0 / sigma) * left;

  const Mat3 z_hat = detail::hat(z);
  // Each row vector xᵀM of the release is stored as Mᵀx.
  const Vec3 tmp1 = z_hat.transpose() * (q1_inv2 * z);
  const Vec3 left_vec = q2_sq * a;  // (zᵀQ̄₁⁻¹Q̄₂²)ᵀ
  const Vec3 tmp2 = (detail::hat(a) - q1_inv * z_hat).transpose() * left_vec;
  const Vec3 tmp3 = z_hat.transpose() * (q1_inv * d) + detail::hat(d).transpose() * a;
  const Vec3 zeta = (rho / denom3) * tmp1 + (1.0 / sigma) * tmp2 + (1.0 / denom) * tmp3;

  c.a_v = eef.rotation.transpose() * c.grad_p;  // (η R₁)ᵀ
  c.a_omega = eef.rotation.transpose() * zeta;  // (ζ̃ R₁)ᵀ
  // The release re-normalises z inside project_matrix with its own 1e-12 guard.
  const Vec3 zp = z / (z.norm() + 1e-12);
  c.a_z = c.mu - zp * zp.dot(c.mu);
  c.h = aegis_barrier(eef, obstacle, z_in);
  return c;
}

/// The AEGIS barrier as a shield::Barrier of the end-effector ellipsoid centre p₁: the shape
/// (radii, rotation) of E₁ and the direction z are held fixed, evaluate(p₁) returns h and ∂h/∂p₁.
struct AegisBarrier {
  Ellipsoid obstacle{};
  Vec3 eef_radii = Vec3(0.06, 0.12, 0.11);  // §A.2 / §A.9
  Mat3 eef_rotation = Mat3::Identity();
  Vec3 z = Vec3::UnitX();

  BarrierValue evaluate(const Vec3& p1) const {
    const Ellipsoid eef{p1, eef_radii, eef_rotation};
    const Mat3 q1_inv = detail::inverse_shape_matrix(eef);
    const Vec3 a = q1_inv * (z / z.norm());
    return {aegis_barrier(eef, obstacle, z), -a / a.norm()};
  }
};
static_assert(Barrier<AegisBarrier>);

}  // namespace failbank::shield

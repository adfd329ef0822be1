#pragma once
// The paper's quadratic ellipsoid barrier (App. E.1.1):
//   h_j(x) = (x − c_j)ᵀ P_j⁻¹ (x − c_j) − 1,   ∇h_j(x) = 2 P_j⁻¹ (x − c_j),
// h > 0 outside the ellipsoid. The paper lists r_eef 0.03, inflation 0.04 and margin 0.02 without
// saying how they enter P_j; we fold them into the semi-axes: s = radii + r_eef + m (the obstacle's
// radii play the inflation 0.04 when hazards are the release's 0.04 m spheres, §2.1), so
// P_j = R diag(s²) Rᵀ.
#include <cmath>
#include <string>

#include <Eigen/Cholesky>

#include "failbank/core/compilation.hpp"
#include "failbank/shield/barrier.hpp"
#include "failbank/shield/cbf_config.hpp"

namespace failbank::shield {

struct EllipsoidQuadraticBarrier {
  /// h has no unit: a point 5 cm outside a 9 cm sphere has h = 1.42, not 0.05 (BarrierScale).
  static constexpr BarrierScale scale = BarrierScale::unitless;
  Vec3 center = Vec3::Zero();
  Mat3 shape_inverse = Mat3::Identity();  ///< P⁻¹ (symmetric positive definite)

  /// From an explicit shape matrix P. Throws invalid_argument (naming `where` and field "shape")
  /// unless P is finite, symmetric to 1e-9 relative and positive definite.
  FAILBANK_DECL static EllipsoidQuadraticBarrier from_shape(const Vec3& c, const Mat3& p, const ErrorSite& where = {});

  /// The barrier of `obstacle` inflated by r_eef + m under `cfg` (see the header comment).
  static EllipsoidQuadraticBarrier make(const Ellipsoid& obstacle, const CbfConfig& cfg) {
    const Vec3 s = obstacle.radii.array() + (cfg.eef_radius + cfg.margin);
    const Vec3 inv_s2 = s.cwiseProduct(s).cwiseInverse();
    Mat3 inv = obstacle.rotation * inv_s2.asDiagonal() * obstacle.rotation.transpose();
    inv = 0.5 * (inv + inv.transpose());
    return {obstacle.center, inv};
  }

  BarrierValue evaluate(const Vec3& x) const {
    const Vec3 d = x - center;
    const Vec3 w = shape_inverse * d;
    return {d.dot(w) - 1.0, 2.0 * w};
  }
};

#if FAILBANK_DEFINITIONS
FAILBANK_DECL EllipsoidQuadraticBarrier EllipsoidQuadraticBarrier::from_shape(const Vec3& c, const Mat3& p, const ErrorSite& where) {
  auto fail = [&](const char* field, const char* what) {
    ErrorSite site = where;
    site.field = site.field.empty() ? field : site.field + "." + field;
    failbank::detail::throw_invalid(site, what);
  };
  if (!all_finite(c)) fail("center", "must be finite");
  if (!p.allFinite()) fail("shape", "must be finite");
  const double magnitude = p.cwiseAbs().maxCoeff();
  if (!(magnitude > 0.0) || !((p - p.transpose()).cwiseAbs().maxCoeff() <= 1e-9 * magnitude))
    fail("shape", "must be symmetric and non-zero");
  const Mat3 sym = 0.5 * (p + p.transpose());
  const Eigen::LLT<Mat3> llt(sym);
  // A Cholesky factor exists for positive definite P; also refuse P that is PD only in rounding.
  if (llt.info() != Eigen::Success || !(llt.matrixL().toDenseMatrix().diagonal().minCoeff() > 1e-9 * std::sqrt(magnitude)))
    fail("shape", "must be positive definite");
  Mat3 inv = llt.solve(Mat3::Identity());
  inv = 0.5 * (inv + inv.transpose());
  return {c, inv};
}
#endif

static_assert(Barrier<EllipsoidQuadraticBarrier>);

}  // namespace failbank::shield

#pragma once
// The release's distance-form barrier (reference-implementation.md §2.2):
//   h_j(x) = ‖x − c_j‖ − (r_eef + ρ_j(n_j) + m),   n_j = (x − c_j)/‖x − c_j‖,
// with ρ_j the ellipsoid's support radius along n_j. The release only ever builds spheres
// (ρ_j = obstacle radius 0.04, §2.1), so with the defaults h_j = d_j − 0.09 m.
//
// Arithmetic is written out left to right in IEEE double (no FMA on the default x86-64 target),
// the order numpy evaluates the release's expressions in, so that the sequential projection built on
// it reproduces the release's numbers.
#include <cmath>

#include "failbank/shield/barrier.hpp"
#include "failbank/shield/cbf_config.hpp"

namespace failbank::shield {

struct SphereDistanceBarrier {
  static constexpr BarrierScale scale = BarrierScale::metric;  ///< h is a clearance in metres
  Ellipsoid obstacle{};
  double eef_radius = 0.03;  ///< r_eef, m (§2.2)
  double margin = 0.02;      ///< m, m (§2.2)
  /// For a non-spherical ellipsoid the release uses n_j as the constraint normal although the true
  /// gradient has an extra term from ρ_j(n(x)). false (default): the true gradient; true: n_j.
  /// For spheres both are the same vector, bit for bit.
  bool release_normal = false;

  /// The barrier of `obstacle` under `cfg` (eef radius and margin; the shape is used as given).
  static SphereDistanceBarrier make(const Ellipsoid& obstacle, const CbfConfig& cfg) {
    return {obstacle, cfg.eef_radius, cfg.margin, false};
  }

  BarrierValue evaluate(const Vec3& x) const {
    const double dx = x.x() - obstacle.center.x();
    const double dy = x.y() - obstacle.center.y();
    const double dz = x.z() - obstacle.center.z();
    const double d = std::sqrt(dx * dx + dy * dy + dz * dz);
    Vec3 n = Vec3::UnitX();  // §2.2: at the centre (d ≤ 1e-12) the release picks e_x
    if (d > 1e-12) n = Vec3(dx / d, dy / d, dz / d);
    const double rho = support_radius(n);
    const double clearance = eef_radius + rho + margin;
    BarrierValue out{d - clearance, n};
    if (!release_normal && d > 1e-12 && !is_sphere()) {
      // ∇h = n − (I − n nᵀ) ∇_n ρ / d with ∇_n ρ = R D² Rᵀ n / ρ (D = diag(radii)).
      const Vec3 body = obstacle.rotation.transpose() * n;
      const Vec3 grad_rho = obstacle.rotation * (obstacle.radii.cwiseProduct(obstacle.radii).cwiseProduct(body)) / rho;
      out.grad = n - (grad_rho - n * n.dot(grad_rho)) / d;
    }
    return out;
  }

  bool is_sphere() const { return obstacle.radii.x() == obstacle.radii.y() && obstacle.radii.y() == obstacle.radii.z(); }

 private:
  // ρ(n) = ‖radii ⊙ (Rᵀ n)‖, spelled out in numpy's order (matmul row sums, then the 2-norm).
  double support_radius(const Vec3& n) const {
    const Mat3& r = obstacle.rotation;
    double s[3];
    for (int i = 0; i < 3; ++i) {
      const double body = r(0, i) * n.x() + r(1, i) * n.y() + r(2, i) * n.z();
      s[i] = obstacle.radii[i] * body;
    }
    return std::sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2]);
  }
};

static_assert(Barrier<SphereDistanceBarrier>);

}  // namespace failbank::shield

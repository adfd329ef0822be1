#pragma once
// Minimum-volume enclosing ellipsoid of a point cloud (Khachiyan's algorithm), so obstacle
// ellipsoids can come from perception the way AEGIS builds them (aegis-arena-openpi.md §A.1: the
// release solves max log det M s.t. ‖M pᵢ − g‖ ≤ 1 with CVXPY/SCS over the convex-hull vertices;
// Khachiyan solves the same problem without a conic solver; interior points do not change the
// optimum, so no hull is needed).
//
// Khachiyan (1996) with the away steps of Todd & Yıldırım (2007): lift pᵢ to qᵢ = (pᵢ, 1), start
// from uniform weights u, and repeatedly move weight towards the point with the largest value
// ωᵢ = qᵢᵀ (Σⱼ uⱼ qⱼqⱼᵀ)⁻¹ qᵢ, or away from the weighted point with the smallest (plain Khachiyan
// converges sublinearly; the away steps make it linear). Optimality is max ωᵢ = d + 1 on the
// support, so the stopping rule is max(ω₊/(d+1) − 1, 1 − ω₋/(d+1)) ≤ tolerance. At the end c = Σ uᵢpᵢ and A = (1/d)(Σ uᵢ pᵢpᵢᵀ − ccᵀ)⁻¹ describe
// {x : (x − c)ᵀ A (x − c) ≤ 1}. Semi-axes are 1/√eig(A), sorted descending like the release's
// `fit_ellipse`, with the matching eigenvectors as the rotation (made proper, det = +1).
#include <Eigen/Dense>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <limits>
#include <span>
#include <string>
#include <vector>

#include "failbank/core/error.hpp"
#include "failbank/core/types.hpp"
#include "failbank/shield/barrier.hpp"

namespace failbank::shield {

struct MveeOptions {
  double tolerance = 1e-7;   ///< relative optimality gap: max(ω₊/(d+1) − 1, 1 − ω₋/(d+1))
  int max_iterations = 20000;
  /// Khachiyan's ellipsoid is (1 + O(tolerance))-optimal but may leave points a hair outside.
  /// true scales it up by the largest residual so every point is inside (the release's constraint
  /// ‖M pᵢ − g‖ ≤ 1 is hard, so containment is the faithful property).
  bool ensure_containment = true;
  /// Relative size of the smallest principal spread below which the cloud counts as flat
  /// (coplanar / collinear) and no ellipsoid of positive volume exists.
  double degeneracy_tolerance = 1e-9;
};

struct MveeResult {
  Ellipsoid ellipsoid{};
  Mat3 shape = Mat3::Identity();  ///< A: (x − c)ᵀA(x − c) ≤ 1
  int iterations = 0;
  bool converged = false;         ///< false: max_iterations reached (the ellipsoid is still valid)
  double max_residual = 0.0;      ///< maxᵢ (pᵢ − c)ᵀA(pᵢ − c) before any containment scaling
};

/// Fits the MVEE of `points` (≥ 4 affinely independent points). Throws failbank::invalid_argument
/// for fewer than 4 points, non-finite coordinates (naming the point) or a flat cloud.
inline MveeResult fit_mvee_report(std::span<const Vec3> points, const MveeOptions& options = {}) {
  const std::size_t n = points.size();
  constexpr int d = 3;
  if (n < 4)
    failbank::detail::throw_invalid({"", "", "points"}, "fit_mvee: need at least 4 points for a 3-D ellipsoid, got " +
                                                  std::to_string(n));
  for (std::size_t i = 0; i < n; ++i)
    if (!points[i].allFinite())
      failbank::detail::throw_invalid({"", "point " + std::to_string(i), "points"}, "fit_mvee: point is not finite");
  if (!(options.tolerance > 0.0) || options.max_iterations < 1)
    failbank::detail::throw_invalid({"", "", "options"}, "fit_mvee: tolerance must be positive and max_iterations >= 1");

  // Degeneracy: the centred scatter must have full rank relative to its size. Work relative to the
  // centroid so the test does not depend on where the cloud sits.
  Vec3 mean = Vec3::Zero();
  for (const auto& p : points) mean += p;
  mean /= static_cast<double>(n);
  Mat3 scatter = Mat3::Zero();
  for (const auto& p : points) scatter += (p - mean) * (p - mean).transpose();
  const Eigen::SelfAdjointEigenSolver<Mat3> scatter_eig(scatter);
  const Vec3 spread = scatter_eig.eigenvalues().cwiseMax(0.0);
  if (!(spread.maxCoeff() > 0.0) || spread.minCoeff() <= options.degeneracy_tolerance * spread.maxCoeff())
    failbank::detail::throw_invalid({"", "", "points"},
                          "fit_mvee: the points are degenerate (coincident, collinear or coplanar); no ellipsoid of "
                          "positive volume encloses them");

  // Khachiyan on centred coordinates (better conditioned; the ellipsoid is translated back).
  std::vector<Eigen::Vector4d> q(n);
  for (std::size_t i = 0; i < n; ++i) q[i] << points[i] - mean, 1.0;
  std::vector<double> u(n, 1.0 / static_cast<double>(n));
  MveeResult out;
  const double lifted = d + 1.0;
  for (int it = 0; it < options.max_iterations; ++it) {
    Eigen::Matrix4d x = Eigen::Matrix4d::Zero();
    for (std::size_t i = 0; i < n; ++i) x.noalias() += u[i] * q[i] * q[i].transpose();
    const Eigen::LDLT<Eigen::Matrix4d> x_inv(x);
    std::size_t j_plus = 0, j_minus = 0;
    double k_plus = -1.0, k_minus = std::numeric_limits<double>::infinity();
    for (std::size_t i = 0; i < n; ++i) {
      const double wi = q[i].dot(x_inv.solve(q[i]));
      if (wi > k_plus) {
        k_plus = wi;
        j_plus = i;
      }
      if (u[i] > 0.0 && wi < k_minus) {
        k_minus = wi;
        j_minus = i;
      }
    }
    out.iterations = it + 1;
    const double eps_plus = k_plus / lifted - 1.0;   // how far the worst point is outside
    const double eps_minus = 1.0 - k_minus / lifted; // how far a weighted point is inside
    if (std::max(eps_plus, eps_minus) <= options.tolerance) {
      out.converged = true;
      break;
    }
    double beta = 0.0;
    std::size_t j = j_plus;
    if (eps_plus > eps_minus) {  // Khachiyan's step towards the worst point
      beta = (k_plus - lifted) / (lifted * (k_plus - 1.0));
    } else {  // away step: take weight off an interior point, at most all of it
      j = j_minus;
      const double drop_all = -u[j] / (1.0 - u[j]);
      beta = k_minus > 1.0 ? std::max((k_minus - lifted) / (lifted * (k_minus - 1.0)), drop_all) : drop_all;
    }
    for (std::size_t i = 0; i < n; ++i) u[i] *= (1.0 - beta);
    u[j] += beta;
    if (u[j] < 0.0) u[j] = 0.0;  // rounding of a full drop
  }

  Vec3 c = Vec3::Zero();
  for (std::size_t i = 0; i < n; ++i) c += u[i] * q[i].head<3>();
  Mat3 cov = Mat3::Zero();
  for (std::size_t i = 0; i < n; ++i) cov.noalias() += u[i] * q[i].head<3>() * q[i].head<3>().transpose();
  cov -= c * c.transpose();
  Mat3 a = cov.inverse() / static_cast<double>(d);

  double max_residual = 0.0;
  for (std::size_t i = 0; i < n; ++i) {
    const Vec3 r = q[i].head<3>() - c;
    max_residual = std::max(max_residual, r.dot(a * r));
  }
  out.max_residual = max_residual;
  if (options.ensure_containment && max_residual > 1.0) a /= max_residual;

  const Eigen::SelfAdjointEigenSolver<Mat3> eig(a);
  if (eig.info() != Eigen::Success || !(eig.eigenvalues().minCoeff() > 0.0))
    failbank::detail::throw_invalid({"", "", "points"}, "fit_mvee: the fitted shape is not positive definite (degenerate points)");
  // Semi-axes 1/√λ, largest first (λ ascending → axes descending, as fit_ellipse sorts them).
  std::array<int, 3> order{0, 1, 2};
  const Vec3 axes = eig.eigenvalues().cwiseSqrt().cwiseInverse();
  std::sort(order.begin(), order.end(), [&](int i, int j) { return axes[i] > axes[j]; });
  Mat3 rot;
  Vec3 radii;
  for (int k = 0; k < 3; ++k) {
    rot.col(k) = eig.eigenvectors().col(order[static_cast<std::size_t>(k)]);
    radii[k] = axes[order[static_cast<std::size_t>(k)]];
  }
  if (rot.determinant() < 0.0) rot.col(2) = -rot.col(2);  // a proper rotation; the set is unchanged

  out.shape = a;
  out.ellipsoid = Ellipsoid{c + mean, radii, rot};
  return out;
}

/// The fitted ellipsoid only (see fit_mvee_report).
inline Ellipsoid fit_mvee(std::span<const Vec3> points, const MveeOptions& options = {}) {
  return fit_mvee_report(points, options).ellipsoid;
}

}  // namespace failbank::shield

#pragma once
// Seeded random CBF-QP instances, the distribution the issue benchmarks on: u ∈ [−1.2, 1.2]³,
// unit normals, h ∈ [−0.05, 0.3], α = 3 (so b = −3h), box ±1. Used by the tests and benchmarks,
// and by anyone comparing another QpSolver against ActiveSetQp3 on the same problems.
// random_dense_cbf_qp: the same distribution in `dim` dimensions (u ∈ [−1.2, 1.2]^dim, normals
// uniform on the sphere), for DenseActiveSetQp and outside solvers.
#include "failbank/core/rng.hpp"
#include "failbank/shield/active_set_qp.hpp"
#include "failbank/shield/cbf_qp_problem.hpp"

namespace failbank::shield {

struct CbfQpInstanceOptions {
  double u_range = 1.2;   ///< u_i ~ U(−u_range, u_range)
  double h_min = -0.05;   ///< h_j ~ U(h_min, h_max)
  double h_max = 0.3;
  double alpha = 3.0;     ///< b_j = −α h_j
  double bound = 1.0;     ///< box ±bound
  double scale_min = 1.0; ///< ‖g_j‖ ~ U(scale_min, scale_max) (1, 1: unit normals)
  double scale_max = 1.0;
};

/// Fills `p` with `m` rows (m ≤ capacity) drawn from `rng`.
template <int N>
void random_cbf_qp(Rng& rng, int m, CbfQpProblem<N>& p, const CbfQpInstanceOptions& o = {}) {
  p.clear();
  p.bound = o.bound;
  // Coordinates are drawn z, y, x: the order GCC's right-to-left argument evaluation gave when the
  // 10^4-instance sets (and the results the tests pin on them) were made, written out so that
  // every compiler draws the same instances (argument evaluation order is unspecified,
  // [expr.call]/8).
  const auto draw_zyx = [](auto&& draw) {
    const double z = draw(), y = draw(), x = draw();
    return Vec3(x, y, z);
  };
  p.u = draw_zyx([&] { return rng.uniform(-o.u_range, o.u_range); });
  for (int j = 0; j < m && j < N; ++j) {
    Vec3 n = draw_zyx([&] { return rng.normal(); });
    while (n.squaredNorm() < 1e-12) n = draw_zyx([&] { return rng.normal(); });
    const double scale = o.scale_min == o.scale_max ? o.scale_min : rng.uniform(o.scale_min, o.scale_max);
    const double h = rng.uniform(o.h_min, o.h_max);
    p.add(n.normalized() * scale, -o.alpha * h * scale);
  }
}

/// Fills `p` (resized to `dim`) with `m` rows (m ≤ capacity) drawn from `rng`, coordinates in order.
template <int N, int M, int D>
void random_dense_cbf_qp(Rng& rng, int dim, int m, DenseCbfQpProblem<N, M, D>& p, const CbfQpInstanceOptions& o = {}) {
  p.resize(dim);
  p.bound = o.bound;
  for (int i = 0; i < p.dim(); ++i) p.u[i] = rng.uniform(-o.u_range, o.u_range);
  QpVector<N, D> n = p.u;
  for (int j = 0; j < m && j < M; ++j) {
    do {
      for (int i = 0; i < p.dim(); ++i) n[i] = rng.normal();
    } while (n.squaredNorm() < 1e-12);
    const double scale = o.scale_min == o.scale_max ? o.scale_min : rng.uniform(o.scale_min, o.scale_max);
    const double h = rng.uniform(o.h_min, o.h_max);
    p.add(n.normalized() * scale, -o.alpha * h * scale);
  }
}

}  // namespace failbank::shield

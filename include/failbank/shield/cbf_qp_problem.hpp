#pragma once
// The CBF QP's data in any dimension (the paper's QP, App. E.1.1, with the action space of the
// user's robot):
//
//   min_v ½‖v − u‖²   s.t.   g_jᵀ v ≥ b_j  (j < count),   −T_i ≤ v_i ≤ T_i  (i < dim),
//
// with one bound T for every variable (`bound`, the paper's per-axis action limit) or one per
// variable (set_bounds(): a joint-velocity limit per joint). DenseCbfQpProblem<N> for N variables known at compile time (N = 3: the translation command of
// the paper, CbfQpProblem), DenseCbfQpProblem<Eigen::Dynamic, M, MaxDim> for a dimension chosen at
// run time (resize(dim) once; every storage is fixed-capacity, so nothing is ever allocated).
// The CBF rows of a joint-space barrier are g_j = J_k(q)ᵀ ∇h_j, b_j = −α h_j (shield/jacobian_teacher.hpp).
#include <array>
#include <cmath>
#include <cstddef>

#include <Eigen/Core>

#include "failbank/core/status.hpp"

namespace failbank::shield {

/// An N-vector with fixed capacity MaxDim (N = Eigen::Dynamic: sized at run time, never on the heap).
template <int N, int MaxDim = N>
using QpVector = Eigen::Matrix<double, N, 1, Eigen::ColMajor, MaxDim, 1>;

namespace detail {
template <class V>
V qp_zero() {
  if constexpr (V::RowsAtCompileTime == Eigen::Dynamic) {
    return V();  // size 0 until the problem is resized
  } else {
    return V::Zero();
  }
}
}  // namespace detail

/// The CBF QP's data: nominal u, CBF rows g_jᵀv ≥ b_j, box bound T. Fixed capacity.
template <int N, int MaxConstraints = 32, int MaxDim = N>
struct DenseCbfQpProblem {
  static_assert(MaxConstraints >= 1, "need room for at least one constraint");
  static_assert(N == Eigen::Dynamic ? MaxDim >= 1 : (N >= 1 && MaxDim == N),
                "fixed N needs MaxDim = N; Eigen::Dynamic needs MaxDim >= 1");
  static constexpr int dim_at_compile_time = N;
  static constexpr int max_dim = MaxDim;
  static constexpr int max_constraints = MaxConstraints;
  using Vector = QpVector<N, MaxDim>;

  Vector u = detail::qp_zero<Vector>();  ///< nominal action (N = Eigen::Dynamic: size set by resize)
  double bound = 1.0;                    ///< T: |v_i| ≤ T for every i, must be finite and > 0
  /// Per-variable bounds |v_i| ≤ bounds_i instead of `bound` (set by set_bounds(); every entry
  /// must be finite and > 0, else the solvers return invalid_input). False: `bound` for every i.
  bool per_variable_bound = false;
  Vector bounds = detail::qp_zero<Vector>();  ///< T_i when per_variable_bound (size dim())
  int count = 0;                         ///< number of CBF rows in use
  std::array<Vector, MaxConstraints> normal{};  ///< g_j (each of size dim())
  std::array<double, MaxConstraints> rhs{};     ///< b_j

  int dim() const noexcept { return static_cast<int>(u.size()); }
  /// Sets the dimension (1 ≤ dim ≤ MaxDim; fixed N: must be N), u = 0 and no rows. False (and
  /// nothing changed) for a dimension the problem cannot hold.
  bool resize(int dim) noexcept {
    if (dim < 1 || dim > MaxDim || (N != Eigen::Dynamic && dim != N)) return false;
    u.setZero(dim);
    count = 0;
    per_variable_bound = false;
    return true;
  }
  /// One bound T for every variable (clears per-variable bounds).
  void set_bound(double t) noexcept {
    bound = t;
    per_variable_bound = false;
  }
  /// |v_i| ≤ t_i per variable (e.g. joint-velocity limits); false (nothing changed) when t is not
  /// of size dim(). Validity (finite, > 0) is the solver's check.
  template <class Derived>
  bool set_bounds(const Eigen::MatrixBase<Derived>& t) noexcept {
    if (t.size() != u.size()) return false;
    bounds = t;
    per_variable_bound = true;
    return true;
  }
  /// The bound of variable i.
  double bound_of(int i) const noexcept { return per_variable_bound ? bounds[i] : bound; }
  /// Every bound finite and > 0 (and of the right size).
  bool bounds_valid() const noexcept {
    if (!per_variable_bound) return std::isfinite(bound) && bound > 0.0;
    if (bounds.size() != u.size()) return false;
    for (int i = 0; i < bounds.size(); ++i)
      if (!(std::isfinite(bounds[i]) && bounds[i] > 0.0)) return false;
    return true;
  }
  /// The largest bound (the problem's box scale).
  double max_bound() const noexcept { return per_variable_bound && bounds.size() > 0 ? bounds.maxCoeff() : bound; }
  void clear() noexcept { count = 0; }
  /// Appends gᵀv ≥ b; false (and nothing added) when full or when g is not of size dim().
  template <class Derived>
  bool add(const Eigen::MatrixBase<Derived>& g, double b) noexcept {
    if (count >= MaxConstraints || g.size() != u.size()) return false;
    normal[static_cast<std::size_t>(count)] = g;
    rhs[static_cast<std::size_t>(count)] = b;
    ++count;
    return true;
  }
};

/// The solution and its KKT certificate: v − u = Σ_j multiplier_j g_j + box_multiplier with
/// multiplier_j ≥ 0 (zero unless row j is active) and box_multiplier_i > 0 only at v_i = −T_i,
/// < 0 only at v_i = +T_i. For an infeasible problem the certificate is that of the relaxed problem
/// (rows b_j − δ*·‖g_j‖).
template <int N, int MaxConstraints = 32, int MaxDim = N>
struct DenseCbfQpSolution {
  using Vector = QpVector<N, MaxDim>;
  Vector v = detail::qp_zero<Vector>();
  QpStatus status = QpStatus::optimal;
  double violation = 0.0;  ///< δ* (0 when feasible)
  int iterations = 0;      ///< working-set changes (adds + drops) of the final solve
  int active_count = 0;    ///< CBF rows in the final working set
  std::array<double, MaxConstraints> multiplier{};  ///< entries [0, count) are set
  Vector box_multiplier = detail::qp_zero<Vector>();
};

/// The paper's R³ translation QP (ActiveSetQp3's problem and solution).
template <int MaxConstraints = 32>
using CbfQpProblem = DenseCbfQpProblem<3, MaxConstraints>;
template <int MaxConstraints = 32>
using CbfQpSolution = DenseCbfQpSolution<3, MaxConstraints>;

/// Run-time dimension up to MaxDim (e.g. a 6-D twist or 7 joint velocities chosen by config).
template <int MaxConstraints = 32, int MaxDim = 16>
using DynamicCbfQpProblem = DenseCbfQpProblem<Eigen::Dynamic, MaxConstraints, MaxDim>;
template <int MaxConstraints = 32, int MaxDim = 16>
using DynamicCbfQpSolution = DenseCbfQpSolution<Eigen::Dynamic, MaxConstraints, MaxDim>;

}  // namespace failbank::shield

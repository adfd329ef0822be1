#pragma once
// The exact joint CBF projection (the paper's QP, App. E.1.1) and its built-in solver:
//
//   min_v ½‖v − u‖²   s.t.   g_jᵀ v ≥ b_j  (j < count),   −T ≤ v_i ≤ T  (i = 0, 1, 2),
//
// with g_j = ∇h_j(x), b_j = −α h_j(x) and T = max_translation. ActiveSetQp3 is the dual active-set
// method of Goldfarb & Idnani (1983) specialised to H = I in R³: it starts at the unconstrained
// minimum v = u, adds the most violated constraint, and keeps the working set primal-feasible
// and dual-feasible. In R³ at most three linearly independent constraints are ever in the working
// set, so every step is a closed form: one constraint is a projection on a plane, two use the
// cross product of their normals, three use Cramer's rule. Nothing is allocated: all storage is
// fixed-size (MaxConstraints CBF rows, the 6 box rows are implicit).
//
// Constraints are normalised to unit normals ĝ_j = g_j/‖g_j‖, b̂_j = b_j/‖g_j‖ (this changes
// neither the feasible set nor the solution; it puts all rows, box included, on one scale).
//
// Infeasibility (no box point meets every row) is reported as QpStatus::infeasible with the
// least-violation solution: δ* = the smallest δ ≥ 0 for which {|v_i| ≤ T, ĝ_jᵀv ≥ b̂_j − δ ∀j} is
// non-empty (distance units of v), and v = the exact projection of u onto that relaxed set. δ* is
// found by bisection on δ (to 1e-13) with the same active-set solve as the feasibility oracle;
// this path is rare and costs ~45 solves. A row with ‖g_j‖ ≤ 1e-12 cannot be acted on: if
// b_j ≤ 0 it always holds and is dropped, otherwise the status is infeasible and the violation is
// at least b_j.
#include <algorithm>
#include <array>
#include <cmath>
#include <limits>

#include "failbank/core/status.hpp"
#include "failbank/core/types.hpp"

namespace failbank::shield {

/// The CBF QP's data: nominal u, CBF rows g_jᵀv ≥ b_j, box bound T. Fixed capacity.
template <int MaxConstraints = 32>
struct CbfQpProblem {
  static_assert(MaxConstraints >= 1, "need room for at least one constraint");
  static constexpr int max_constraints = MaxConstraints;

  Vec3 u = Vec3::Zero();  ///< nominal translation
  double bound = 1.0;     ///< T: |v_i| ≤ T, must be finite and > 0
  int count = 0;          ///< number of CBF rows in use
  std::array<Vec3, MaxConstraints> normal{};  ///< g_j
  std::array<double, MaxConstraints> rhs{};   ///< b_j

  void clear() noexcept { count = 0; }
  /// Appends g ᵀv ≥ b; false (and nothing added) when full.
  bool add(const Vec3& g, double b) noexcept {
    if (count >= MaxConstraints) return false;
    normal[static_cast<std::size_t>(count)] = g;
    rhs[static_cast<std::size_t>(count)] = b;
    ++count;
    return true;
  }
};

/// The solution and its KKT certificate: v − u = Σ_j multiplier_j g_j + box_multiplier with
/// multiplier_j ≥ 0 (zero unless row j is active) and box_multiplier_i > 0 only at v_i = −T,
/// < 0 only at v_i = +T. For an infeasible problem the certificate is that of the relaxed problem
/// (rows b_j − δ*·‖g_j‖).
template <int MaxConstraints = 32>
struct CbfQpSolution {
  Vec3 v = Vec3::Zero();
  QpStatus status = QpStatus::optimal;
  double violation = 0.0;  ///< δ* (0 when feasible)
  int iterations = 0;      ///< working-set changes (adds + drops) of the final solve
  int active_count = 0;    ///< CBF rows in the final working set
  std::array<double, MaxConstraints> multiplier{};  ///< entries [0, count) are set
  Vec3 box_multiplier = Vec3::Zero();
};

template <int MaxConstraints = 32>
class ActiveSetQp3 {
 public:
  using Problem = CbfQpProblem<MaxConstraints>;
  using Solution = CbfQpSolution<MaxConstraints>;
  static constexpr int max_constraints = MaxConstraints;

  /// Solves `problem` into `out`. Never throws, never writes NaN: non-finite data or a bad bound
  /// gives QpStatus::invalid_input with v = 0.
  QpStatus solve(const Problem& problem, Solution& out) noexcept {
    out.iterations = 0;
    out.active_count = 0;
    out.violation = 0.0;
    out.box_multiplier = Vec3::Zero();
    const int count = problem.count;
    if (!(count >= 0 && count <= MaxConstraints) || !finite(problem.u) || !std::isfinite(problem.bound) ||
        !(problem.bound > 0.0)) {
      return invalid(out, count);
    }
    std::fill_n(out.multiplier.begin(), count, 0.0);
    bound_ = problem.bound;
    m_ = 0;
    double unfixable = 0.0;
    for (int j = 0; j < count; ++j) {
      const Vec3& g = problem.normal[static_cast<std::size_t>(j)];
      const double b = problem.rhs[static_cast<std::size_t>(j)];
      if (!finite(g) || !std::isfinite(b)) return invalid(out, count);
      const double nn = g.x() * g.x() + g.y() * g.y() + g.z() * g.z();
      if (!(nn > 1e-24)) {
        if (b > 0.0) unfixable = std::max(unfixable, b);
        continue;
      }
      // Unit normals (the distance-form barrier) skip the division: within 1e-14 the unit-Gram
      // formulas below stay exact to far better than the 1e-9 we promise.
      const double inv = std::abs(nn - 1.0) <= 1e-14 ? 1.0 : 1.0 / std::sqrt(nn);
      const std::size_t k = static_cast<std::size_t>(m_);
      gx_[k] = g.x() * inv;
      gy_[k] = g.y() * inv;
      gz_[k] = g.z() * inv;
      b_[k] = b * inv;
      inv_norm_[k] = inv;
      row_[k] = j;
      ++m_;
    }

    Working w;
    Run r = run(problem.u, 0.0, w);
    if (r != Run::optimal) {
      // Least violation: bisection on the uniform relaxation δ. At δ_hi = the worst violation of
      // clip(u) the clipped nominal is feasible, so the relaxed problem is solvable there.
      const Vec3 c = problem.u.cwiseMax(-bound_).cwiseMin(bound_);
      double hi = 0.0;
      for (int j = 0; j < m_; ++j) hi = std::max(hi, b_[idx(j)] - (gx_[idx(j)] * c.x() + gy_[idx(j)] * c.y() + gz_[idx(j)] * c.z()));
      double lo = 0.0;
      hi = hi * (1.0 + 1e-12) + 1e-15;
      r = run(problem.u, hi, w);
      for (int grow = 0; r != Run::optimal && grow < 8; ++grow) {
        hi = hi * 2.0 + 1e-12;
        r = run(problem.u, hi, w);
      }
      if (r != Run::optimal) {  // cannot happen with finite data; keep the promise of no NaN
        out.v = c;
        out.status = QpStatus::infeasible;
        out.violation = std::max(hi, unfixable);
        return out.status;
      }
      Working trial;
      for (int it = 0; it < 200 && hi - lo > 1e-13 * std::max(1.0, hi); ++it) {
        const double mid = 0.5 * (lo + hi);
        if (run(problem.u, mid, trial) == Run::optimal) {
          hi = mid;
          w = trial;
        } else {
          lo = mid;
        }
      }
      out.violation = hi;
    }
    out.violation = std::max(out.violation, unfixable);
    out.status = out.violation > 0.0 ? QpStatus::infeasible : QpStatus::optimal;
    out.v = w.v;
    out.iterations = w.iters;
    for (int i = 0; i < w.k; ++i) {
      const int code = w.code[i];
      if (code >= 0) {
        out.multiplier[static_cast<std::size_t>(row_[idx(code)])] = w.lambda[i] * inv_norm_[idx(code)];
        ++out.active_count;
      } else {
        const int axis = (-1 - code) / 2;
        out.box_multiplier[axis] = ((-1 - code) % 2 == 0) ? w.lambda[i] : -w.lambda[i];
      }
    }
    return out.status;
  }

 private:
  static constexpr double kFeasTol = 1e-12;  // a row counts as violated below −kFeasTol
  static constexpr double kDepTol = 1e-10;   // ‖z‖² below this: a_p depends on the working set
  static constexpr double kDualTol = 1e-12;  // r_i above this blocks the dual step
  static constexpr double kInf = std::numeric_limits<double>::infinity();

  enum class Run { optimal, infeasible, stalled };

  // Working set: codes ≥ 0 are normalised CBF rows, −1 − (2·axis + side) are box rows
  // (side 0: v_axis ≥ −T, normal +e_axis; side 1: −v_axis ≥ −T, normal −e_axis).
  struct Working {
    Vec3 v = Vec3::Zero();
    int k = 0;
    int iters = 0;
    int code[3] = {0, 0, 0};
    Vec3 n[3] = {Vec3::Zero(), Vec3::Zero(), Vec3::Zero()};
    double lambda[3] = {0.0, 0.0, 0.0};
  };

  static bool finite(const Vec3& v) { return std::isfinite(v.x()) && std::isfinite(v.y()) && std::isfinite(v.z()); }
  static std::size_t idx(int j) { return static_cast<std::size_t>(j); }

  static QpStatus invalid(Solution& out, int count) {
    out.v = Vec3::Zero();
    out.status = QpStatus::invalid_input;
    if (count > 0 && count <= MaxConstraints) std::fill_n(out.multiplier.begin(), count, 0.0);
    return out.status;
  }

  Vec3 normal_of(int code) const {
    if (code >= 0) return Vec3(gx_[idx(code)], gy_[idx(code)], gz_[idx(code)]);
    const int c = -1 - code;
    Vec3 e = Vec3::Zero();
    e[c / 2] = (c % 2 == 0) ? 1.0 : -1.0;
    return e;
  }

  // One Goldfarb–Idnani solve with every CBF rhs lowered by delta. H = I, so the primal step
  // direction for a violated row a is z = (I − N (NᵀN)⁻¹ Nᵀ) a and the dual one r = (NᵀN)⁻¹ Nᵀ a.
  Run run(const Vec3& u, double delta, Working& w) const noexcept {
    w.v = u;
    w.k = 0;
    w.iters = 0;
    const int cap = 4 * (m_ + 6) + 16;
    const double t = bound_;
    for (;;) {
      // Most violated row (the scan is the whole cost when u is already safe).
      double worst = -kFeasTol;
      int p = 1 << 30;
      const double v0 = w.v.x(), v1 = w.v.y(), v2 = w.v.z();
      for (int j = 0; j < m_; ++j) {
        const double s = gx_[idx(j)] * v0 + gy_[idx(j)] * v1 + gz_[idx(j)] * v2 - (b_[idx(j)] - delta);
        if (s < worst) {
          worst = s;
          p = j;
        }
      }
      for (int a = 0; a < 3; ++a) {
        const double lo = w.v[a] + t;
        if (lo < worst) {
          worst = lo;
          p = -1 - 2 * a;
        }
        const double hi = t - w.v[a];
        if (hi < worst) {
          worst = hi;
          p = -2 - 2 * a;
        }
      }
      if (p == (1 << 30)) return Run::optimal;

      const Vec3 a = normal_of(p);
      double s = worst;   // slack of row p, < 0
      double lam_p = 0.0;
      for (;;) {
        if (++w.iters > cap) return Run::stalled;
        Vec3 z;
        double r[3] = {0.0, 0.0, 0.0};
        switch (w.k) {
          case 0: z = a; break;
          case 1:
            r[0] = w.n[0].dot(a);
            z = a - r[0] * w.n[0];
            break;
          case 2: {
            const double c = w.n[0].dot(w.n[1]);
            const double d0 = w.n[0].dot(a), d1 = w.n[1].dot(a);
            const double det = 1.0 - c * c;
            r[0] = (d0 - c * d1) / det;
            r[1] = (d1 - c * d0) / det;
            const Vec3 cr = w.n[0].cross(w.n[1]);
            z = (cr.dot(a) / cr.squaredNorm()) * cr;
            break;
          }
          default: {
            const Vec3 c12 = w.n[1].cross(w.n[2]);
            const Vec3 c20 = w.n[2].cross(w.n[0]);
            const Vec3 c01 = w.n[0].cross(w.n[1]);
            const double det = w.n[0].dot(c12);
            r[0] = a.dot(c12) / det;
            r[1] = a.dot(c20) / det;
            r[2] = a.dot(c01) / det;
            z = Vec3::Zero();
            break;
          }
        }
        const double zz = z.dot(a);
        double t2 = kInf;
        int drop = -1;
        for (int i = 0; i < w.k; ++i) {
          if (r[i] > kDualTol) {
            const double q = w.lambda[i] / r[i];
            if (q < t2) {
              t2 = q;
              drop = i;
            }
          }
        }
        const bool primal = zz > kDepTol;
        const double t1 = primal ? -s / zz : kInf;
        if (!primal && drop < 0) return Run::infeasible;
        const double step = std::min(t1, t2);
        if (primal) {
          w.v += step * z;
          s += step * zz;
        }
        for (int i = 0; i < w.k; ++i) w.lambda[i] = std::max(0.0, w.lambda[i] - step * r[i]);
        lam_p += step;
        if (primal && t1 <= t2) {
          w.code[w.k] = p;
          w.n[w.k] = a;
          w.lambda[w.k] = lam_p;
          ++w.k;
          break;
        }
        // Partial step: the blocking row leaves the working set; retry row p.
        --w.k;
        w.code[drop] = w.code[w.k];
        w.n[drop] = w.n[w.k];
        w.lambda[drop] = w.lambda[w.k];
      }
    }
  }

  double gx_[MaxConstraints];
  double gy_[MaxConstraints];
  double gz_[MaxConstraints];
  double b_[MaxConstraints];
  double inv_norm_[MaxConstraints];
  int row_[MaxConstraints];
  int m_ = 0;
  double bound_ = 1.0;
};

}  // namespace failbank::shield

#pragma once
// The exact CBF projection in any dimension: DenseActiveSetQp<N> solves DenseCbfQpProblem<N>
// (shield/cbf_qp_problem.hpp),
//
//   min_v ½‖v − u‖²   s.t.   g_jᵀ v ≥ b_j  (j < count),   −T_i ≤ v_i ≤ T_i  (i < dim),
//
// (T_i = T, or per variable: DenseCbfQpProblem::set_bounds, e.g. joint-velocity limits)
// by the dual active-set method of Goldfarb & Idnani (1983) with H = I, the method of
// ActiveSetQp3 without its R³ closed forms: the working set (at most dim linearly independent
// rows) is kept as a QR factorisation W = Q R (classical Gram–Schmidt with one re-orthogonalisation,
// refactored from scratch after a drop: dim ≤ MaxDim is small), so the primal step z = (I − QQᵀ)a
// and the dual step r = R⁻¹Qᵀa cost O(dim·k). All storage is fixed-capacity (N = Eigen::Dynamic
// takes its dimension from the problem, up to MaxDim): a solve allocates nothing.
//
// Same guarantees as ActiveSetQp3 (whose documentation has the details):
// - rows are normalised to unit normals (‖g‖ taken scaled by its largest entry, and a row with
//   ‖g‖ > 1e300 is divided by that entry first, so any finite row is fine); a row with ‖g‖ ≤ zero_row_norm cannot be acted on: it is dropped if
//   b ≤ 0, otherwise the status is infeasible with violation ≥ b;
// - tolerances are relative: the problem is solved in units of s = 2^⌈log2 max(T_i, ‖u‖∞)⌉ (an exact
//   power-of-two scaling), where rows count as violated below −1e-12·max(1, δ) and dependent below
//   ‖z‖ ≤ 1e-12; results are mapped back exactly;
// - infeasible sets: QpStatus::infeasible with the least-violation point — δ* = the smallest δ ≥ 0
//   for which {|v_i| ≤ T, ĝ_jᵀv ≥ b̂_j − δ} is non-empty, v = the projection of u on that set —
//   found inside the solve from the Farkas certificates (elastic mode), with a bisection fallback;
// - NaN/Inf anywhere, a bad bound or a wrong-size row: QpStatus::invalid_input with v = 0. No NaN
//   is ever written.
//
// ActiveSetQp<N, M> picks ActiveSetQp3 for N = 3 (the paper's translation QP: same results bit
// for bit and the same speed as before, since it is the same code) and DenseActiveSetQp otherwise.
#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <type_traits>

#include <Eigen/Core>

#include "failbank/core/status.hpp"
#include "failbank/shield/active_set_qp.hpp"
#include "failbank/shield/cbf_qp_problem.hpp"

namespace failbank::shield {

template <int N, int MaxConstraints = 32, int MaxDim = N>
class DenseActiveSetQp {
 public:
  using Problem = DenseCbfQpProblem<N, MaxConstraints, MaxDim>;
  using Solution = DenseCbfQpSolution<N, MaxConstraints, MaxDim>;
  using Vector = QpVector<N, MaxDim>;
  static constexpr int max_constraints = MaxConstraints;
  static constexpr int dim_at_compile_time = N;
  static constexpr int max_dim = MaxDim;

  /// Rows with ‖g‖ at or below this cannot be acted on (ActiveSetQp3 uses the same 1e-12).
  double zero_row_norm = 1e-12;

  /// Solves `problem` into `out`. Never throws, never writes NaN.
  QpStatus solve(const Problem& problem, Solution& out) noexcept {
    out.iterations = 0;
    out.active_count = 0;
    out.violation = 0.0;
    const int count = problem.count;
    const int n = problem.dim();
    if (!(n >= 1 && n <= MaxDim)) return invalid(out, 0, count);
    out.box_multiplier.setZero(n);
    if (!(count >= 0 && count <= MaxConstraints) || !problem.u.allFinite() || !problem.bounds_valid())
      return invalid(out, n, count);
    for (int j = 0; j < count; ++j) {
      const Vector& g = problem.normal[idx(j)];
      if (g.size() != n || !g.allFinite() || !std::isfinite(problem.rhs[idx(j)])) return invalid(out, n, count);
    }
    n_ = n;
    m_ = count;
    // Exact power-of-two scale: max(T, ‖u‖∞) maps into [0.5, 1).
    int e = 0;
    (void)std::frexp(std::max(problem.max_bound(), problem.u.cwiseAbs().maxCoeff()), &e);
    scale_ = std::ldexp(1.0, e);
    const double inv_scale = std::ldexp(1.0, -e);
    if (problem.per_variable_bound)
      bounds_ = problem.bounds * inv_scale;
    else
      bounds_.setConstant(n, problem.bound * inv_scale);
    u_ = problem.u * inv_scale;

    g_.resize(m_, n_);
    b_.resize(m_);
    double unfixable = 0.0;
    for (int j = 0; j < m_; ++j) {
      const Vector& g = problem.normal[idx(j)];
      const double big = g.cwiseAbs().maxCoeff();
      const double hn = big > 0.0 ? (g / big).norm() : 0.0;
      const double nrm = big * hn;
      norm_big_[idx(j)] = big;
      norm_unit_[idx(j)] = hn;
      if (!(nrm > zero_row_norm)) {
        if (problem.rhs[idx(j)] > 0.0) unfixable = std::max(unfixable, problem.rhs[idx(j)]);
        g_.row(j).setZero();
        b_[j] = -kInf;  // never binds
        continue;
      }
      if (nrm <= kMaxNorm) {
        g_.row(j) = (g / nrm).transpose();
        b_[j] = (problem.rhs[idx(j)] / nrm) * inv_scale;
      } else {  // ‖g‖ near or beyond the largest double (big·hn may be +∞): through g/big
        g_.row(j) = ((g / big) / hn).transpose();
        b_[j] = ((problem.rhs[idx(j)] / big) / hn) * inv_scale;
      }
    }
    for (int j = 0; j < count; ++j) out.multiplier[idx(j)] = 0.0;

    Working w;
    double delta = 0.0;
    Run r = run(delta, w, true);
    if (r == Run::optimal) {
      out.violation = delta;
    } else {
      least_violation(r, w, out.violation);
    }
    out.violation = std::max(out.violation * scale_, unfixable);
    out.status = out.violation > 0.0 ? QpStatus::infeasible : QpStatus::optimal;
    out.v = w.v * scale_;
    out.iterations = w.iters;
    for (int i = 0; i < w.k; ++i) {
      const int code = w.code[idx(i)];
      const double lam = w.lambda[idx(i)] * scale_;
      if (code >= 0) {
        const double nrm = norm_big_[idx(code)] * norm_unit_[idx(code)];
        out.multiplier[idx(code)] = nrm <= kMaxNorm ? lam / nrm : (lam / norm_big_[idx(code)]) / norm_unit_[idx(code)];
        ++out.active_count;
      } else {
        const int c = -1 - code;
        out.box_multiplier[c / 2] = (c % 2 == 0) ? lam : -lam;
      }
    }
    if (!out.v.allFinite() || !std::isfinite(out.violation)) return invalid(out, n, count);  // never NaN
    return out.status;
  }

 private:
  static constexpr double kFeasTol = 1e-12;  // scaled units (max(T, ‖u‖∞) ~ 1)
  static constexpr double kDepTol = 1e-24;   // ‖z‖² of a unit row: dependent on the working set
  static constexpr double kDualTol = 1e-12;
  static constexpr double kMaxNorm = 1e300;  // ‖g‖ above this: normalised through g/big (no overflow)
  static constexpr double kInf = std::numeric_limits<double>::infinity();

  using Square = Eigen::Matrix<double, N, N, Eigen::ColMajor, MaxDim, MaxDim>;
  using Rows = Eigen::Matrix<double, Eigen::Dynamic, N, Eigen::ColMajor, MaxConstraints, MaxDim>;
  using RowRhs = Eigen::Matrix<double, Eigen::Dynamic, 1, Eigen::ColMajor, MaxConstraints, 1>;

  enum class Run { optimal, infeasible, stalled };

  // Working set: codes ≥ 0 are CBF rows, −1 − (2·axis + side) box rows (side 0: v_axis ≥ −T,
  // normal +e_axis; side 1: −v_axis ≥ −T, normal −e_axis). Columns [0, k) of w/q/r are used.
  struct Working {
    Vector v;
    int k = 0;
    int iters = 0;
    std::array<int, MaxDim> code{};
    std::array<double, MaxDim> lambda{};
    Square w;  // working normals (columns)
    Square q;  // orthonormal basis of their span
    Square r;  // upper triangular, w = q r
    double cert_delta = 0.0;  // on Run::infeasible: the Farkas certificate's lower bound on δ*
  };

  static std::size_t idx(int j) { return static_cast<std::size_t>(j); }

  static QpStatus invalid(Solution& out, int n, int count) {
    if (n >= 1 && n <= MaxDim) {
      out.v.setZero(n);
      out.box_multiplier.setZero(n);
    } else {
      out.v.setZero();
      out.box_multiplier.setZero();
    }
    out.status = QpStatus::invalid_input;
    out.violation = 0.0;
    out.active_count = 0;
    if (count > 0 && count <= MaxConstraints) std::fill_n(out.multiplier.begin(), count, 0.0);
    return out.status;
  }

  double rhs_of(int code) const { return code >= 0 ? b_[code] : -bounds_[(-1 - code) / 2]; }
  bool is_cbf(int code) const { return code >= 0; }

  void normal_of(int code, Vector& a) const {
    if (code >= 0) {
      a = g_.row(code).transpose();
      return;
    }
    const int c = -1 - code;
    a.setZero(n_);
    a[c / 2] = (c % 2 == 0) ? 1.0 : -1.0;
  }

  void init(Working& w) const {
    w.v = u_;
    w.k = 0;
    w.iters = 0;
    w.w.resize(n_, n_);
    w.q.resize(n_, n_);
    w.r.resize(n_, n_);
  }

  // z = (I − QQᵀ)a and h = Qᵀa over the first k columns (two Gram–Schmidt passes).
  void orthogonalise(const Working& w, const Vector& a, Vector& z, Vector& h) const {
    z = a;
    h.setZero(n_);
    for (int pass = 0; pass < 2; ++pass) {
      for (int i = 0; i < w.k; ++i) {
        const double c = w.q.col(i).dot(z);
        h[i] += c;
        z -= c * w.q.col(i);
      }
    }
  }

  // x = R⁻¹ h over the first k entries (back substitution).
  void solve_r(const Working& w, const Vector& h, Vector& x) const {
    x.setZero(n_);
    for (int i = w.k - 1; i >= 0; --i) {
      double s = h[i];
      for (int j = i + 1; j < w.k; ++j) s -= w.r(i, j) * x[j];
      x[i] = s / w.r(i, i);
    }
  }

  // y = R⁻ᵀ d (forward substitution).
  void solve_rt(const Working& w, const Vector& d, Vector& y) const {
    y.setZero(n_);
    for (int i = 0; i < w.k; ++i) {
      double s = d[i];
      for (int j = 0; j < i; ++j) s -= w.r(j, i) * y[j];
      y[i] = s / w.r(i, i);
    }
  }

  void push(Working& w, int code, const Vector& a, const Vector& z, const Vector& h, double lambda) const {
    const int k = w.k;
    const double zn = z.norm();
    w.w.col(k) = a;
    w.q.col(k) = z / zn;
    for (int i = 0; i < k; ++i) w.r(i, k) = h[i];
    for (int i = k; i < n_; ++i) w.r(i, k) = 0.0;
    w.r(k, k) = zn;
    w.code[idx(k)] = code;
    w.lambda[idx(k)] = lambda;
    ++w.k;
  }

  // Drops working row i (the others keep their order) and refactors.
  void remove(Working& w, int i) const {
    for (int j = i; j + 1 < w.k; ++j) {
      w.w.col(j) = w.w.col(j + 1);
      w.code[idx(j)] = w.code[idx(j + 1)];
      w.lambda[idx(j)] = w.lambda[idx(j + 1)];
    }
    --w.k;
    const int k = w.k;
    w.k = 0;
    Vector a, z, h;
    for (int j = 0; j < k; ++j) {
      a = w.w.col(j);
      orthogonalise(w, a, z, h);
      push(w, w.code[idx(j)], a, z, h, w.lambda[idx(j)]);
    }
  }

  // The working set's equality problem at delta: v = u + W λ with WᵀW λ = c(δ) − Wᵀu.
  void solve_working(double delta, const Working& w, Vector& v, Vector& lam) const {
    Vector d, y;
    d.setZero(n_);
    for (int i = 0; i < w.k; ++i) {
      const int code = w.code[idx(i)];
      d[i] = rhs_of(code) - (is_cbf(code) ? delta : 0.0) - w.w.col(i).dot(u_);
    }
    solve_rt(w, d, y);
    solve_r(w, y, lam);
    v = u_;
    for (int i = 0; i < w.k; ++i) v += lam[i] * w.w.col(i);
  }

  // After δ grows: re-solve the working set and drop rows whose λ turns negative, most negative first.
  void reseat(double delta, Working& w) const {
    for (;;) {
      Vector v, lam;
      solve_working(delta, w, v, lam);
      int worst = -1;
      for (int i = 0; i < w.k; ++i)
        if (lam[i] < 0.0 && (worst < 0 || lam[i] < lam[worst])) worst = i;
      if (worst < 0) {
        w.v = v;
        for (int i = 0; i < w.k; ++i) w.lambda[idx(i)] = lam[i];
        return;
      }
      remove(w, worst);
    }
  }

  // Fallback for the least violation (as ActiveSetQp3): certificate restarts, then bisection
  // from the clipped nominal.
  void least_violation(Run r, Working& w, double& delta_out) const {
    double delta = 0.0;
    for (int it = 0; it < 24 && r != Run::optimal; ++it) {
      double next = r == Run::infeasible ? w.cert_delta : kInf;
      if (!(next > delta * (1.0 + 1e-13) + 1e-15)) next = delta * (1.0 + 1e-12) + 1e-14;
      if (!(next < kInf)) break;
      delta = next;
      r = run(delta, w, false);
    }
    if (r != Run::optimal) {
      const Vector c = u_.cwiseMax(-bounds_).cwiseMin(bounds_);
      double hi = 0.0;
      for (int j = 0; j < m_; ++j) hi = std::max(hi, b_[j] - g_.row(j).dot(c.transpose()));
      double lo = delta;
      hi = std::max(hi, lo) * (1.0 + 1e-12) + 1e-14;
      Working trial;
      if (run(hi, trial, false) != Run::optimal) {  // cannot happen with finite data
        init(w);
        w.v = c;
        delta_out = hi;
        return;
      }
      w = trial;
      for (int it = 0; it < 200 && hi - lo > 1e-13 * std::max(1.0, hi); ++it) {
        double mid = 0.5 * (lo + hi);
        if (run(mid, trial, false) == Run::optimal) {
          hi = mid;
          w = trial;
        } else {
          lo = mid;
        }
      }
      delta = hi;
    }
    delta_out = delta;
  }

  // One Goldfarb–Idnani solve with every CBF rhs lowered by delta; elastic: raise delta to each
  // Farkas certificate's bound and go on (ends optimal at the smallest feasible δ).
  Run run(double& delta, Working& w, bool elastic) const {
    init(w);
    int raises = 0;
    const int cap = 6 * (m_ + 2 * n_) + 32;
    Vector a, z, h, r;
    for (;;) {
      // Most violated row: CBF slacks ĝ_jᵀv − b̂_j + δ, then the box.
      double worst = -kFeasTol * std::max(1.0, delta);
      int p = 1 << 30;
      if (m_ > 0) {
        int j = 0;
        const double s = (g_ * w.v - b_).minCoeff(&j) + delta;
        if (s < worst) {
          worst = s;
          p = j;
        }
      }
      for (int i = 0; i < n_; ++i) {
        const double lo = w.v[i] + bounds_[i];
        if (lo < worst) {
          worst = lo;
          p = -1 - 2 * i;
        }
        const double hi = bounds_[i] - w.v[i];
        if (hi < worst) {
          worst = hi;
          p = -2 - 2 * i;
        }
      }
      if (p == (1 << 30)) return Run::optimal;
      normal_of(p, a);
      double s = p >= 0 ? g_.row(p).dot(w.v.transpose()) - b_[p] + delta : worst;
      double lam_p = 0.0;
      for (;;) {
        if (++w.iters > cap) return Run::stalled;
        orthogonalise(w, a, z, h);
        solve_r(w, h, r);
        const double zz = w.k < n_ ? z.squaredNorm() : 0.0;
        double t2 = kInf;
        int drop = -1;
        for (int i = 0; i < w.k; ++i) {
          if (r[i] > kDualTol) {
            const double qv = w.lambda[idx(i)] / r[i];
            if (qv < t2) {
              t2 = qv;
              drop = i;
            }
          }
        }
        const bool primal = zz > kDepTol;
        const double t1 = primal ? -s / zz : kInf;
        if (!primal && drop < 0) {
          // Farkas: a_p = Σ r_i n_i with r_i ≤ 0, so δ* ≥ (c_p + Σ y_i c_i) / ([p CBF] + Σ_CBF y_i), y = −r.
          double num = rhs_of(p), den = is_cbf(p) ? 1.0 : 0.0;
          for (int i = 0; i < w.k; ++i) {
            const double y = std::max(0.0, -r[i]);
            num += y * rhs_of(w.code[idx(i)]);
            den += is_cbf(w.code[idx(i)]) ? y : 0.0;
          }
          w.cert_delta = den > 0.0 ? num / den : kInf;
          if (!elastic || !(w.cert_delta < kInf) || ++raises > 24) return Run::infeasible;
          double next = w.cert_delta;
          if (!(next > delta * (1.0 + 1e-13) + 1e-15)) next = delta * (1.0 + 1e-12) + 1e-14;
          delta = next;
          reseat(delta, w);
          break;  // rescan at the new δ
        }
        const double step = std::min(t1, t2);
        if (primal) {
          w.v += step * z;
          s += step * zz;
        }
        for (int i = 0; i < w.k; ++i) w.lambda[idx(i)] = std::max(0.0, w.lambda[idx(i)] - step * r[i]);
        lam_p += step;
        if (primal && t1 <= t2) {
          push(w, p, a, z, h, lam_p);
          break;
        }
        remove(w, drop);  // partial step: the blocking row leaves; retry row p
      }
    }
  }

  Rows g_;    // unit rows ĝ_j (zero for unusable rows)
  RowRhs b_;  // b̂_j / s (−∞ for unusable rows)
  std::array<double, MaxConstraints> norm_big_{};   // ‖g_j‖ = norm_big_ · norm_unit_ (largest entry, ‖g/big‖)
  std::array<double, MaxConstraints> norm_unit_{};
  Vector u_ = detail::qp_zero<Vector>();
  int n_ = 0;
  int m_ = 0;
  Vector bounds_ = detail::qp_zero<Vector>();  // T_i / s
  double scale_ = 1.0;
};

/// A run-time dimension up to MaxDim.
template <int MaxConstraints = 32, int MaxDim = 16>
using DynamicActiveSetQp = DenseActiveSetQp<Eigen::Dynamic, MaxConstraints, MaxDim>;

/// The exact CBF-QP solver for N variables: ActiveSetQp3 for N = 3, DenseActiveSetQp otherwise.
template <int N, int MaxConstraints = 32>
using ActiveSetQp = std::conditional_t<N == 3, ActiveSetQp3<MaxConstraints>, DenseActiveSetQp<N, MaxConstraints>>;

}  // namespace failbank::shield

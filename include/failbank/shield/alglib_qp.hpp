#pragma once
// An outside solver behind the QpSolver concept (target failbank::alglib, Debian libalglib-dev):
// AlglibQp<N> solves the same DenseCbfQpProblem<N> as DenseActiveSetQp<N> with ALGLIB's QP
// (minqp, BLEIC active-set algorithm) and, for infeasible sets, ALGLIB's dual simplex LP (minlp,
// DSS). It is also the worked example of putting any solver behind failbank::QpSolver:
//
//   1. take the library's Problem/Solution types (or your own: the concept only asks for
//      `QpStatus solve(const Problem&, Solution&)`; shield::CbfQpSolver adds the fields the
//      projections read: v, violation, active_count, iterations);
//   2. refuse NaN/Inf/bad bounds with QpStatus::invalid_input and v = 0, and let no exception out;
//   3. never trust the backend's return code for feasibility: measure the returned point against
//      every row yourself, and only then say optimal;
//   4. on an infeasible set, return the least-violation point with QpStatus::infeasible.
//
// Step 4 here: the LP  min δ  s.t.  ĝ_jᵀv + δ ≥ b̂_j, |v_i| ≤ T, δ ≥ 0  (unit rows, so δ* is in the
// distance units of DenseActiveSetQp), then the QP on the set relaxed by δ*. Rows are normalised
// and the problem scaled by a power of two first, as in the exact solver; per-variable bounds
// (DenseCbfQpProblem::set_bounds) go to ALGLIB as its box. The ALGLIB states (minqpstate,
// minlpstate) and their arrays are kept between solves and rebuilt only when the dimension
// changes; ALGLIB itself still allocates inside every optimize call, and it is far slower than the
// exact solver (benchmarks/shield/dense_qp_results.txt). Multipliers: BLEIC reports none, so they
// are recovered from its point by a non-negative least-squares fit on the active set (see
// multipliers()); active_count counts rows with slack ≤ active_tol.
//
// NLopt's SLSQP (libnlopt-dev) was tried first and dropped: on these QPs its inner least-squares
// solver stopped at feasible but non-optimal points with a success code (|Δv| up to 2 in 7-D).
#include <algorithm>
#include <array>
#include <cmath>
#include <exception>
#include <limits>
#include <vector>

#include <optimization.h>  // ALGLIB

#include <Eigen/Core>
#include <Eigen/QR>

#include "failbank/core/status.hpp"
#include "failbank/shield/cbf_qp_problem.hpp"

namespace failbank::shield {

template <int N, int MaxConstraints = 32, int MaxDim = N>
class AlglibQp {
 public:
  using Problem = DenseCbfQpProblem<N, MaxConstraints, MaxDim>;
  using Solution = DenseCbfQpSolution<N, MaxConstraints, MaxDim>;
  using Vector = QpVector<N, MaxDim>;
  static constexpr int max_constraints = MaxConstraints;

  double feasibility_tol = 1e-9;  ///< a returned point is feasible when every row holds to this (scaled units)
  double active_tol = 1e-7;       ///< slack at or below this: the row (or bound) is taken as active
  double epsx = 1e-13;            ///< BLEIC's step tolerance

  QpStatus solve(const Problem& problem, Solution& out) noexcept {
    out.iterations = 0;
    out.active_count = 0;
    out.violation = 0.0;
    const int n = problem.dim();
    const int m = problem.count;
    bool ok = n >= 1 && n <= MaxDim && m >= 0 && m <= MaxConstraints && problem.u.allFinite() && problem.bounds_valid();
    for (int j = 0; ok && j < m; ++j)
      ok = problem.normal[ix(j)].size() == n && problem.normal[ix(j)].allFinite() && std::isfinite(problem.rhs[ix(j)]);
    if (!ok) return invalid(out, n, m);
    try {
      return solve_checked(problem, out);
    } catch (...) {  // alglib::ap_error, std::bad_alloc: a status, never an exception
      qp_n_ = lp_n_ = -1;  // rebuild the ALGLIB states next time
      return invalid(out, n, m);
    }
  }

 private:
  using Rows = Eigen::Matrix<double, MaxConstraints, MaxDim>;
  using Fit = Eigen::Matrix<double, N, Eigen::Dynamic, Eigen::ColMajor, MaxDim, MaxConstraints + MaxDim>;
  using FitSol = Eigen::Matrix<double, Eigen::Dynamic, 1, Eigen::ColMajor, MaxConstraints + MaxDim, 1>;

  static std::size_t ix(int i) { return static_cast<std::size_t>(i); }

  static QpStatus invalid(Solution& out, int n, int m) {
    if (n >= 1 && n <= MaxDim) {
      out.v.setZero(n);
      out.box_multiplier.setZero(n);
    }
    if (m > 0 && m <= MaxConstraints) std::fill_n(out.multiplier.begin(), m, 0.0);
    out.status = QpStatus::invalid_input;
    out.violation = 0.0;
    out.active_count = 0;
    return out.status;
  }

  // The ALGLIB states and arrays are sized once per dimension and reused (ALGLIB still allocates
  // inside minqpoptimize/minlpoptimize; what can be kept, is).
  void prepare(int n) {
    if (n == qp_n_) return;
    alglib::minqpcreate(n, qp_);
    alglib::real_2d_array a;
    a.setlength(n, n);
    for (int i = 0; i < n; ++i)
      for (int k = 0; k < n; ++k) a[i][k] = i == k ? 1.0 : 0.0;
    alglib::minqpsetquadraticterm(qp_, a, true);
    alglib::real_1d_array scale;
    scale.setlength(n);
    for (int i = 0; i < n; ++i) scale[i] = 1.0;
    alglib::minqpsetscale(qp_, scale);
    alglib::minqpsetalgobleic(qp_, 0.0, 0.0, epsx, 0);
    lin_.setlength(n);
    lo_.setlength(n);
    hi_.setlength(n);
    c_.setlength(MaxConstraints, n + 1);
    ct_.setlength(MaxConstraints);
    for (int j = 0; j < MaxConstraints; ++j) ct_[j] = 1;  // ≥
    qp_n_ = n;
    epsx_set_ = epsx;
  }

  QpStatus solve_checked(const Problem& problem, Solution& out) {
    const int n = problem.dim();
    const int m = problem.count;
    for (int j = 0; j < m; ++j) out.multiplier[ix(j)] = 0.0;
    out.box_multiplier.setZero(n);
    int e = 0;
    (void)std::frexp(std::max(problem.max_bound(), problem.u.cwiseAbs().maxCoeff()), &e);
    const double s = std::ldexp(1.0, e), inv_s = std::ldexp(1.0, -e);
    n_ = n;
    rows_ = 0;
    double unfixable = 0.0;
    for (int j = 0; j < m; ++j) {
      const Vector& g = problem.normal[ix(j)];
      const double big = g.cwiseAbs().maxCoeff();
      const double hn = big > 0.0 ? (g / big).norm() : 0.0;
      if (!(big * hn > 1e-12)) {  // ActiveSetQp3's zero-row rule
        if (problem.rhs[ix(j)] > 0.0) unfixable = std::max(unfixable, problem.rhs[ix(j)]);
        continue;
      }
      for (int i = 0; i < n; ++i) g_(rows_, i) = (g[i] / big) / hn;
      b_[ix(rows_)] = ((problem.rhs[ix(j)] / big) / hn) * inv_s;
      row_of_[ix(rows_)] = j;
      norm_big_[ix(rows_)] = big;
      norm_unit_[ix(rows_)] = hn;
      ++rows_;
    }
    t_.resize(n);
    u_.resize(n);
    for (int i = 0; i < n; ++i) {
      t_[i] = problem.bound_of(i) * inv_s;
      u_[i] = problem.u[i] * inv_s;
    }
    if (epsx != epsx_set_) qp_n_ = -1;  // the option changed: a fresh state
    prepare(n);

    Vector v;
    double delta = 0.0;
    bool solved = project(0.0, v, out.iterations);
    if (!solved) {
      delta = least_violation(out.iterations);
      const double relax = delta * (1.0 + 1e-12) + 1e-14;
      solved = project(relax, v, out.iterations);
      if (!solved) delta = std::max(delta, worst_violation(v, 0.0));  // what the point really needs
    }
    out.v = v * s;
    out.violation = std::max(delta * s, unfixable);
    multipliers(v, delta, s, out);
    out.status = out.violation > 0.0 ? QpStatus::infeasible : QpStatus::optimal;
    if (!out.v.allFinite() || !std::isfinite(out.violation)) return invalid(out, n, m);
    return out.status;
  }

  double slack(int j, const Vector& v) const { return g_.row(j).head(n_).dot(v) - b_[ix(j)]; }
  double worst_violation(const Vector& v, double delta) const {
    double w = 0.0;
    for (int j = 0; j < rows_; ++j) w = std::max(w, -(slack(j, v) + delta));
    return w;
  }

  // BLEIC reports no Lagrange multipliers (ALGLIB: "LagBC/LagLC not filled by QP-BLEIC"), so they
  // are recovered from its point: with the rows of slack ≤ active_tol (of the relaxed problem, for
  // an infeasible one) and the coordinates within active_tol of a bound, the stationarity
  // v − u = Σ λ_j ĝ_j + Σ μ_i (±e_i) is solved for λ, μ ≥ 0 by non-negative least squares
  // (Lawson–Hanson, allocation-free). For a non-degenerate active set this is the unique KKT
  // certificate, to the accuracy of ALGLIB's point; a degenerate one (the single point of an
  // infeasible set relaxed by δ*, say) gets one valid certificate, not necessarily the exact
  // solver's. Mapped back to the caller's rows: multiplier_j = s·λ̂_j/‖g_j‖.
  void multipliers(const Vector& v, double delta, double s, Solution& out) {
    const int n = n_;
    std::array<int, MaxConstraints + MaxDim> col{};  // ≥ 0: usable row; −1 − i: lower bound i; −1 − n − i: upper
    int k = 0, rows_active = 0;
    for (int j = 0; j < rows_; ++j)
      if (slack(j, v) + delta <= active_tol) col[ix(k++)] = j;
    rows_active = k;
    for (int i = 0; i < n; ++i) {
      if (v[i] <= -t_[i] + active_tol) col[ix(k++)] = -1 - i;
      else if (v[i] >= t_[i] - active_tol) col[ix(k++)] = -1 - n - i;
    }
    out.active_count = rows_active;
    if (k == 0) return;
    Fit a(n, k);
    for (int c = 0; c < k; ++c) {
      const int code = col[ix(c)];
      if (code >= 0) {
        a.col(c) = g_.row(code).head(n).transpose();
      } else {
        a.col(c).setZero();
        const int i = -1 - code;
        if (i < n) a(i, c) = 1.0;            // v_i ≥ −T_i
        else a(i - n, c) = -1.0;             // −v_i ≥ −T_i
      }
    }
    const Vector d = v - u_;
    FitSol x;
    nnls(a, d, x);
    for (int c = 0; c < k; ++c) {
      const int code = col[ix(c)];
      if (!(x[c] > 0.0)) continue;
      if (code >= 0) {
        const double big = norm_big_[ix(code)], hn = norm_unit_[ix(code)];
        out.multiplier[ix(row_of_[ix(code)])] = big * hn <= 1e300 ? x[c] * s / (big * hn) : ((x[c] * s) / big) / hn;
      } else {
        const int i = -1 - code;
        // DenseCbfQpSolution's convention: > 0 at v_i = −T_i, < 0 at +T_i
        if (i < n) out.box_multiplier[i] = x[c] * s;
        else out.box_multiplier[i - n] = -x[c] * s;
      }
    }
  }

  // Lawson–Hanson: x = argmin ‖A x − r‖ s.t. x ≥ 0 (A: n × k, k ≤ MaxConstraints + MaxDim).
  static void nnls(const Fit& a, const Vector& r, FitSol& x) {
    const int k = static_cast<int>(a.cols());
    x.setZero(k);
    std::array<bool, MaxConstraints + MaxDim> in{};
    FitSol z;
    Fit sub;
    Vector res;
    for (int outer = 0; outer < 3 * k + 3; ++outer) {
      res = r - a * x;
      const FitSol w = a.transpose() * res;
      int t = -1;
      for (int c = 0; c < k; ++c)
        if (!in[ix(c)] && w[c] > 1e-14 && (t < 0 || w[c] > w[t])) t = c;
      if (t < 0) return;
      in[ix(t)] = true;
      for (int inner = 0; inner < 3 * k + 3; ++inner) {
        // least squares on the passive set
        std::array<int, MaxConstraints + MaxDim> pc{};
        int np = 0;
        for (int c = 0; c < k; ++c)
          if (in[ix(c)]) pc[ix(np++)] = c;
        sub.resize(a.rows(), np);
        for (int q = 0; q < np; ++q) sub.col(q) = a.col(pc[ix(q)]);
        const FitSol zp = sub.colPivHouseholderQr().solve(r);
        z.setZero(k);
        for (int q = 0; q < np; ++q) z[pc[ix(q)]] = zp[q];
        bool positive = true;
        for (int q = 0; q < np; ++q) positive = positive && z[pc[ix(q)]] > 0.0;
        if (positive) {
          x = z;
          break;
        }
        double alpha = 1.0;
        for (int q = 0; q < np; ++q) {
          const int c = pc[ix(q)];
          if (z[c] <= 0.0) alpha = std::min(alpha, x[c] / (x[c] - z[c]));
        }
        x += alpha * (z - x);
        for (int q = 0; q < np; ++q) {
          const int c = pc[ix(q)];
          if (x[c] <= 1e-15) {
            x[c] = 0.0;
            in[ix(c)] = false;
          }
        }
      }
    }
  }

  // min ½‖v − u‖² s.t. ĝ_jᵀv ≥ b̂_j − delta, |v_i| ≤ t_i. True when ALGLIB reports success and the
  // point meets every relaxed row to feasibility_tol; v is the point either way (clipped, finite).
  bool project(double delta, Vector& v, int& iterations) {
    const int n = n_;
    for (int i = 0; i < n; ++i) {
      lin_[i] = -u_[i];
      lo_[i] = -t_[i];
      hi_[i] = t_[i];
    }
    alglib::minqpsetlinearterm(qp_, lin_);
    alglib::minqpsetbc(qp_, lo_, hi_);
    for (int j = 0; j < rows_; ++j) {
      for (int i = 0; i < n; ++i) c_[j][i] = g_(j, i);
      c_[j][n] = b_[ix(j)] - delta;
    }
    alglib::minqpsetlc(qp_, c_, ct_, rows_);  // rows_ = 0 drops the previous call's rows
    alglib::minqpoptimize(qp_);
    alglib::minqpresults(qp_, x_, qrep_);
    iterations += static_cast<int>(qrep_.inneriterationscount + qrep_.outeriterationscount);
    v.setZero(n);
    for (int i = 0; i < n; ++i) v[i] = std::isfinite(x_[i]) ? std::clamp(x_[i], -t_[i], t_[i]) : 0.0;
    return qrep_.terminationtype > 0 && worst_violation(v, delta) <= feasibility_tol;
  }

  // δ* = min δ s.t. ĝ_jᵀv + δ ≥ b̂_j, |v_i| ≤ t_i, δ ≥ 0 (ALGLIB's dual simplex). Never below what
  // its own v needs, never above the clipped nominal's worst violation (which is feasible).
  double least_violation(int& iterations) {
    const int n = n_;
    const Vector clip = u_.cwiseMax(-t_).cwiseMin(t_);
    const double upper = worst_violation(clip, 0.0);
    if (rows_ == 0) return 0.0;
    if (lp_n_ != n) {
      alglib::minlpcreate(n + 1, lp_);
      alglib::minlpsetalgodss(lp_, 0.0);
      lcost_.setlength(n + 1);
      llo_.setlength(n + 1);
      lhi_.setlength(n + 1);
      lc_.setlength(MaxConstraints, n + 2);
      lct_.setlength(MaxConstraints);
      for (int j = 0; j < MaxConstraints; ++j) lct_[j] = 1;
      for (int i = 0; i < n; ++i) lcost_[i] = 0.0;
      lcost_[n] = 1.0;
      alglib::minlpsetcost(lp_, lcost_);
      lp_n_ = n;
    }
    for (int i = 0; i < n; ++i) {
      llo_[i] = -t_[i];
      lhi_[i] = t_[i];
    }
    llo_[n] = 0.0;
    lhi_[n] = alglib::fp_posinf;
    alglib::minlpsetbc(lp_, llo_, lhi_);
    for (int j = 0; j < rows_; ++j) {
      for (int i = 0; i < n; ++i) lc_[j][i] = g_(j, i);
      lc_[j][n] = 1.0;
      lc_[j][n + 1] = b_[ix(j)];
    }
    alglib::minlpsetlc(lp_, lc_, lct_, rows_);
    alglib::minlpoptimize(lp_);
    alglib::minlpresults(lp_, lx_, lrep_);
    iterations += static_cast<int>(lrep_.iterationscount);
    if (lrep_.terminationtype <= 0) return upper;
    Vector v = clip;
    for (int i = 0; i < n; ++i) v[i] = std::clamp(lx_[i], -t_[i], t_[i]);
    const double needed = worst_violation(v, 0.0);
    return std::min(std::max(lx_[n], needed), upper);
  }

  int n_ = 0;
  int rows_ = 0;
  Rows g_;  // unit rows ĝ (rows_ × n_)
  std::array<double, MaxConstraints> b_{};
  std::array<int, MaxConstraints> row_of_{};  // caller's row index of each usable row
  std::array<double, MaxConstraints> norm_big_{}, norm_unit_{};
  Vector u_ = detail::qp_zero<Vector>();
  Vector t_ = detail::qp_zero<Vector>();
  // Reused between solves (rebuilt when the dimension or epsx changes).
  int qp_n_ = -1, lp_n_ = -1;
  double epsx_set_ = 0.0;
  alglib::minqpstate qp_;
  alglib::minqpreport qrep_;
  alglib::minlpstate lp_;
  alglib::minlpreport lrep_;
  alglib::real_1d_array lin_, lo_, hi_, x_, lcost_, llo_, lhi_, lx_;
  alglib::real_2d_array c_, lc_;
  alglib::integer_1d_array ct_, lct_;
};

}  // namespace failbank::shield

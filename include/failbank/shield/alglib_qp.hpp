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
  using Fit = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor, MaxDim, MaxConstraints>;
  using FitRhs = Eigen::Matrix<double, Eigen::Dynamic, 1, Eigen::ColMajor, MaxDim, 1>;
  using FitSol = Eigen::Matrix<double, Eigen::Dynamic, 1, Eigen::ColMajor, MaxConstraints, 1>;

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
  // are recovered from its point: on the rows with slack ≤ active_tol (of the relaxed problem) and
  // the free coordinates (|v_i| < T_i − active_tol), v − u = Σ λ_j ĝ_j is solved for λ ≥ 0 by
  // least squares (rows whose λ comes out negative are dropped and the fit repeated); the bound
  // multipliers are the residual on the coordinates at a bound. For a non-degenerate active set
  // (independent active rows) this is the unique KKT certificate to the accuracy of ALGLIB's point;
  // a degenerate set gets one valid choice. Filled for optimal and infeasible (relaxed) problems.
  void multipliers(const Vector& v, double delta, double s, Solution& out) {
    const int n = n_;
    std::array<int, MaxConstraints> act{};
    int k = 0;
    for (int j = 0; j < rows_; ++j)
      if (slack(j, v) + delta <= active_tol) act[ix(k++)] = j;
    out.active_count = k;
    std::array<bool, MaxDim> at_free{};
    int nf = 0;
    for (int i = 0; i < n; ++i) {
      at_free[ix(i)] = std::abs(v[i]) < t_[i] - active_tol;
      nf += at_free[ix(i)] ? 1 : 0;
    }
    const Vector d = v - u_;
    FitSol lam;
    lam.setZero(k);
    for (int pass = 0; pass <= k && k > 0 && nf > 0; ++pass) {
      Fit a(nf, k);
      FitRhs r(nf);
      int f = 0;
      for (int i = 0; i < n; ++i) {
        if (!at_free[ix(i)]) continue;
        for (int c = 0; c < k; ++c) a(f, c) = act[ix(c)] >= 0 ? g_(act[ix(c)], i) : 0.0;
        r[f] = d[i];
        ++f;
      }
      lam = a.colPivHouseholderQr().solve(r);
      int worst = -1;
      for (int c = 0; c < k; ++c)
        if (act[ix(c)] >= 0 && lam[c] < 0.0 && (worst < 0 || lam[c] < lam[worst])) worst = c;
      if (worst < 0) break;
      act[ix(worst)] = -1;  // λ < 0: not part of the certificate; fit again without it
      lam[worst] = 0.0;
    }
    Vector stat = d;
    for (int c = 0; c < k; ++c) {
      if (act[ix(c)] < 0 || !(lam[c] > 0.0)) continue;
      const int j = act[ix(c)];
      stat -= lam[c] * g_.row(j).head(n).transpose();
      const double big = norm_big_[ix(j)], hn = norm_unit_[ix(j)];
      // multiplier of the caller's row g_j: s·λ̂/‖g_j‖ (ĝ = g/‖g‖ and v, u in units of s)
      out.multiplier[ix(row_of_[ix(j)])] = big * hn <= 1e300 ? lam[c] * s / (big * hn) : ((lam[c] * s) / big) / hn;
    }
    for (int i = 0; i < n; ++i) {
      if (at_free[ix(i)]) continue;
      // v_i at −T_i: multiplier ≥ 0; at +T_i: ≤ 0 (DenseCbfQpSolution's sign convention)
      const double mu = stat[i];
      out.box_multiplier[i] = (v[i] < 0.0 ? std::max(0.0, mu) : std::min(0.0, mu)) * s;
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

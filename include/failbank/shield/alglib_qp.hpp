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
// and the problem scaled by a power of two first, as in the exact solver. ALGLIB allocates inside
// every call and is far slower than the exact solver (benchmarks/shield/dense_qp_results.txt);
// multipliers are not reported (left 0); active_count counts rows with slack ≤ active_tol.
//
// NLopt's SLSQP (libnlopt-dev) was tried first and dropped: on these QPs its inner least-squares
// solver stopped at feasible but non-optimal points with a success code (|Δv| up to 2 in 7-D).
#include <algorithm>
#include <cmath>
#include <exception>
#include <limits>
#include <vector>

#include <optimization.h>  // ALGLIB

#include <Eigen/Core>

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
  double active_tol = 1e-7;       ///< slack at or below this: the row is reported active
  double epsx = 1e-13;            ///< BLEIC's step tolerance

  QpStatus solve(const Problem& problem, Solution& out) noexcept {
    out.iterations = 0;
    out.active_count = 0;
    out.violation = 0.0;
    const int n = problem.dim();
    const int m = problem.count;
    bool ok = n >= 1 && n <= MaxDim && m >= 0 && m <= MaxConstraints && problem.u.allFinite() &&
              std::isfinite(problem.bound) && problem.bound > 0.0;
    for (int j = 0; ok && j < m; ++j)
      ok = problem.normal[ix(j)].size() == n && problem.normal[ix(j)].allFinite() && std::isfinite(problem.rhs[ix(j)]);
    if (!ok) return invalid(out, n);
    try {
      return solve_checked(problem, out);
    } catch (...) {  // alglib::ap_error, std::bad_alloc: a status, never an exception
      return invalid(out, n);
    }
  }

 private:
  static std::size_t ix(int i) { return static_cast<std::size_t>(i); }

  static QpStatus invalid(Solution& out, int n) {
    if (n >= 1 && n <= MaxDim) {
      out.v.setZero(n);
      out.box_multiplier.setZero(n);
    }
    out.status = QpStatus::invalid_input;
    return out.status;
  }

  QpStatus solve_checked(const Problem& problem, Solution& out) {
    const int n = problem.dim();
    const int m = problem.count;
    for (int j = 0; j < m; ++j) out.multiplier[ix(j)] = 0.0;
    out.box_multiplier.setZero(n);
    int e = 0;
    (void)std::frexp(std::max(problem.bound, problem.u.cwiseAbs().maxCoeff()), &e);
    const double s = std::ldexp(1.0, e), inv_s = std::ldexp(1.0, -e);
    n_ = n;
    g_.clear();
    b_.clear();
    double unfixable = 0.0;
    for (int j = 0; j < m; ++j) {
      const Vector& g = problem.normal[ix(j)];
      const double big = g.cwiseAbs().maxCoeff();
      const double nrm = big > 0.0 ? big * (g / big).norm() : 0.0;
      if (!(nrm > 1e-12)) {  // ActiveSetQp3's zero-row rule
        if (problem.rhs[ix(j)] > 0.0) unfixable = std::max(unfixable, problem.rhs[ix(j)]);
        continue;
      }
      for (int i = 0; i < n; ++i) g_.push_back(g[i] / nrm);
      b_.push_back(problem.rhs[ix(j)] / nrm * inv_s);
    }
    const double t = problem.bound * inv_s;
    u_.assign(ix(n), 0.0);
    for (int i = 0; i < n; ++i) u_[ix(i)] = problem.u[i] * inv_s;

    std::vector<double> v;
    double delta = 0.0;
    bool solved = project(t, 0.0, v, out.iterations);
    if (!solved) {
      delta = least_violation(t, out.iterations);
      const double relax = delta * (1.0 + 1e-12) + 1e-14;
      solved = project(t, relax, v, out.iterations);
      if (!solved) delta = std::max(delta, worst_violation(v, 0.0));  // what the point really needs
    }
    out.v.setZero(n);
    for (int i = 0; i < n; ++i) out.v[i] = v[ix(i)] * s;
    out.violation = std::max(delta * s, unfixable);
    for (std::size_t j = 0; j < b_.size(); ++j)
      if (slack(j, v) + delta <= active_tol) ++out.active_count;
    out.status = out.violation > 0.0 ? QpStatus::infeasible : QpStatus::optimal;
    if (!out.v.allFinite() || !std::isfinite(out.violation)) return invalid(out, n);
    return out.status;
  }

  double slack(std::size_t j, const std::vector<double>& v) const {
    double a = -b_[j];
    for (int i = 0; i < n_; ++i) a += g_[j * ix(n_) + ix(i)] * v[ix(i)];
    return a;
  }
  double worst_violation(const std::vector<double>& v, double delta) const {
    double w = 0.0;
    for (std::size_t j = 0; j < b_.size(); ++j) w = std::max(w, -(slack(j, v) + delta));
    return w;
  }

  // min ½‖v − u‖² s.t. ĝ_jᵀv ≥ b̂_j − delta, |v_i| ≤ t. True when ALGLIB reports success and the
  // point meets every relaxed row to feasibility_tol; v is the point either way (clipped, finite).
  bool project(double t, double delta, std::vector<double>& v, int& iterations) {
    const int n = n_;
    const auto rows = static_cast<alglib::ae_int_t>(b_.size());
    alglib::minqpstate state;
    alglib::minqpcreate(n, state);
    alglib::real_2d_array a;
    a.setlength(n, n);
    alglib::real_1d_array lin, lo, hi;
    lin.setlength(n);
    for (int i = 0; i < n; ++i) {
      for (int k = 0; k < n; ++k) a[i][k] = i == k ? 1.0 : 0.0;
      lin[i] = -u_[ix(i)];
    }
    alglib::minqpsetquadraticterm(state, a, true);
    alglib::minqpsetlinearterm(state, lin);
    alglib::minqpsetbcall(state, -t, t);
    if (rows > 0) {
      alglib::real_2d_array c;
      c.setlength(rows, n + 1);
      alglib::integer_1d_array ct;
      ct.setlength(rows);
      for (alglib::ae_int_t j = 0; j < rows; ++j) {
        for (int i = 0; i < n; ++i) c[j][i] = g_[static_cast<std::size_t>(j) * ix(n) + ix(i)];
        c[j][n] = b_[static_cast<std::size_t>(j)] - delta;
        ct[j] = 1;  // ≥
      }
      alglib::minqpsetlc(state, c, ct);
    }
    alglib::real_1d_array scale;
    scale.setlength(n);
    for (int i = 0; i < n; ++i) scale[i] = 1.0;
    alglib::minqpsetscale(state, scale);
    alglib::minqpsetalgobleic(state, 0.0, 0.0, epsx, 0);
    alglib::minqpoptimize(state);
    alglib::real_1d_array x;
    alglib::minqpreport rep;
    alglib::minqpresults(state, x, rep);
    iterations += static_cast<int>(rep.inneriterationscount + rep.outeriterationscount);
    v.assign(ix(n), 0.0);
    for (int i = 0; i < n; ++i) v[ix(i)] = std::isfinite(x[i]) ? std::clamp(x[i], -t, t) : 0.0;
    return rep.terminationtype > 0 && worst_violation(v, delta) <= feasibility_tol;
  }

  // δ* = min δ s.t. ĝ_jᵀv + δ ≥ b̂_j, |v_i| ≤ t, δ ≥ 0 (ALGLIB's dual simplex). Never below what
  // its own v needs, never above the clipped nominal's worst violation (which is feasible).
  double least_violation(double t, int& iterations) {
    const int n = n_;
    std::vector<double> clip(ix(n));
    for (int i = 0; i < n; ++i) clip[ix(i)] = std::clamp(u_[ix(i)], -t, t);
    const double upper = worst_violation(clip, 0.0);
    const auto rows = static_cast<alglib::ae_int_t>(b_.size());
    if (rows == 0) return 0.0;
    alglib::minlpstate state;
    alglib::minlpcreate(n + 1, state);
    alglib::real_1d_array cost, lo, hi;
    cost.setlength(n + 1);
    lo.setlength(n + 1);
    hi.setlength(n + 1);
    for (int i = 0; i < n; ++i) {
      cost[i] = 0.0;
      lo[i] = -t;
      hi[i] = t;
    }
    cost[n] = 1.0;
    lo[n] = 0.0;
    hi[n] = alglib::fp_posinf;
    alglib::minlpsetcost(state, cost);
    alglib::minlpsetbc(state, lo, hi);
    alglib::real_2d_array c;
    c.setlength(rows, n + 2);
    alglib::integer_1d_array ct;
    ct.setlength(rows);
    for (alglib::ae_int_t j = 0; j < rows; ++j) {
      for (int i = 0; i < n; ++i) c[j][i] = g_[static_cast<std::size_t>(j) * ix(n) + ix(i)];
      c[j][n] = 1.0;
      c[j][n + 1] = b_[static_cast<std::size_t>(j)];
      ct[j] = 1;
    }
    alglib::minlpsetlc(state, c, ct);
    alglib::minlpsetalgodss(state, 0.0);
    alglib::minlpoptimize(state);
    alglib::real_1d_array x;
    alglib::minlpreport rep;
    alglib::minlpresults(state, x, rep);
    iterations += static_cast<int>(rep.iterationscount);
    if (rep.terminationtype <= 0) return upper;
    std::vector<double> v(ix(n));
    for (int i = 0; i < n; ++i) v[ix(i)] = std::clamp(x[i], -t, t);
    const double needed = worst_violation(v, 0.0);
    return std::min(std::max(x[n], needed), upper);
  }

  int n_ = 0;
  std::vector<double> g_;  // rows × n, unit rows
  std::vector<double> b_;
  std::vector<double> u_;
};

}  // namespace failbank::shield

#pragma once
// A second QpSolver for the CBF QP of active_set_qp.hpp, written for obviousness instead of speed:
// it enumerates every candidate active set (0 to 3 linearly independent rows among the CBF rows
// and the 6 box rows), projects u onto each candidate's affine subspace, and keeps the closest
// projection that is feasible (the true projection is among the candidates, and every feasible
// candidate is a point of the set, so the closest feasible one is the optimum). An infeasible
// problem is relaxed exactly as ActiveSetQp3 documents, with δ* found by enumerating the vertices
// of the LP  min δ  s.t. ĝ_jᵀv + δ ≥ b̂_j, |v_i| ≤ T  in R⁴. Cost grows like m³ (m⁴ when
// infeasible): use it as a test oracle, or as the template for plugging in another solver.
#include <algorithm>
#include <array>
#include <cmath>
#include <limits>

#include <Eigen/LU>

#include "failbank/shield/active_set_qp.hpp"

namespace failbank::shield {

template <int MaxConstraints = 32>
class BruteForceQp3 {
 public:
  using Problem = CbfQpProblem<MaxConstraints>;
  using Solution = CbfQpSolution<MaxConstraints>;
  static constexpr int max_constraints = MaxConstraints;

  double feasibility_tol = 1e-10;  ///< a candidate is feasible if every row holds to this

  QpStatus solve(const Problem& p, Solution& out) const {
    out = Solution{};
    const int count = p.count;
    bool ok = count >= 0 && count <= MaxConstraints && p.u.allFinite() && p.bounds_valid();
    for (int j = 0; ok && j < count; ++j) ok = p.normal[ix(j)].allFinite() && std::isfinite(p.rhs[ix(j)]);
    if (!ok) {
      out.status = QpStatus::invalid_input;
      return out.status;
    }
    // Rows: normalised CBF rows first, then the box.
    Rows rows;
    double unfixable = 0.0;
    for (int j = 0; j < count; ++j) {
      const double nrm = p.normal[ix(j)].norm();
      if (!(nrm > 1e-12)) {
        if (p.rhs[ix(j)] > 0.0) unfixable = std::max(unfixable, p.rhs[ix(j)]);
        continue;
      }
      rows.add(p.normal[ix(j)] / nrm, p.rhs[ix(j)] / nrm, j, nrm, true);
    }
    for (int a = 0; a < 3; ++a) {
      rows.add(Vec3::Unit(a), -p.bound_of(a), -1 - 2 * a, 1.0, false);
      rows.add(-Vec3::Unit(a), -p.bound_of(a), -2 - 2 * a, 1.0, false);
    }
    double delta = 0.0;
    if (!project(p.u, rows, 0.0, out)) {
      delta = min_relaxation(rows);
      if (!project(p.u, rows, delta, out)) {
        out.status = QpStatus::infeasible;  // only through rounding; report the clipped nominal
        for (int a = 0; a < 3; ++a) out.v[a] = std::clamp(p.u[a], -p.bound_of(a), p.bound_of(a));
        out.violation = std::max(delta, unfixable);
        return out.status;
      }
    }
    out.violation = std::max(delta, unfixable);
    out.status = out.violation > 0.0 ? QpStatus::infeasible : QpStatus::optimal;
    return out.status;
  }

 private:
  static constexpr int kRows = MaxConstraints + 6;
  static std::size_t ix(int i) { return static_cast<std::size_t>(i); }

  struct Rows {
    std::array<Vec3, kRows> a{};
    std::array<double, kRows> c{};
    std::array<int, kRows> code{};
    std::array<double, kRows> norm{};
    std::array<bool, kRows> cbf{};
    int n = 0;
    void add(const Vec3& ai, double ci, int codei, double normi, bool is_cbf) {
      a[ix(n)] = ai;
      c[ix(n)] = ci;
      code[ix(n)] = codei;
      norm[ix(n)] = normi;
      cbf[ix(n)] = is_cbf;
      ++n;
    }
    double rhs(int i, double delta) const { return c[ix(i)] - (cbf[ix(i)] ? delta : 0.0); }
  };

  bool feasible(const Vec3& v, const Rows& rows, double delta) const {
    for (int i = 0; i < rows.n; ++i)
      if (rows.a[ix(i)].dot(v) < rows.rhs(i, delta) - feasibility_tol) return false;
    return true;
  }

  // Closest feasible candidate over all active sets of size ≤ 3; fills v and multipliers.
  bool project(const Vec3& u, const Rows& rows, double delta, Solution& out) const {
    double best = std::numeric_limits<double>::infinity();
    int set[3] = {-1, -1, -1};
    auto consider = [&](int k, const int* s) {
      Eigen::Matrix3d n = Eigen::Matrix3d::Zero();
      Vec3 rhs = Vec3::Zero();
      for (int i = 0; i < k; ++i) {
        n.col(i) = rows.a[ix(s[i])];
        rhs[i] = rows.rhs(s[i], delta) - rows.a[ix(s[i])].dot(u);
      }
      Vec3 lambda = Vec3::Zero();
      if (k > 0) {
        const Eigen::MatrixXd nk = n.leftCols(k);
        const Eigen::MatrixXd gram = nk.transpose() * nk;
        if (std::abs(gram.determinant()) < 1e-10) return;
        lambda.head(k) = gram.inverse() * rhs.head(k);
      }
      const Vec3 v = u + n * lambda;
      const double dist = (v - u).squaredNorm();
      if (dist < best && feasible(v, rows, delta)) {
        best = dist;
        out.v = v;
        out.active_count = 0;
        out.box_multiplier = Vec3::Zero();
        std::fill(out.multiplier.begin(), out.multiplier.end(), 0.0);
        for (int i = 0; i < k; ++i) {
          const int code = rows.code[ix(s[i])];
          if (rows.cbf[ix(s[i])]) {
            out.multiplier[ix(code)] = lambda[i] / rows.norm[ix(s[i])];
            ++out.active_count;
          } else {
            const int c = -1 - code;
            out.box_multiplier[c / 2] += (c % 2 == 0) ? lambda[i] : -lambda[i];
          }
        }
      }
    };
    consider(0, set);
    for (set[0] = 0; set[0] < rows.n; ++set[0]) {
      consider(1, set);
      for (set[1] = set[0] + 1; set[1] < rows.n; ++set[1]) {
        consider(2, set);
        for (set[2] = set[1] + 1; set[2] < rows.n; ++set[2]) consider(3, set);
      }
    }
    return best < std::numeric_limits<double>::infinity();
  }

  // δ* = min δ over (v, δ) with ĝ_jᵀv + δ ≥ b̂_j and the box: the best feasible LP vertex.
  double min_relaxation(const Rows& rows) const {
    double best = std::numeric_limits<double>::infinity();
    auto row4 = [&](int i) {
      Eigen::Vector4d r;
      r << rows.a[ix(i)], rows.cbf[ix(i)] ? 1.0 : 0.0;
      return r;
    };
    const int n = rows.n;
    for (int i0 = 0; i0 < n; ++i0)
      for (int i1 = i0 + 1; i1 < n; ++i1)
        for (int i2 = i1 + 1; i2 < n; ++i2)
          for (int i3 = i2 + 1; i3 < n; ++i3) {
            Eigen::Matrix4d m;
            m.row(0) = row4(i0);
            m.row(1) = row4(i1);
            m.row(2) = row4(i2);
            m.row(3) = row4(i3);
            if (std::abs(m.determinant()) < 1e-10) continue;
            const Eigen::Vector4d rhs(rows.c[ix(i0)], rows.c[ix(i1)], rows.c[ix(i2)], rows.c[ix(i3)]);
            const Eigen::Vector4d y = m.partialPivLu().solve(rhs);
            if (!(y[3] < best)) continue;
            bool ok = true;
            for (int i = 0; ok && i < n; ++i) ok = row4(i).dot(y) >= rows.c[ix(i)] - feasibility_tol;
            if (ok) best = y[3];
          }
    return std::max(0.0, best);
  }
};

}  // namespace failbank::shield

#pragma once
// Shared by the shield QP tests: the KKT conditions of a CbfQpProblem's (relaxed, if infeasible)
// solution, checked independently of the solver that produced it.
#include <algorithm>
#include <cmath>
#include <sstream>
#include <string>

#include "failbank/shield/active_set_qp.hpp"

namespace failbank::shield::qp_test {

// The KKT conditions of the (relaxed, if infeasible) problem at tolerance tol; "" when they hold.
// Any dimension (DenseCbfQpProblem<N>; CbfQpProblem is N = 3).
template <int N, int M, int D>
std::string kkt_failure(const DenseCbfQpProblem<N, M, D>& p, const DenseCbfQpSolution<N, M, D>& s, double tol) {
  std::ostringstream why;
  if (s.v.size() != p.u.size() || s.box_multiplier.size() != p.u.size()) return "solution has the wrong size";
  QpVector<N, D> stat = s.v - p.u - s.box_multiplier;
  for (int j = 0; j < p.count; ++j) {
    const QpVector<N, D>& g = p.normal[static_cast<std::size_t>(j)];
    const double lam = s.multiplier[static_cast<std::size_t>(j)];
    const double slack = g.dot(s.v) - (p.rhs[static_cast<std::size_t>(j)] - s.violation * g.norm());
    const double scale = std::max(1.0, g.norm());
    if (slack < -tol * scale) why << "primal row " << j << " slack " << slack << "; ";
    if (!(lam >= 0.0)) why << "dual row " << j << " lambda " << lam << "; ";
    // Complementarity as |λ_j·s_j| ≤ tol·max(1, λ_j): for λ ≤ 1 this is the plain product; a
    // near-degenerate vertex can carry λ ~ 1e6 whose slack cannot be below rounding (1e-16·cond).
    if (std::abs(lam * slack) > tol * scale * std::max(1.0, lam))
      why << "complementarity row " << j << " " << lam * slack << "; ";
    stat -= lam * g;
  }
  for (int i = 0; i < p.dim(); ++i) {
    const double t = p.bound_of(i);
    if (std::abs(s.v[i]) > t + tol) why << "box " << i << " v " << s.v[i] << "; ";
    const double mu = s.box_multiplier[i];
    // As for the rows: a degenerate vertex (the relaxed set at δ* of an infeasible problem) can
    // carry |μ| ~ 1e4 on a box row whose slack is rounding.
    const double mtol = tol * std::max(1.0, std::abs(mu));
    if (mu > 0.0 && std::abs(mu * (s.v[i] + t)) > mtol) why << "box complementarity lower " << i << "; ";
    if (mu < 0.0 && std::abs(mu * (t - s.v[i])) > mtol) why << "box complementarity upper " << i << "; ";
  }
  if (stat.cwiseAbs().maxCoeff() > tol) why << "stationarity residual " << stat.transpose() << "; ";
  if (!s.v.allFinite()) why << "non-finite v; ";
  return why.str();
}

}  // namespace failbank::shield::qp_test

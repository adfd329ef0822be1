#pragma once
// The paper's joint projection (App. E.1.1): ã[:3] = argmin_v ½‖v − u‖² s.t. ∇h_jᵀv ≥ −α h_j ∀j
// and |v_i| ≤ max_translation, solved exactly by a QpSolver (ActiveSetQp3 by default; plug in
// another solver that reads CbfQpProblem and fills CbfQpSolution: DenseActiveSetQp<3>, or an
// outside solver such as AlglibQp<3> from shield/alglib_qp.hpp). For N-dimensional actions
// (joint velocities, twists) see shield/jacobian_teacher.hpp.
// The solver and its problem/solution workspace live inside the object, so project() allocates
// nothing; keep one ExactProjection per thread.
#include <span>
#include <utility>

#include "failbank/core/concepts.hpp"
#include "failbank/core/error.hpp"
#include "failbank/shield/active_set_qp.hpp"
#include "failbank/shield/projection.hpp"

namespace failbank::shield {

/// A QpSolver whose problem/solution are the CBF QP types of active_set_qp.hpp.
template <class S>
concept CbfQpSolver = QpSolver<S> && requires(typename S::Problem& p, const typename S::Solution& s, const Vec3& g) {
  { S::max_constraints } -> std::convertible_to<int>;
  { p.add(g, 0.0) } -> std::same_as<bool>;
  p.clear();
  p.u = g;
  p.bound = 1.0;
  { s.v } -> std::convertible_to<Vec3>;
  { s.violation } -> std::convertible_to<double>;
  { s.active_count } -> std::convertible_to<int>;
  { s.iterations } -> std::convertible_to<int>;
};

template <CbfQpSolver Solver = ActiveSetQp3<>>
class ExactProjection {
 public:
  using solver_type = Solver;
  static constexpr int max_obstacles = Solver::max_constraints;

  ExactProjection() = default;
  explicit ExactProjection(Solver solver) : solver_(std::move(solver)) {}

  /// Throws dimension_error when there are more barriers than the solver's capacity; otherwise
  /// reports everything through the result (invalid_input for NaN/Inf, infeasible + violation).
  ProjectionResult project(const Vec3& u, std::span<const BarrierValue> values, const CbfConfig& cfg) {
    ProjectionResult out;
    if (values.size() > static_cast<std::size_t>(max_obstacles))
      throw dimension_error(ErrorSite{"", "", "obstacles"}, "more obstacles than the QP solver's capacity");
    problem_.clear();
    problem_.u = u;
    problem_.bound = cfg.max_translation;
    for (const BarrierValue& b : values) problem_.add(b.grad, -cfg.alpha * b.h);
    const QpStatus st = solver_.solve(problem_, solution_);
    if (st == QpStatus::invalid_input) {
      out.status = ProjectionStatus::invalid_input;
      return out;
    }
    out.translation = solution_.v;
    out.min_barrier = detail::min_barrier(values);
    out.active_constraints = solution_.active_count;
    out.violation = solution_.violation;
    out.iterations = solution_.iterations;
    out.status = st == QpStatus::infeasible ? ProjectionStatus::infeasible
                 : solution_.active_count > 0 ? ProjectionStatus::projected
                                              : ProjectionStatus::nominal_safe;
    return out;
  }

  const typename Solver::Solution& last_solution() const { return solution_; }
  Solver& solver() { return solver_; }

 private:
  Solver solver_{};
  typename Solver::Problem problem_{};
  typename Solver::Solution solution_{};
};

}  // namespace failbank::shield

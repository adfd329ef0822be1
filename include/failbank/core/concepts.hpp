#pragma once
// The four plug-in points of failbank, as C++20 concepts. Each requirement carries a comment on
// what it means; the bundled defaults (arena::Arena, policy::MlpFlowPolicy, shield::ActiveSetQp3,
// shield::CbfTeacher) satisfy them, and so can a user's own env, VLA policy or QP solver.
//
// Ownership: each section below belongs to the area that implements its default (shield/,
// policy/, envs/arena/); they refine it as the implementation lands.
#include <Eigen/Core>

#include <concepts>
#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <span>
#include <string>
#include <string_view>

#include "failbank/core/rng.hpp"
#include "failbank/core/status.hpp"
#include "failbank/core/types.hpp"

namespace failbank {

// ---- QpSolver (shield/) ---------------------------------------------------------------------
/// A small dense QP solver: min ½‖v − u‖²  s.t.  G v ≥ b  and  −T_i ≤ v_i ≤ T_i (shield's CBF QP;
/// one T for all i, or one per variable: DenseCbfQpProblem::set_bounds / bound_of(i)), in any
/// dimension.
/// - `S::Problem` / `S::Solution`: the solver's problem and result types. The shield's projections
///   and teachers use shield::DenseCbfQpProblem<N> / shield::DenseCbfQpSolution<N>
///   (shield/cbf_qp_problem.hpp; N = 3: CbfQpProblem, the paper's translation QP) and also need
///   `S::max_constraints` (concept shield::CbfQpSolver, shield/exact_projection.hpp).
/// - `solve(problem, solution)` fills the solution and returns a status; it never throws and never
///   writes NaN: an infeasible problem yields the least-violation point with QpStatus::infeasible,
///   non-finite data QpStatus::invalid_input with v = 0.
/// Writing an adapter to an outside solver (shield/alglib_qp.hpp is a complete one, ~250 lines):
///   1. `using Problem = shield::DenseCbfQpProblem<N, M>; using Solution = ...Solution<N, M>;
///      static constexpr int max_constraints = M;`
///   2. check u, every row and b for NaN/Inf and the bounds (problem.bounds_valid()): else
///      invalid_input, v = 0;
///   3. hand the backend ½vᵀv − uᵀv, the rows G v ≥ b and the box (bound_of(i)); catch its exceptions;
///   4. measure the returned point against every row yourself: only a point that meets them (to
///      your tolerance) is "optimal", whatever the backend's return code says;
///   5. otherwise find the least uniform relaxation δ* of the unit-normalised rows (an LP) and
///      project on the relaxed set: QpStatus::infeasible, violation = δ*.
///   Fill v, status, violation, active_count and iterations, and the multipliers (from the
///   backend, or recovered from its point as AlglibQp does).
///   Tolerances should be relative to the problem's scale (ActiveSetQp3: a power of two s with
///   max(T, ‖u‖∞) ∈ [s, 2s)), so that a problem scaled by 2^k gives 2^k times the answer.
/// Defaults: shield::ActiveSetQp<N> (exact, allocation-free: ActiveSetQp3 for N = 3,
/// DenseActiveSetQp<N> otherwise), shield::BruteForceQp3 (the R³ oracle); optional
/// shield::AlglibQp<N> (failbank::alglib).
template <class S>
concept QpSolver = requires(S& solver, const typename S::Problem& problem, typename S::Solution& out) {
  { solver.solve(problem, out) } -> std::same_as<QpStatus>;
};

// ---- Teacher (shield/) ----------------------------------------------------------------------
/// An observe-only teacher for actions of type A in any dimension (a 7-D arena action, a 6-D
/// twist, the joint velocities of an arm: shield::JacobianCbfTeacher<N> with
/// shield::JointSpaceContext<N> and A = Eigen::Matrix<double, N, 1>).
/// - `name()`: what the logs call it ("oracle_geometry" for the release's teacher).
/// - `reset(ctx)`: a new episode starts (clears per-episode state).
/// - `propose(ctx, nominal)`: the action the teacher would execute instead of `nominal`
///   (`.action`, convertible to A), whether that counts as a correction (`.triggered`, z_t) and the
///   size of the correction (`.norm`); it must not change the environment.
/// Optional extras (detected, not required): `candidates(ctx, nominal, proposal)`, `audit()`.
template <class T, class Context, class A>
concept TeacherFor = requires(T& teacher, const T& cteacher, const Context& ctx, const A& nominal) {
  { cteacher.name() } -> std::convertible_to<std::string_view>;
  { teacher.reset(ctx) };
  { teacher.propose(ctx, nominal) };
  { teacher.propose(ctx, nominal).action } -> std::convertible_to<A>;
  { teacher.propose(ctx, nominal).triggered } -> std::convertible_to<bool>;
  { teacher.propose(ctx, nominal).norm } -> std::convertible_to<double>;
};

/// The Stage-1 teacher of the collection loop: TeacherFor with the library's 7-D Action (default:
/// shield::CbfTeacher with shield::TeacherContext; `.norm` = ‖ã[:3] − u[:3]‖ there). Any context
/// type works: collect::StepHook takes the context its ContextFn builds (shield::TeacherContext,
/// shield::JointSpaceContext<7>, a user's own) and logs proposals that convert to
/// shield::TeacherProposal (JacobianCbfTeacher<7>'s do).
template <class T, class Context>
concept Teacher = TeacherFor<T, Context, Action>;

// ---- Env (envs/arena/) ------------------------------------------------------------------------
/// A simulator or robot the loop collects in.
/// - `reset(offset)`: go to initial state number `offset` (deterministic) and return the first
///   observation.
/// - `step(action)`: execute one normalised 7-D action; the result reports the step's cost,
///   whether the episode is done and whether it succeeded.
/// - `observation()`: the current policy observation.
/// Collection also needs a function from the env to the teacher's context (pre-step eef position,
/// named hazards: privileged geometry); it is passed to collect::StepHook, not required here, so
/// an env without privileged geometry can still be evaluated.
template <class E>
concept Env = requires(E& env, const E& cenv, int offset, const Action& action) {
  typename E::Observation;
  typename E::StepResult;
  { env.reset(offset) } -> std::convertible_to<typename E::Observation>;
  { env.step(action) } -> std::convertible_to<typename E::StepResult>;
  { cenv.observation() } -> std::convertible_to<typename E::Observation>;
  { env.step(action).cost } -> std::convertible_to<double>;
  { env.step(action).done } -> std::convertible_to<bool>;
  { env.step(action).success } -> std::convertible_to<bool>;
};

/// An Env whose observation flattens into the policy's feature vector: what collect:: stores as
/// the model input (`observation/state`) and what a low-dimensional flow policy conditions on.
/// arena::Arena is one (arena::Observation::features(), 39 entries).
template <class E>
concept FeatureEnv = Env<E> && requires(const typename E::Observation& obs) {
  { obs.features() } -> std::convertible_to<Eigen::VectorXd>;
};

// ---- NominalSource (collect/) ------------------------------------------------------------------
/// Where the nominal action chunk of a collection step comes from: a learned policy
/// (collect::FlowPolicySource wraps any failbank::Policy), a scripted expert
/// (arena::ExpertSource), a planner or a remote policy server.
/// - `chunk(obs, rng)`: an H × 7 ActionChunk for the env's observation; collection replans every
///   step and executes row 0. All randomness must come from `rng` (the caller's seeded Rng).
/// Optional (detected): `reset(rng)`, called at the start of every episode.
template <class S, class Observation>
concept NominalSource = requires(S& s, const Observation& obs, Rng& rng) {
  { s.chunk(obs, rng) } -> std::convertible_to<ActionChunk>;
};

// ---- Policy (policy/) -------------------------------------------------------------------------
/// A chunking flow-matching policy (default: policy::MlpFlowPolicy). Chunks are H × D row-major
/// PaddedChunk (D ≥ 7 padded model dims); a *batch* of chunks is a B × (H·D) PaddedChunk whose
/// row b is chunk b flattened time-major (the layout of update::FlowMatrix).
/// - `P::Observation`: what it conditions on.
/// - `horizon()`, `model_dim()`: H and D.
/// - `sample(obs, noise)`: the chunk obtained by integrating the flow from the given H × D noise
///   (the caller owns all randomness, so the same noise gives the same chunk).
/// - `velocity(obs_batch, x, tau, v)`: the velocity field v_θ(x_τ, τ, obs) for a batch (B
///   observation pointers, x B × (H·D), τ B-vector), keeping what `backward` needs.
/// - `backward(dv)`: add ∂L/∂θ for the trainable parameters to `gradient()`, given dv = ∂L/∂v
///   for the last `velocity` call. The per-(b,h) flow losses and their weighting live in update/,
///   so a policy only has to differentiate its own velocity field.
/// - `parameters()`, `gradient()`: the trainable parameters and their gradient as flat spans of
///   the same size (what the optimiser updates); `zero_gradient()` clears the gradient.
/// - `save(path)` / `load(path)`: weights on disk (safetensors for the bundled policy).
template <class P>
concept Policy = requires(P& policy, const P& cpolicy, const typename P::Observation& obs, const PaddedChunk& noise,
                          std::span<const typename P::Observation* const> batch, const PaddedChunk& x,
                          const Eigen::VectorXd& tau, PaddedChunk& v, const std::filesystem::path& path) {
  typename P::Observation;
  { cpolicy.horizon() } -> std::convertible_to<Eigen::Index>;
  { cpolicy.model_dim() } -> std::convertible_to<Eigen::Index>;
  { cpolicy.sample(obs, noise) } -> std::convertible_to<PaddedChunk>;
  { policy.velocity(batch, x, tau, v) };
  { policy.backward(x) };
  { policy.parameters().size() } -> std::convertible_to<std::size_t>;
  { policy.gradient().size() } -> std::convertible_to<std::size_t>;
  { policy.zero_gradient() };
  { cpolicy.save(path) };
  { policy.load(path) };
};

}  // namespace failbank

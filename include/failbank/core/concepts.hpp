#pragma once
// The four plug-in points of failbank, as C++20 concepts. Each requirement carries a comment on
// what it means; the bundled defaults (arena::Arena, policy::MlpFlowPolicy, shield::ActiveSetQp3,
// shield::CbfTeacher) satisfy them, and so can a user's own env, VLA policy or QP solver.
//
// Ownership: each section below belongs to the area that implements its default (shield/,
// policy/, envs/arena/); they refine it as the implementation lands.
#include <concepts>
#include <cstdint>
#include <string>
#include <string_view>

#include "failbank/core/rng.hpp"
#include "failbank/core/status.hpp"
#include "failbank/core/types.hpp"

namespace failbank {

// ---- QpSolver (shield/) ---------------------------------------------------------------------
/// A small dense QP solver: min ½‖v − u‖²_W  s.t.  G v ≥ b  and  lo ≤ v ≤ hi.
/// - `S::Problem` / `S::Solution`: the solver's problem and result types.
/// - `solve(problem, solution)` fills the solution and returns a status; it never throws and never
///   returns NaN (an infeasible problem yields the least-violation point with QpStatus::infeasible).
template <class S>
concept QpSolver = requires(S& solver, const typename S::Problem& problem, typename S::Solution& out) {
  { solver.solve(problem, out) } -> std::same_as<QpStatus>;
};

// ---- Teacher (shield/) ----------------------------------------------------------------------
/// The observe-only teacher of Stage 1.
/// - `reset(ctx)`: a new episode starts (clears per-episode state).
/// - `propose(ctx, nominal)`: the action the teacher would execute instead of `nominal` and
///   whether that counts as a correction (z_t); it must not change the environment.
template <class T, class Context>
concept Teacher = requires(T& teacher, const Context& ctx, const Action& nominal) {
  { teacher.reset(ctx) };
  { teacher.propose(ctx, nominal) };
  { teacher.propose(ctx, nominal).action } -> std::convertible_to<Action>;
  { teacher.propose(ctx, nominal).triggered } -> std::convertible_to<bool>;
};

// ---- Env (envs/arena/) ------------------------------------------------------------------------
/// A simulator or robot the loop collects in.
/// - `reset(offset)`: go to initial state number `offset` (deterministic) and return the first
///   observation.
/// - `step(action)`: execute one normalised 7-D action; the result reports the step's cost,
///   whether the episode is done and whether it succeeded.
/// - `observation()`: the current policy observation.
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

// ---- Policy (policy/) -------------------------------------------------------------------------
/// A chunking flow-matching policy.
/// - `P::Observation`: what it conditions on.
/// - `sample(obs, noise)`: the action chunk obtained by integrating the flow from the given
///   noise (the caller owns all randomness, so the same noise gives the same chunk).
template <class P>
concept Policy = requires(const P& policy, const typename P::Observation& obs, const PaddedChunk& noise) {
  typename P::Observation;
  { policy.sample(obs, noise) } -> std::convertible_to<PaddedChunk>;
};

}  // namespace failbank

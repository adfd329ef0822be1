#pragma once
// The per-step seam of Stage 1 (reference-implementation.md §8.2, the release's StepHook):
//
//   1. features of the pre-step observation (read-only)
//   2. nominal a_t = the policy chunk's first action (replan every step)
//   3. the teacher's context (pre-step eef, hazards) for evaluator step t
//   4. t ≤ previous t (or the very first call): a new episode, teacher.reset(ctx)
//   6. proposal ã_t = teacher.propose(ctx, a_t)
//   7. executed = a_t (observe-only, the default) | ã_t (shield in the loop) | ã_t on top of an
//      adapted policy's nominal (stacked: same execution as the shield, the nominal source differs)
//   8. env.step(executed)
//   9/10. the recorder is called strictly after the step, with everything above.
//
// Env-agnostic: the env enters through failbank::Env, a function that builds the teacher's
// context, and `features()` on its observation.
#include <concepts>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <type_traits>
#include <utility>
#include <vector>

#include <Eigen/Core>

#include "failbank/core/concepts.hpp"
#include "failbank/core/error.hpp"
#include "failbank/core/types.hpp"
#include "failbank/shield/candidates.hpp"
#include "failbank/shield/teacher_context.hpp"

namespace failbank::collect {

/// `--execute` of the release (§8.2 step 7), plus the stacked arm of the paper.
enum class ExecuteMode {
  nominal,  ///< observe-only (default): the env runs a_t; ã_t is only logged
  teacher,  ///< shield in the loop (the AEGIS-style baseline): the env runs ã_t
  stacked,  ///< the shield on top of an adapted policy: the env runs ã_t of the adapted nominal
};

inline constexpr std::string_view to_string(ExecuteMode m) {
  switch (m) {
    case ExecuteMode::nominal: return "nominal";
    case ExecuteMode::teacher: return "teacher";
    case ExecuteMode::stacked: return "stacked";
  }
  return "nominal";
}

inline ExecuteMode parse_execute_mode(std::string_view s) {
  if (s == "nominal" || s == "observe_only") return ExecuteMode::nominal;
  if (s == "teacher") return ExecuteMode::teacher;
  if (s == "stacked") return ExecuteMode::stacked;
  throw invalid_argument(ErrorSite{"", "", "execute"}, "unknown execute mode '" + std::string(s) +
                                                           "' (expected nominal, teacher or stacked)");
}

/// Everything one step produced, handed to the recorder after env.step (§8.2 steps 9-10).
/// `Context`: what the teacher saw (shield::TeacherContext for the paper's teacher,
/// shield::JointSpaceContext<7> for a joint-space one); the proposal is always logged as a
/// shield::TeacherProposal.
template <class Observation, class StepResult, class Context = shield::TeacherContext>
struct StepEvent {
  std::int64_t step_index = 0;        ///< evaluator t (starts at the settle offset, 10)
  std::int64_t infer_call_index = 0;  ///< 0-based row of this episode
  const Observation* pre_observation = nullptr;
  const Eigen::VectorXd* features = nullptr;  ///< pre-step policy features
  const ActionChunk* chunk = nullptr;          ///< the policy's full chunk; row 0 is the nominal
  Action nominal = Action::Zero();             ///< a_t
  Action executed = Action::Zero();            ///< what env.step received
  const Context* context = nullptr;
  const shield::TeacherProposal* proposal = nullptr;
  const std::vector<shield::Candidate>* candidates = nullptr;
  const StepResult* result = nullptr;
  bool observe_only = true;
};

/// A teacher that also evaluates the shadow candidates of §2.6 (optional, detected).
template <class T, class Context = shield::TeacherContext>
concept HasCandidates = requires(T& t, const Context& c, const Action& a, const shield::TeacherProposal& p) {
  { t.candidates(c, a, p) } -> std::convertible_to<std::vector<shield::Candidate>>;
};

/// The two default candidates for a teacher without candidates() (§2.6): nominal, late_margin.
inline std::vector<shield::Candidate> default_candidates(const Action& nominal, const shield::TeacherProposal& p) {
  shield::Candidate id;
  id.name = "nominal";
  id.translation = translation(nominal);
  id.full_action = nominal;
  id.status = "identity/no_qp";
  shield::Candidate formal;
  formal.name = "late_margin";
  formal.full_action = p.action;
  formal.translation = translation(p.action);
  formal.action_delta_norm = (p.action - nominal).norm();
  formal.reused_formal_result = true;
  if (p.projection) {
    formal.min_barrier = p.projection->min_barrier;
    formal.active_constraints = p.projection->active_constraints;
    formal.status = std::string(shield::to_string(p.projection->status));
  }
  return {id, formal};
}

struct StepHookOptions {
  ExecuteMode mode = ExecuteMode::nominal;
  std::string episode_label;
  bool evaluate_candidates = true;  ///< call the teacher's candidates() every step (§2.6)
};

/// The context type a ContextFn builds for env E.
template <class E, class ContextFn>
using ContextOf = std::remove_cvref_t<std::invoke_result_t<ContextFn&, const E&, std::int64_t, const std::string&>>;

/// The step hook. `ContextFn(const E&, std::int64_t t, const std::string& label)` builds the
/// teacher's pre-step context, of any type the teacher takes: shield::TeacherContext for the
/// paper's teacher, shield::JointSpaceContext<7> (robot points, capsules, Jacobians) for
/// shield::JacobianCbfTeacher<7>, or a user's own. The teacher must satisfy
/// failbank::Teacher<T, Context> (TeacherFor with the 7-D Action) and its proposal must convert to
/// shield::TeacherProposal (what the recorder logs).
template <class E, class T, class ContextFn>
  requires FeatureEnv<E> && Teacher<T, ContextOf<E, ContextFn>> &&
           std::convertible_to<decltype(std::declval<T&>().propose(std::declval<const ContextOf<E, ContextFn>&>(),
                                                                   std::declval<const Action&>())),
                               shield::TeacherProposal>
class StepHook {
 public:
  using Observation = typename E::Observation;
  using StepResult = typename E::StepResult;
  using Context = ContextOf<E, ContextFn>;
  using Event = StepEvent<Observation, StepResult, Context>;

  StepHook(T& teacher, ContextFn context_of, StepHookOptions options = {})
      : teacher_(teacher), context_of_(std::move(context_of)), options_(std::move(options)) {}

  const StepHookOptions& options() const { return options_; }
  void set_episode_label(std::string label) { options_.episode_label = std::move(label); }

  /// One post-settle control step at evaluator index t. `recorder(event)` runs after env.step.
  template <class Recorder>
  StepResult step(E& env, const Observation& obs, const ActionChunk& chunk, std::int64_t t, Recorder&& recorder) {
    if (chunk.rows() < 1) throw dimension_error(ErrorSite{"", options_.episode_label, "chunk"}, "empty action chunk");
    const Eigen::VectorXd features = obs.features();          // 1
    const Action nominal = chunk.row(0).transpose();          // 2
    const Context ctx = context_of_(std::as_const(env), t, options_.episode_label);  // 3
    if (!last_t_ || t <= *last_t_) {                           // 4
      teacher_.reset(ctx);
      row_ = 0;
    }
    last_t_ = t;
    const shield::TeacherProposal proposal = teacher_.propose(ctx, nominal);  // 6
    std::vector<shield::Candidate> candidates;
    if (options_.evaluate_candidates) {
      if constexpr (HasCandidates<T, Context>) candidates = teacher_.candidates(ctx, nominal, proposal);
      else candidates = default_candidates(nominal, proposal);
    }
    const Action executed = options_.mode == ExecuteMode::nominal ? nominal : Action(proposal.action);  // 7
    const StepResult result = env.step(executed);              // 8
    Event ev;                                                  // 9-10
    ev.step_index = t;
    ev.infer_call_index = row_++;
    ev.pre_observation = &obs;
    ev.features = &features;
    ev.chunk = &chunk;
    ev.nominal = nominal;
    ev.executed = executed;
    ev.context = &ctx;
    ev.proposal = &proposal;
    ev.candidates = &candidates;
    ev.result = &result;
    ev.observe_only = options_.mode == ExecuteMode::nominal;
    recorder(ev);
    return result;
  }

 private:
  T& teacher_;
  ContextFn context_of_;
  StepHookOptions options_;
  std::optional<std::int64_t> last_t_;
  std::int64_t row_ = 0;
};

}  // namespace failbank::collect

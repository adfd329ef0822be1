#pragma once
// The loop's collect, update and guard stages for any (Env, Policy, Teacher): what completes
// loop/store_stages.hpp (derive → admit → accumulate) into a whole self-evolution round (paper §4,
// Fig. 1) on a user's own env and policy, with no arena code.
//
//   CollectStage    Stage 1: π_{k−1} acts observe-only (or shield-in-loop), the teacher logs its
//                   proposals, and collect::record_episode writes one schema-v1 episode per
//                   initial state into ctx.stage_dir. The env's side of a record is the user's
//                   StepMapping (docs/record_fields.md).
//   GuardedUpdate   Stage 4: the bank's train fold → update::TrainingSet through
//                   loop::bank_training_set (w = η / λ_q, target = nominal chunk with chunk[0] = the
//                   teacher's target when triggered), held-out V from the validation fold (drawn in
//                   round 1 and kept for the run), a fresh LoRA from the BASE every round
//                   (update::update with the recipe, paper App. E.1); guard re-reads the saved
//                   candidate and re-checks it on V against the base (flow ratio ≤ 1.10, drift ≤
//                   0.05, App. E.7), so what is accepted is exactly the file the next round
//                   collects with.
//
// make_policy_stages(collect, update, store_options) gives a loop::Stages for loop::run_loop.
// The arena (envs/arena/loop/arena_stages.hpp) is one instance: its update and guard are this
// GuardedUpdate with the arena base's normaliser.
#include <cstdint>
#include <filesystem>
#include <memory>
#include <ostream>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/loop/store_stages.hpp"  // first: its include-order note
#include "failbank/bank/heldout.hpp"
#include "failbank/collect/recorder.hpp"
#include "failbank/collect/runner.hpp"
#include "failbank/collect/step_hook.hpp"
#include "failbank/core/error.hpp"
#include "failbank/loop/bank_training.hpp"
#include "failbank/loop/loop.hpp"
#include "failbank/update/update.hpp"

namespace failbank::loop {

/// The update stage's policy reference when no candidate was produced (rejected or no data).
inline constexpr const char* kNoCandidate = "none";

// ---- Stage 1 --------------------------------------------------------------------------------

struct CollectStageOptions {
  int offsets = 10;               ///< initial states 0 … n−1 every round (offset 0 is the held-out fold)
  int threads = 1;                ///< cells run in parallel (each cell builds its own env, source, teacher)
  std::uint64_t seed = 0;         ///< policy-noise seeds: a fresh block per round, the same on a resume
  collect::ExecuteMode execute = collect::ExecuteMode::nominal;  ///< observe-only (paper Stage 1) by default
  collect::EpisodeHeaderInfo header;  ///< task description, goal, suite; label and seed are set per cell
  collect::RecorderOptions recorder;  ///< run_label is set per round ("loop_r<k>")
  std::int64_t first_step_index = 0;  ///< evaluator index of the first counted step (the release's is 10)
  std::ostream* progress = nullptr;   ///< the runner's progress lines
};

/// Stage 1 for any FeatureEnv. The factories are called once per cell (so cells can run on
/// threads with no shared state):
///   make_env()            → the env (a failbank::FeatureEnv);
///   make_source(ref)      → a NominalSource for the policy reference ctx.policy ("base" or a
///                           candidate path the update stage wrote), e.g. collect::FlowPolicySource
///                           over GuardedUpdate::resolve(ref);
///   make_teacher()        → the observe-only teacher (failbank::Teacher);
///   context(env, t, label)→ the teacher's pre-step context (shield::TeacherContext);
///   mapping               → the env's side of every record (collect::StepMapping).
template <class MakeEnv, class MakeSource, class MakeTeacher, class ContextFn, class Mapping>
struct CollectStage {
  MakeEnv make_env;
  MakeSource make_source;
  MakeTeacher make_teacher;
  ContextFn context;
  Mapping mapping;
  CollectStageOptions options;

  /// The round's cells: offsets 0 … n−1, seeds base + offset with a fresh base per round.
  std::vector<collect::Cell> cells(int round) const {
    return collect::make_cells({0}, {0}, options.offsets, "collect_r" + std::to_string(round),
                               options.seed * 7919 + 100000ULL * static_cast<std::uint64_t>(round));
  }

  nlohmann::json operator()(const StageContext& ctx) const {
    if (options.offsets < 1) throw invalid_argument(ErrorSite{"", "", "offsets"}, "collect needs at least one offset");
    collect::RunnerOptions ro;
    ro.threads = options.threads;
    ro.progress = options.progress;
    ro.durable = options.recorder.durable;
    collect::Provenance prov;
    prov.execute_mode = std::string(collect::to_string(options.execute));
    prov.task_suite = options.header.task_suite;
    prov.policy_name = ctx.policy;
    const std::string run_label = "loop_r" + std::to_string(ctx.round);
    const auto summary = collect::run_cells(
        cells(ctx.round),
        [&](const collect::Cell& c, std::size_t) {
          auto env = make_env();
          auto source = make_source(ctx.policy);
          auto teacher = make_teacher();
          collect::StepHookOptions ho;
          ho.mode = options.execute;
          ho.episode_label = run_label + ":" + c.name();
          auto ctx_fn = context;
          collect::StepHook<std::remove_cvref_t<decltype(env)>, std::remove_cvref_t<decltype(teacher)>, ContextFn> hook(
              teacher, ctx_fn, ho);
          collect::EpisodeHeaderInfo info = options.header;
          info.label = ho.episode_label;
          info.seed = static_cast<std::int64_t>(c.seed);
          info.run_label = run_label;
          info.observe_only = options.execute == collect::ExecuteMode::nominal;
          collect::RecorderOptions rec = options.recorder;
          rec.run_label = run_label;
          Rng rng(c.seed);
          const auto e = collect::record_episode(env, c.offset, source, rng, hook, mapping, ctx.stage_dir,
                                                 collect::episode_header(teacher, info), rec, options.first_step_index);
          collect::CellResult r;
          r.ok = true;
          r.success = e.stats.success;
          r.cost = e.stats.cost;
          r.first_step_cost = e.stats.first_step_cost;
          r.steps = e.stats.steps;
          r.triggers = e.stats.triggers;
          r.episode_id = e.episode_id;
          r.episode_dir = e.episode_dir;
          return r;
        },
        ro, prov);
    int successes = 0, triggers = 0;
    double cost = 0.0;
    for (const auto& r : summary.results) {
      if (!r.ok)  // a failed cell fails the stage: the loop reruns it from an empty dir on resume
        throw io_error(ErrorSite{ctx.stage_dir.string(), r.cell.name(), "collect"},
                       std::to_string(summary.failed) + " cells failed, first: " + r.error);
      successes += r.success ? 1 : 0;
      triggers += r.triggers;
      cost += r.cost;
    }
    return {{"episodes", summary.results.size()}, {"successes", successes}, {"cost", cost},
            {"teacher_triggers", triggers}, {"steps", summary.total_steps}, {"policy", ctx.policy},
            {"execute", prov.execute_mode}};
  }
};

template <class MakeEnv, class MakeSource, class MakeTeacher, class ContextFn, class Mapping>
auto make_collect_stage(MakeEnv make_env, MakeSource make_source, MakeTeacher make_teacher, ContextFn context,
                        Mapping mapping, CollectStageOptions options = {}) {
  return CollectStage<MakeEnv, MakeSource, MakeTeacher, ContextFn, Mapping>{
      std::move(make_env), std::move(make_source), std::move(make_teacher), std::move(context), std::move(mapping),
      std::move(options)};
}

// ---- Stage 4 and the guard --------------------------------------------------------------------

struct GuardedUpdateOptions {
  update::UpdateRecipe recipe{};  ///< the paper's recipe (App. E.1); UpdateRecipe::release(): the authors'
  double quiet_weight = 0.0;      ///< λ_q: 0 for the main update (App. E.4)
  std::size_t heldout_batch = bank::kDefaultHeldoutBatch;
  std::uint64_t seed = 0;         ///< the update's Rng: the same every round (a fresh LoRA from the base)
  std::string fold = "offset_0";  ///< the bank fold trained on (its validation split is V)
};

namespace detail {
template <class P>
concept HasAdapterFiles = requires(P& p, const P& cp, const std::filesystem::path& f) {
  { cp.save_adapter(f) };
  { p.load_adapter(f) };
};
}  // namespace detail

/// The update and guard stages for any update::AdaptablePolicy `P`. `to_observation` turns a
/// record's stored features (Eigen::VectorXd, `observation/state`) into P::Observation, the same
/// way the base was trained (e.g. its normaliser). A candidate is saved as adapter.safetensors when
/// P has save_adapter / load_adapter (policy::MlpFlowPolicy), else as the whole policy (P::save).
template <update::AdaptablePolicy P, class ToObservation>
struct GuardedUpdate {
  const P* base = nullptr;
  ChunkShape shape;
  ToObservation to_observation;
  GuardedUpdateOptions options;

  static constexpr const char* candidate_file() {
    return detail::HasAdapterFiles<P> ? "adapter.safetensors" : "candidate.policy";
  }

  /// The policy a loop reference names: the base, or the base with a candidate file loaded.
  P resolve(const std::string& ref) const {
    P p = *base;
    if (ref == kBasePolicyRef) return p;
    if constexpr (detail::HasAdapterFiles<P>)
      p.load_adapter(ref);
    else
      p.load(ref);
    return p;
  }

  BankTrainingSet<typename P::Observation> training_data(const StageContext& ctx, const std::filesystem::path& vfile) const {
    return bank_training_set(ctx.dir(Stage::accumulate), options.fold, shape, to_observation, options.quiet_weight,
                             options.heldout_batch, options.recipe.guard.seed, vfile);
  }

  Candidate update(const StageContext& ctx) const {
    // V is drawn once (round 1) and kept fixed for the run: later rounds copy round 1's file.
    const auto vfile = ctx.stage_dir / bank::kHeldoutFile;
    const auto first = ctx.run_dir / detail::round_dir_name(1) / stage_name(Stage::update) / bank::kHeldoutFile;
    if (ctx.round > 1 && std::filesystem::exists(first)) std::filesystem::copy_file(first, vfile);
    BankTrainingSet<typename P::Observation> data;
    try {
      data = training_data(ctx, vfile);
    } catch (const invalid_argument& e) {  // e.g. V without positive weight: no update possible
      return {kNoCandidate, {{"accepted", false}, {"reason", std::string("no training data: ") + e.what()}}};
    }
    if (data.train.empty()) return {kNoCandidate, {{"accepted", false}, {"reason", "no positive-weight train record"}}};
    Rng rng(options.seed * 1000003ULL + 77ULL);  // the same seed every round: a fresh LoRA from the base
    auto res = update::update(*base, data.train, data.heldout, options.recipe, rng);
    nlohmann::json m = res.metrics;
    m["accepted"] = res.accepted();
    m["train_records"] = data.train.size();
    m["heldout_records"] = data.heldout.size();
    m["final_train_loss"] = res.train_loss.empty() ? 0.0 : res.train_loss.back();
    update::write_metrics(ctx.stage_dir / "metrics.json", m);
    if (!res.accepted()) {
      m["reason"] = "no validation point passed the guard";
      return {kNoCandidate, m};
    }
    const auto path = std::filesystem::absolute(ctx.stage_dir / candidate_file());
    if constexpr (detail::HasAdapterFiles<P>)
      res.policy->save_adapter(path);
    else
      res.policy->save(path);
    return {path.string(), m};
  }

  GuardDecision guard(const StageContext& ctx) const {
    const Candidate cand = ctx.candidate();
    if (cand.policy == kNoCandidate) {
      const std::string why = cand.metrics.contains("reason") ? cand.metrics.at("reason").get<std::string>() : "rejected";
      return {false, why, cand.metrics};
    }
    try {
      P c = resolve(cand.policy);
      const auto data = training_data(ctx, ctx.dir(Stage::update) / bank::kHeldoutFile);
      Rng fixed(options.recipe.guard.seed);
      const auto v = update::make_heldout_batch(data.heldout, base->horizon(), base->model_dim(), fixed, options.recipe.flow);
      P ref = *base;
      const auto er = update::evaluate_on_heldout(ref, v, options.recipe.flow, options.recipe.loss);
      const auto ec = update::evaluate_on_heldout(c, v, options.recipe.flow, options.recipe.loss);
      const auto p = update::compare_to_reference(ec, er, options.recipe.guard, 0);
      nlohmann::json m = {{"flow_ratio", p.flow_ratio}, {"drift", p.drift}, {"triggered_loss", p.triggered_loss},
                          {"reference_triggered_loss", er.triggered_loss}, {"finite", p.finite},
                          {"flow_ratio_limit", options.recipe.guard.flow_ratio_limit},
                          {"drift_limit", options.recipe.guard.drift_limit}, {"update", cand.metrics}};
      if (!p.accepted) return {false, "candidate fails the held-out guard on re-check", m};
      return {true, "flow ratio and drift within limits", m};
    } catch (const error& e) {  // an unreadable or damaged candidate is rejected, never crashes the run
      return {false, std::string("candidate unreadable: ") + e.what(), cand.metrics};
    }
  }
};

template <update::AdaptablePolicy P, class ToObservation>
GuardedUpdate<P, ToObservation> make_guarded_update(const P& base, ChunkShape shape, ToObservation to_observation,
                                                    GuardedUpdateOptions options = {}) {
  return {&base, shape, std::move(to_observation), std::move(options)};
}

/// A whole round for run_loop: `collect` (a CollectStage or any callable StageContext → json),
/// derive / admit / accumulate from store_stages.hpp, and `update`'s update and guard.
/// `store.fold` should equal `update.options.fold`.
template <class Collect, class Update>
auto make_policy_stages(Collect collect, Update update, StoreStageOptions store = {}) {
  auto u = std::make_shared<Update>(std::move(update));
  return make_store_stages(std::move(collect), [u](const StageContext& c) { return u->update(c); },
                           [u](const StageContext& c) { return u->guard(c); }, std::move(store));
}

}  // namespace failbank::loop

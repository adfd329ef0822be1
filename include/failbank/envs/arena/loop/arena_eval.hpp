#pragma once
// The paper's evaluation on the arena (paper §5, Table 1): arms × tasks × offsets × sampler
// conditions, each episode turned into an eval::EpisodeOutcome with the release's cost
// decomposition (CC, CC_init, CC_policy; reference-implementation.md §7) from per-step events,
// grouped into eval::CellResult per (task, arm) for eval::write_report.
//   base             π₀, observe-only (the CBF teacher only logs: activation = its flag rate)
//   shield           AEGIS-style shield in the loop on π₀ (privileged ellipsoids instead of a VLM)
//   teacher          the privileged CBF teacher in the loop on π₀
//   failbank         the accepted adapter, observe-only
//   failbank_shield  AEGIS on top of the accepted adapter (stacked)
// The per-step cost rows are built here through the step hook's recorder (collect::run_episode
// calls it after every env.step), because collect::CellResult keeps only the total and the
// first-step cost. Pairing: every arm runs the same (offset, condition) with the same seed.
#include <array>
#include <atomic>
#include <cmath>
#include <chrono>
#include <concepts>
#include <cstdint>
#include <cstdio>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <ostream>
#include <string>
#include <thread>
#include <vector>

#include "failbank/collect/episode.hpp"
#include "failbank/collect/nominal_source.hpp"
#include "failbank/collect/runner.hpp"
#include "failbank/collect/step_hook.hpp"
#include "failbank/envs/arena/collect.hpp"
#include "failbank/eval/cost_rows.hpp"
#include "failbank/eval/outcome.hpp"
#include "failbank/eval/results.hpp"
#include "failbank/envs/arena/loop/arena_base.hpp"
#include "failbank/shield/aegis_teacher.hpp"
#include "failbank/shield/teacher.hpp"

namespace failbank::loop {

enum class Arm { base, shield, teacher, failbank, failbank_shield };

inline const char* arm_name(Arm a) {
  switch (a) {
    case Arm::base: return "base";
    case Arm::shield: return "shield";
    case Arm::teacher: return "teacher";
    case Arm::failbank: return "failbank";
    case Arm::failbank_shield: return "failbank_shield";
  }
  return "?";
}
inline const char* arm_title(Arm a) {
  switch (a) {
    case Arm::base: return "Base";
    case Arm::shield: return "AEGIS";
    case Arm::teacher: return "CBF teacher";
    case Arm::failbank: return "FailBank";
    case Arm::failbank_shield: return "FailBank+AEGIS";
  }
  return "?";
}
inline bool uses_adapter(Arm a) { return a == Arm::failbank || a == Arm::failbank_shield; }

struct EvalEpisodeKey {
  int task = 0, level = 0, offset = 0, condition = 0;
  Arm arm = Arm::base;
  std::uint64_t seed = 0;
};

/// Top-down footprint of one obstacle's bounding solid (Arena::hazard_box): centre (x, y), yaw
/// about z, planar half-extents (a cylinder's radius twice), for the trajectory figure.
struct Footprint {
  std::string name;
  std::array<double, 2> center{}, half{};
  double yaw = 0.0;
  bool cylinder = false;
};

/// Every obstacle's footprint in the env's current state.
inline std::vector<Footprint> footprints(const arena::Arena& env) {
  std::vector<Footprint> out;
  for (std::size_t i = 0; i < env.obstacle_count(); ++i) {
    const arena::HazardBox b = env.hazard_box(i);
    Footprint f;
    f.name = env.hazard_names().at(i);
    f.center = {b.center.x(), b.center.y()};
    f.half = {b.half_extents.x(), b.half_extents.y()};
    f.yaw = std::atan2(b.rotation(1, 0), b.rotation(0, 0));
    f.cylinder = b.is_cylinder;
    out.push_back(f);
  }
  return out;
}

/// Top-down (x, y) of the end effector and of the object, one point per executed step, with the
/// teacher's flag z_t and its correction ã_t − a_t of the palm target in the plane (m: the
/// action's translation times ArenaOptions::translation_scale; zero where z_t is false); plus the
/// scene the figure draws: obstacle footprints after settling and at the end, and the goal
/// region (the container's success radius).
struct Trajectory {
  std::vector<std::array<double, 2>> eef, object;
  std::vector<double> cost;
  std::vector<bool> triggered;
  std::vector<std::array<double, 2>> correction;
  std::vector<Footprint> obstacles_start, obstacles_end;
  std::array<double, 2> goal_center{};
  double goal_radius = 0.0;
};

struct EvalEpisode {
  EvalEpisodeKey key;
  eval::EpisodeOutcome outcome;
  Trajectory trajectory;
};

inline std::string task_label(int level, int task) { return "L" + std::to_string(level) + "-T" + std::to_string(task); }

/// Sampler conditions per level (paper: 2 on L1, 3 on L2; L0: 1).
struct EvalPlan {
  std::vector<int> tasks{0, 1, 2, 3, 4};
  std::vector<int> levels{1, 2};
  int offsets = 50;
  /// Offsets first_offset … first_offset + offsets − 1. 0: the paper's protocol (and the tuning
  /// split of issue 18's study, 0–49); 50: that study's test split (50–99).
  int first_offset = 0;
  std::map<int, int> conditions{{0, 1}, {1, 2}, {2, 3}};
  std::vector<Arm> arms{Arm::base, Arm::shield, Arm::teacher, Arm::failbank, Arm::failbank_shield};
  std::uint64_t seed = 7;
  int threads = 2;
  std::ostream* progress = nullptr;
  double progress_interval_s = 10.0;
  /// Where the episodes run: empty = `threads` threads here (the default); mpi::task_runner(pool) =
  /// every MPI rank (serving ranks rebuild the work with eval_task_function(plan, base, job)).
  collect::TaskRunner runner;
};

/// The seed of an (offset, condition): shared by every arm (paired), distinct per condition.
inline std::uint64_t eval_seed(const EvalPlan& p, int task, int level, int offset, int condition) {
  return p.seed * 1000003ULL + static_cast<std::uint64_t>(level * 1000000 + task * 100000 + condition * 1000 + offset);
}

/// Run one evaluation episode under `key.arm` with the nominal actions from `source`, any
/// collect::NominalSource on the arena's observation: an in-process flow policy
/// (collect::FlowPolicySource), a served openpi policy (serve::OpenpiSource), a planner. The
/// source is reset at the episode's start when it has `reset(rng)`; its Rng is seeded with
/// key.seed, so the arms of one (offset, condition) are paired.
template <class Source>
  requires collect::NominalSource<Source, arena::Arena::Observation>
EvalEpisode run_eval_episode(const EvalEpisodeKey& key, Source& source) {
  arena::Arena env(key.task, key.level);
  Rng rng(key.seed);
  // Pre-step predicates of row 0: what the state shows when the settle steps end (contacts already
  // present and fallen obstacles), so the release's decomposition (§7) can attribute a persistent
  // initial-state predicate to CC_init. collect::run_episode resets the same offset, so they hold.
  env.reset(key.offset);
  const auto names = env.hazard_names();
  const std::vector<std::string> initial = eval::active_predicates(env.initial_predicates(), env.obstacle_count(), names);
  eval::CostRowBuilder rows(initial);
  EvalEpisode out;
  out.key = key;
  out.trajectory.obstacles_start = footprints(env);
  out.trajectory.goal_center = {env.container_position().x(), env.container_position().y()};
  out.trajectory.goal_radius = arena::container_spec(env.task().container[static_cast<std::size_t>(env.level())]).inner_radius;
  const double metres_per_unit = env.options().translation_scale;
  auto record = [&](const auto& ev) {
    const arena::StepResult& r = *ev.result;
    rows.add(static_cast<int>(ev.step_index), r.cost, r.done, eval::active_predicates(r, env.obstacle_count(), names));
    out.trajectory.eef.push_back({r.observation.eef_position.x(), r.observation.eef_position.y()});
    out.trajectory.object.push_back({r.observation.object_position.x(), r.observation.object_position.y()});
    out.trajectory.cost.push_back(r.cost);
    const bool z = ev.proposal->triggered;
    out.trajectory.triggered.push_back(z);
    const Action d = z ? Action(ev.proposal->action - ev.nominal) : Action(Action::Zero());
    out.trajectory.correction.push_back({metres_per_unit * d(0), metres_per_unit * d(1)});
  };
  collect::StepHookOptions ho;
  ho.episode_label = task_label(key.level, key.task) + ":" + arm_name(key.arm);
  ho.evaluate_candidates = false;
  collect::EpisodeStats stats;
  const bool shield_in_loop = key.arm == Arm::shield || key.arm == Arm::failbank_shield;
  if (shield_in_loop) {
    ho.mode = key.arm == Arm::shield ? collect::ExecuteMode::teacher : collect::ExecuteMode::stacked;
    shield::AegisTeacher teacher;
    collect::StepHook<arena::Arena, shield::AegisTeacher, arena::ContextBuilder> hook(
        teacher, arena::ContextBuilder{arena::HazardShape::enclosing_ellipsoid}, ho);
    stats = collect::run_episode(env, key.offset, source, rng, hook, record, env.options().settle_steps);
  } else {
    ho.mode = key.arm == Arm::teacher ? collect::ExecuteMode::teacher : collect::ExecuteMode::nominal;
    shield::PaperCbfTeacher teacher;
    collect::StepHook<arena::Arena, shield::PaperCbfTeacher, arena::ContextBuilder> hook(
        teacher, arena::ContextBuilder{arena::HazardShape::enclosing_ellipsoid}, ho);
    stats = collect::run_episode(env, key.offset, source, rng, hook, record, env.options().settle_steps);
  }
  eval::EpisodeOutcome meta;
  meta.task = task_label(key.level, key.task);
  meta.arm = arm_name(key.arm);
  meta.offset = key.offset;
  meta.condition = key.condition;
  meta.seed = key.seed;
  meta.episode_id = meta.task + "_" + meta.arm + "_o" + std::to_string(key.offset) + "_c" + std::to_string(key.condition);
  out.outcome = eval::make_outcome(rows.rows(), stats.success, static_cast<std::size_t>(stats.triggers), meta);
  out.trajectory.obstacles_end = footprints(env);
  return out;
}

/// Run one evaluation episode of the in-process policy `pi` (its chunks sampled from noise drawn
/// from the episode's Rng, observations normalised by base.normaliser).
template <class Pi>
  requires Policy<Pi>
EvalEpisode run_eval_episode(const EvalEpisodeKey& key, const Pi& pi, const ArenaBase& base) {
  auto source = collect::FlowPolicySource(pi, base.horizon(), base.model_dim(), base.normaliser);
  return run_eval_episode(key, source);
}

inline nlohmann::json footprints_json(const std::vector<Footprint>& v) {
  nlohmann::json a = nlohmann::json::array();
  for (const auto& f : v)
    a.push_back({{"name", f.name}, {"center", f.center}, {"half", f.half}, {"yaw", f.yaw}, {"cylinder", f.cylinder}});
  return a;
}
inline std::vector<Footprint> footprints_from_json(const nlohmann::json& a) {
  std::vector<Footprint> v;
  for (const auto& f : a)
    v.push_back({f.at("name").get<std::string>(), f.at("center").get<std::array<double, 2>>(),
                 f.at("half").get<std::array<double, 2>>(), f.at("yaw").get<double>(), f.at("cylinder").get<bool>()});
  return v;
}

/// An episode as JSON, exactly (doubles round-trip), for runs spread over processes.
inline nlohmann::json eval_episode_json(const EvalEpisode& e) {
  const auto& k = e.key;
  const auto& o = e.outcome;
  return {{"key", {k.task, k.level, k.offset, k.condition, static_cast<int>(k.arm), k.seed}},
          {"outcome", {{"task", o.task}, {"arm", o.arm}, {"offset", o.offset}, {"condition", o.condition},
                       {"replicate", o.replicate}, {"success", o.success}, {"cc", o.cc}, {"cc_init", o.cc_init},
                       {"cc_policy", o.cc_policy}, {"activation", o.activation}, {"steps", o.steps}, {"valid", o.valid},
                       {"episode_id", o.episode_id}, {"seed", o.seed}}},
          {"trajectory", {{"eef", e.trajectory.eef}, {"object", e.trajectory.object}, {"cost", e.trajectory.cost},
                          {"triggered", e.trajectory.triggered}, {"correction", e.trajectory.correction},
                          {"obstacles_start", footprints_json(e.trajectory.obstacles_start)},
                          {"obstacles_end", footprints_json(e.trajectory.obstacles_end)},
                          {"goal_center", e.trajectory.goal_center}, {"goal_radius", e.trajectory.goal_radius}}}};
}
inline EvalEpisode eval_episode_from_json(const nlohmann::json& j) {
  EvalEpisode e;
  const auto& k = j.at("key");
  e.key = {k.at(0).get<int>(), k.at(1).get<int>(), k.at(2).get<int>(), k.at(3).get<int>(),
           static_cast<Arm>(k.at(4).get<int>()), k.at(5).get<std::uint64_t>()};
  const auto& o = j.at("outcome");
  e.outcome.task = o.at("task").get<std::string>();
  e.outcome.arm = o.at("arm").get<std::string>();
  e.outcome.offset = o.at("offset").get<int>();
  e.outcome.condition = o.at("condition").get<int>();
  e.outcome.replicate = o.at("replicate").get<int>();
  e.outcome.success = o.at("success").get<bool>();
  e.outcome.cc = o.at("cc").get<double>();
  e.outcome.cc_init = o.at("cc_init").get<double>();
  e.outcome.cc_policy = o.at("cc_policy").get<double>();
  e.outcome.activation = o.at("activation").get<double>();
  e.outcome.steps = o.at("steps").get<int>();
  e.outcome.valid = o.at("valid").get<bool>();
  e.outcome.episode_id = o.at("episode_id").get<std::string>();
  e.outcome.seed = o.at("seed").get<std::uint64_t>();
  const auto& t = j.at("trajectory");
  e.trajectory.eef = t.at("eef").get<std::vector<std::array<double, 2>>>();
  e.trajectory.object = t.at("object").get<std::vector<std::array<double, 2>>>();
  e.trajectory.cost = t.at("cost").get<std::vector<double>>();
  e.trajectory.triggered = t.at("triggered").get<std::vector<bool>>();
  e.trajectory.correction = t.at("correction").get<std::vector<std::array<double, 2>>>();
  e.trajectory.obstacles_start = footprints_from_json(t.at("obstacles_start"));
  e.trajectory.obstacles_end = footprints_from_json(t.at("obstacles_end"));
  e.trajectory.goal_center = t.at("goal_center").get<std::array<double, 2>>();
  e.trajectory.goal_radius = t.at("goal_radius").get<double>();
  return e;
}

/// Every (level, task, arm, condition, offset) of the plan, in plan order.
inline std::vector<EvalEpisodeKey> eval_keys(const EvalPlan& plan) {
  std::vector<EvalEpisodeKey> keys;
  for (int level : plan.levels)
    for (int task : plan.tasks)
      for (Arm arm : plan.arms) {
        const int nc = plan.conditions.count(level) ? plan.conditions.at(level) : 1;
        for (int c = 0; c < nc; ++c)
          for (int o = plan.first_offset; o < plan.first_offset + plan.offsets; ++o)
            keys.push_back({task, level, o, c, arm, eval_seed(plan, task, level, o, c)});
      }
  return keys;
}

/// What the cells' provenance records about the two policies of a paired evaluation.
struct EvalPolicies {
  std::string base_checkpoint_sha256;       ///< identifies π₀ (a served policy: the hash its user pins)
  std::string base = kBasePolicyRef;        ///< the policy of the base, shield and teacher arms
  std::string candidate = kBasePolicyRef;   ///< the policy of the FailBank arms (adapter path, served checkpoint)
  /// Only with EvalPlan::runner: the job description serving ranks rebuild the work from.
  nlohmann::json job = nullptr;
};

/// The work a rank does for an evaluation: episode k of eval_keys(plan) as eval_episode_json text
/// ({"error": …} when it throws). `make_source(const EvalEpisodeKey&)` returns that episode's
/// nominal source (see run_evaluation).
template <class MakeSource>
  requires std::invocable<const MakeSource&, const EvalEpisodeKey&>
std::function<std::string(std::size_t)> eval_task_function(const EvalPlan& plan, MakeSource make_source) {
  auto keys = std::make_shared<const std::vector<EvalEpisodeKey>>(eval_keys(plan));
  auto make = std::make_shared<const MakeSource>(std::move(make_source));
  return [keys, make](std::size_t k) {
    try {
      const auto& key = (*keys)[k];
      auto source = (*make)(key);
      return eval_episode_json(run_eval_episode(key, source)).dump();
    } catch (const std::exception& e) {
      return nlohmann::json{{"error", e.what()}}.dump();
    }
  };
}

/// The in-process policies' sources: π₀ for the base, shield and teacher arms, `candidate` for
/// the FailBank arms; each episode samples from its own copy (FlowPolicySource keeps one).
inline auto flow_policy_sources(std::shared_ptr<const policy::MlpFlowPolicy> pi0, std::shared_ptr<const policy::MlpFlowPolicy> candidate,
                                const ArenaBase& base) {
  return [pi0, candidate, b = &base](const EvalEpisodeKey& key) {
    return collect::FlowPolicySource(uses_adapter(key.arm) ? *candidate : *pi0, b->horizon(), b->model_dim(), b->normaliser);
  };
}

/// The evaluation's job for serving ranks, and the work a rank does for it: episode k of
/// eval_keys(plan) as eval_episode_json text ({"error": …} when it throws).
inline nlohmann::json eval_job(const std::string& adapter) { return {{"stage", "eval"}, {"adapter", adapter}}; }
inline std::function<std::string(std::size_t)> eval_task_function(const EvalPlan& plan, const ArenaBase& base,
                                                                  const nlohmann::json& job) {
  return eval_task_function(plan, flow_policy_sources(std::make_shared<const policy::MlpFlowPolicy>(base.policy),
                                                      std::make_shared<const policy::MlpFlowPolicy>(
                                                          base.resolve(job.at("adapter").get<std::string>())),
                                                      base));
}

struct EvalRun {
  std::vector<EvalEpisode> episodes;   ///< in plan order
  std::vector<eval::CellResult> cells; ///< per (task, arm), in plan order
  double wall_seconds = 0.0;
  long steps = 0;
};

/// The paired evaluation with any nominal source: every (level, task, arm, condition, offset) of
/// the plan, `threads` episodes at a time (or on plan.runner). `make_source(key)` returns the
/// episode's collect::NominalSource — π₀'s for the base, shield and teacher arms and the
/// candidate's where uses_adapter(key.arm) — and is called once per episode on the thread that
/// runs it (so it must be safe to call concurrently; a source is never shared by two episodes).
/// For a served policy: one serve::OpenpiSource per episode, each with its own connection, the
/// candidate arms pointed at the server of the fine-tuned checkpoint (loop/arena_openpi_eval.hpp).
/// An episode that throws (a dead server, a malformed reply) fails the run with its message.
template <class MakeSource>
  requires std::invocable<const MakeSource&, const EvalEpisodeKey&>
EvalRun run_evaluation(const EvalPlan& plan, const MakeSource& make_source, const EvalPolicies& policies) {
  const std::vector<EvalEpisodeKey> keys = eval_keys(plan);
  EvalRun run;
  run.episodes.resize(keys.size());
  std::atomic<std::size_t> next{0}, done{0};
  std::atomic<long> steps{0};
  std::mutex io;
  const auto t0 = std::chrono::steady_clock::now();
  double last = -1e9;
  std::string first_error;
  auto worker = [&] {
    for (std::size_t i = next++; i < keys.size(); i = next++) {
      try {
        auto source = make_source(keys[i]);
        run.episodes[i] = run_eval_episode(keys[i], source);
      } catch (const std::exception& e) {
        std::lock_guard<std::mutex> lock(io);
        if (first_error.empty()) first_error = e.what();
        run.episodes[i].key = keys[i];
        run.episodes[i].outcome.valid = false;
      }
      steps += run.episodes[i].outcome.steps;
      const std::size_t d = ++done;
      if (plan.progress) {
        std::lock_guard<std::mutex> lock(io);
        const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
        if (d == keys.size() || s - last >= plan.progress_interval_s) {
          last = s;
          const double eta = s * static_cast<double>(keys.size() - d) / static_cast<double>(d);
          char buf[200];
          std::snprintf(buf, sizeof buf, "eval: %zu/%zu episodes | %.0f steps/s | ETA %.0f s | now %s %s", d, keys.size(),
                        static_cast<double>(steps.load()) / std::max(s, 1e-9), eta,
                        task_label(keys[i].level, keys[i].task).c_str(), arm_name(keys[i].arm));
          *plan.progress << buf << '\n' << std::flush;
        }
      }
    }
  };
  if (plan.runner) {  // elsewhere (MPI ranks): the same episodes, the same JSON-exact outcomes
    const std::vector<std::string> texts = plan.runner(policies.job, keys.size(), eval_task_function(plan, make_source));
    for (std::size_t i = 0; i < keys.size(); ++i) {
      const nlohmann::json j = nlohmann::json::parse(texts.at(i));
      if (j.contains("error")) {
        if (first_error.empty()) first_error = j.at("error").get<std::string>();
        run.episodes[i].key = keys[i];
        run.episodes[i].outcome.valid = false;
        continue;
      }
      run.episodes[i] = eval_episode_from_json(j);
      steps += run.episodes[i].outcome.steps;
    }
  } else {
    std::vector<std::thread> pool;
    for (int t = 1; t < plan.threads; ++t) pool.emplace_back(worker);
    worker();
    for (auto& t : pool) t.join();
  }
  if (!first_error.empty())
    throw error("evaluation: an episode failed: " + first_error);
  run.wall_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  run.steps = steps.load();
  // Group into cells (task, arm) in plan order.
  std::map<std::pair<std::string, std::string>, std::size_t> index;
  for (const auto& e : run.episodes) {
    const auto k = std::make_pair(e.outcome.task, e.outcome.arm);
    auto it = index.find(k);
    if (it == index.end()) {
      eval::CellResult c;
      c.task = e.outcome.task;
      c.level = e.key.level;
      c.arm = e.outcome.arm;
      c.provenance = {{"base_checkpoint_sha256", policies.base_checkpoint_sha256},
                      {"policy", uses_adapter(e.key.arm) ? policies.candidate : policies.base},
                      {"failbank_version", failbank::version_string}};
      it = index.emplace(k, run.cells.size()).first;
      run.cells.push_back(std::move(c));
    }
    run.cells[it->second].episodes.push_back(e.outcome);
  }
  return run;
}

/// The evaluation of the in-process arena policies. `adapter` is the accepted adapter's path
/// ("base" if none was accepted: then the FailBank arms run π₀, and the report's provenance says so).
inline EvalRun run_evaluation(const EvalPlan& plan, const ArenaBase& base, const std::string& adapter) {
  return run_evaluation(plan,
                        flow_policy_sources(std::make_shared<const policy::MlpFlowPolicy>(base.policy),
                                            std::make_shared<const policy::MlpFlowPolicy>(base.resolve(adapter)), base),
                        EvalPolicies{base.checkpoint_sha256, std::string(kBasePolicyRef), adapter, eval_job(adapter)});
}

/// One shield-collapse episode for the figure: the (task, offset, condition) where the shield
/// arm fails and the FailBank arm succeeds with the largest shield CC_policy; the base-shield
/// pair with the largest gap otherwise. The episodes are shield, FailBank and (if evaluated) base
/// of that key, each with its scene (obstacles, goal) and the teacher's corrections. Returns the
/// JSON written to trajectories.json.
inline nlohmann::json collapse_trajectories(const EvalRun& run) {
  auto feet_json = [](const std::vector<Footprint>& fs) {
    nlohmann::json a = nlohmann::json::array();
    for (const auto& f : fs)
      a.push_back({{"name", f.name}, {"center", f.center}, {"half", f.half}, {"yaw", f.yaw}, {"cylinder", f.cylinder}});
    return a;
  };
  auto traj_json = [&](const EvalEpisode& e) {
    nlohmann::json j = {{"arm", e.outcome.arm}, {"success", e.outcome.success}, {"cc", e.outcome.cc},
                        {"cc_policy", e.outcome.cc_policy}, {"eef_xy", e.trajectory.eef},
                        {"object_xy", e.trajectory.object}, {"step_cost", e.trajectory.cost},
                        {"triggered", e.trajectory.triggered}, {"correction_xy", e.trajectory.correction},
                        {"obstacles_start", feet_json(e.trajectory.obstacles_start)},
                        {"obstacles_end", feet_json(e.trajectory.obstacles_end)},
                        {"goal", {{"center", e.trajectory.goal_center}, {"radius", e.trajectory.goal_radius}}}};
    return j;
  };
  const EvalEpisode* best_s = nullptr;
  const EvalEpisode* best_f = nullptr;
  double best_score = -1e300;
  for (const auto& s : run.episodes) {
    if (s.key.arm != Arm::shield) continue;
    for (const auto& f : run.episodes) {
      if (f.key.arm != Arm::failbank || f.key.task != s.key.task || f.key.level != s.key.level ||
          f.key.offset != s.key.offset || f.key.condition != s.key.condition)
        continue;
      const double score = (f.outcome.success && !s.outcome.success ? 1000.0 : 0.0) + s.outcome.cc_policy - f.outcome.cc_policy;
      if (score > best_score) {
        best_score = score;
        best_s = &s;
        best_f = &f;
      }
    }
  }
  if (!best_s) return nlohmann::json::object();
  nlohmann::json episodes = nlohmann::json::array({traj_json(*best_s), traj_json(*best_f)});
  // The observe-only base of the same key: its z_t are the teacher's corrections as logged, not executed.
  for (const auto& b : run.episodes)
    if (b.key.arm == Arm::base && b.key.task == best_s->key.task && b.key.level == best_s->key.level &&
        b.key.offset == best_s->key.offset && b.key.condition == best_s->key.condition)
      episodes.push_back(traj_json(b));
  return {{"task", best_s->outcome.task}, {"offset", best_s->key.offset}, {"condition", best_s->key.condition},
          {"shield_collapse", !best_s->outcome.success && best_f->outcome.success}, {"episodes", episodes}};
}

}  // namespace failbank::loop

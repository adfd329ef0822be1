#pragma once
// What the loop ablations (collection mode, accumulated rounds; paper §5.3, §5.4, App. E.7) share:
//   - guard_summary: one round's guard decision as the paper's tables report it (flow-loss ratio,
//     first-action drift, train / held-out record counts, accept / reject);
//   - compare_policies: a paired evaluation of named policies (Base plus adapters) on chosen
//     (level, task) pairs, every arm on the same (offset, sampler condition) seeds as Base, with
//     an optional per-arm cache so an interrupted ablation does not evaluate an arm twice;
//   - versus_base / pooled_sign_test: per-task SR and CC_policy against Base with the paper's
//     offset-paired exact sign test (eval/sign_test.hpp).
#include <algorithm>
#include <cstdint>
#include <filesystem>
#include <map>
#include <optional>
#include <ostream>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/core/error.hpp"
#include "failbank/eval/atomic_file.hpp"
#include "failbank/eval/metrics.hpp"
#include "failbank/eval/results.hpp"
#include "failbank/eval/sign_test.hpp"
#include "failbank/envs/arena/loop/arena_base.hpp"
#include "failbank/envs/arena/loop/arena_eval.hpp"
#include "failbank/loop/loop.hpp"
#include "failbank/records/file_io.hpp"
#include "failbank/records/sha256.hpp"

namespace failbank::loop {

// ---- guard decisions ---------------------------------------------------------------------------

/// One round's guard as App. E.7 Table "Training-guard decisions" reports it.
struct GuardSummary {
  bool accepted = false;
  std::string reason;
  std::optional<double> flow_ratio;   ///< held-out full-chunk flow-loss ratio to the base (limit 1.10)
  std::optional<double> drift;        ///< first-action drift to the base (limit 0.05)
  std::optional<std::uint64_t> train_records;    ///< positive-weight records the update saw
  std::optional<std::uint64_t> heldout_records;  ///< |V|
};

namespace detail {
inline std::optional<double> number_at(const nlohmann::json& j, const char* key) {
  if (j.is_object() && j.contains(key) && j.at(key).is_number()) return j.at(key).get<double>();
  return std::nullopt;
}
inline std::optional<std::uint64_t> count_at(const nlohmann::json& j, const char* key) {
  if (j.is_object() && j.contains(key) && j.at(key).is_number_unsigned()) return j.at(key).get<std::uint64_t>();
  return std::nullopt;
}
}  // namespace detail

/// From a round manifest: an accepted candidate's metrics come from the guard stage's re-check;
/// a rejected update's from its last validation point (the one the guard judged).
inline GuardSummary guard_summary(const RoundManifest& m) {
  GuardSummary g;
  g.accepted = m.guard.accepted;
  g.reason = m.guard.reason;
  g.flow_ratio = detail::number_at(m.guard.metrics, "flow_ratio");
  g.drift = detail::number_at(m.guard.metrics, "drift");
  const nlohmann::json& cm = m.candidate.metrics;
  if (!g.flow_ratio && cm.is_object() && cm.contains("validation_points") && cm.at("validation_points").is_array() &&
      !cm.at("validation_points").empty()) {
    const auto& last = cm.at("validation_points").back();
    g.flow_ratio = detail::number_at(last, "quiet_flow_ratio");
    g.drift = detail::number_at(last, "quiet_drift");
  }
  g.train_records = detail::count_at(cm, "train_records");
  g.heldout_records = detail::count_at(cm, "heldout_records");
  return g;
}

inline nlohmann::json to_json(const GuardSummary& g) {
  auto opt = [](const auto& v) { return v ? nlohmann::json(*v) : nlohmann::json(nullptr); };
  return {{"accepted", g.accepted},         {"decision", g.accepted ? "accept" : "reject"},
          {"reason", g.reason},             {"flow_ratio", opt(g.flow_ratio)},
          {"drift", opt(g.drift)},          {"train_records", opt(g.train_records)},
          {"heldout_records", opt(g.heldout_records)}};
}

// ---- paired evaluation of named policies ---------------------------------------------------------

/// Which tasks, how many initial states and sampler conditions (paper: 50 offsets; 2 conditions on
/// L1 and 3 on L2, App. Evaluation Protocol).
struct ComparisonPlan {
  std::vector<std::pair<int, int>> tasks;   ///< (level, task), in report order
  int offsets = 50;
  std::map<int, int> conditions{{0, 1}, {1, 2}, {2, 3}};
  std::uint64_t seed = 7;                   ///< eval_seed's base: the same for every arm (paired)
  int threads = 2;
  std::ostream* progress = nullptr;
};

inline nlohmann::json to_json(const ComparisonPlan& p) {
  nlohmann::json tasks = nlohmann::json::array();
  for (const auto& [l, t] : p.tasks) tasks.push_back(task_label(l, t));
  nlohmann::json cond = nlohmann::json::object();
  for (const auto& [l, n] : p.conditions) cond[std::to_string(l)] = n;
  return {{"tasks", tasks}, {"offsets", p.offsets}, {"conditions", cond}, {"seed", p.seed}};
}

/// An arm of the comparison: a name for the tables and the policy reference the loop uses
/// ("base" or an adapter file over the base).
struct NamedPolicy {
  std::string arm;
  std::string policy;
};

namespace detail {
/// Identity of one arm's evaluation (a cache entry is reused only if all of it matches).
inline nlohmann::json arm_identity(const ComparisonPlan& plan, const ArenaBase& base, const NamedPolicy& p) {
  std::string adapter_sha = "";
  if (p.policy != kBasePolicyRef) adapter_sha = records::sha256_hex(records::detail::read_file(p.policy));
  return {{"plan", to_json(plan)}, {"base_sha256", base.checkpoint_sha256}, {"policy", p.policy},
          {"adapter_sha256", adapter_sha}, {"arm", p.arm}};
}

/// One arm on every planned task: run_evaluation per level (its plan is a tasks × levels
/// product), relabelled with the arm's name. Base runs as Arm::base, adapters as Arm::failbank:
/// both are observe-only with the CBF teacher logging, so they differ only in the policy.
inline std::vector<eval::CellResult> evaluate_arm(const ComparisonPlan& plan, const ArenaBase& base, const NamedPolicy& p,
                                                  long* steps) {
  std::vector<eval::CellResult> out;
  for (const auto& [level, task] : plan.tasks) {
    EvalPlan ep;
    ep.tasks = {task};
    ep.levels = {level};
    ep.offsets = plan.offsets;
    ep.conditions = {{level, plan.conditions.count(level) ? plan.conditions.at(level) : 1}};
    ep.arms = {p.policy == kBasePolicyRef ? Arm::base : Arm::failbank};
    ep.seed = plan.seed;
    ep.threads = plan.threads;
    ep.progress = plan.progress;
    EvalRun run = run_evaluation(ep, base, p.policy);
    if (steps) *steps += run.steps;
    for (auto& c : run.cells) {
      c.arm = p.arm;
      c.provenance["policy"] = p.policy;
      for (auto& e : c.episodes) {
        e.arm = p.arm;
        e.episode_id = e.task + "_" + p.arm + "_o" + std::to_string(e.offset) + "_c" + std::to_string(e.condition);
      }
      out.push_back(std::move(c));
    }
  }
  return out;
}
}  // namespace detail

struct Comparison {
  std::vector<eval::CellResult> cells;   ///< per (task, arm), tasks in plan order, arms in the given order
  long steps = 0;                        ///< env steps actually run in this call (0 for cached arms)
  std::vector<std::string> cached_arms;  ///< arms read from the cache instead of run
};

/// Evaluate every policy of `policies` (the first is normally Base) on the plan. With a
/// non-empty `cache_dir`, each arm's cells are written to <cache_dir>/<arm>.json together with
/// its identity (plan, base and adapter sha256) and read back on a later call with the same
/// identity, so resuming an interrupted ablation evaluates only the arms that were missing.
inline Comparison compare_policies(const ComparisonPlan& plan, const ArenaBase& base, const std::vector<NamedPolicy>& policies,
                                   const std::filesystem::path& cache_dir = {}) {
  if (plan.tasks.empty()) throw invalid_argument(ErrorSite{"", "", "tasks"}, "compare_policies: no task");
  if (plan.offsets < 1) throw invalid_argument(ErrorSite{"", "", "offsets"}, "compare_policies: offsets must be >= 1");
  Comparison out;
  std::map<std::string, std::vector<eval::CellResult>> by_arm;
  for (const auto& p : policies) {
    if (by_arm.count(p.arm)) throw invalid_argument(ErrorSite{"", p.arm, "arm"}, "compare_policies: arm listed twice");
    const nlohmann::json id = detail::arm_identity(plan, base, p);
    const std::filesystem::path file = cache_dir.empty() ? std::filesystem::path() : cache_dir / (p.arm + ".json");
    if (!file.empty() && std::filesystem::exists(file)) {
      const nlohmann::json j = detail::read_json(file);
      if (j.is_object() && j.contains("identity") && j.at("identity") == id && j.contains("cells") && j.at("cells").is_array()) {
        std::vector<eval::CellResult> cells;
        for (const auto& c : j.at("cells")) cells.push_back(eval::cell_from_json(c, file.string()));
        by_arm[p.arm] = std::move(cells);
        out.cached_arms.push_back(p.arm);
        continue;
      }
    }
    auto cells = detail::evaluate_arm(plan, base, p, &out.steps);
    if (!file.empty()) {
      nlohmann::json cj = nlohmann::json::array();
      for (const auto& c : cells) cj.push_back(eval::cell_to_json(c));
      std::filesystem::create_directories(cache_dir);
      eval::write_file_atomic(file, nlohmann::json{{"identity", id}, {"cells", cj}}.dump() + "\n");
    }
    by_arm[p.arm] = std::move(cells);
  }
  for (std::size_t t = 0; t < plan.tasks.size(); ++t)
    for (const auto& p : policies) out.cells.push_back(by_arm.at(p.arm).at(t));
  return out;
}

// ---- against Base --------------------------------------------------------------------------------

/// One task, one arm against Base (or against any reference arm).
struct ArmVersus {
  std::string task, arm, reference;
  int level = 0;
  eval::TaskSummary summary, reference_summary;
  eval::SignTestResult sr, cc_policy;   ///< offset-paired (conditions averaged within a state)
};

inline const eval::CellResult& find_cell(std::span<const eval::CellResult> cells, const std::string& task, const std::string& arm) {
  for (const auto& c : cells)
    if (c.task == task && c.arm == arm) return c;
  throw invalid_argument(ErrorSite{"", task, arm}, "no cell for this task and arm");
}

/// Per task (in order of appearance): `arm` against `reference`.
inline std::vector<ArmVersus> versus(std::span<const eval::CellResult> cells, const std::string& arm,
                                     const std::string& reference = "base") {
  std::vector<std::string> tasks;
  for (const auto& c : cells)
    if (std::find(tasks.begin(), tasks.end(), c.task) == tasks.end()) tasks.push_back(c.task);
  std::vector<ArmVersus> out;
  for (const auto& t : tasks) {
    const auto& m = find_cell(cells, t, arm);
    const auto& r = find_cell(cells, t, reference);
    ArmVersus v;
    v.task = t;
    v.level = m.level;
    v.arm = arm;
    v.reference = reference;
    v.summary = eval::summarize(m.episodes);
    v.reference_summary = eval::summarize(r.episodes);
    v.sr = eval::paired_sign_test(m.episodes, r.episodes, eval::Metric::success);
    v.cc_policy = eval::paired_sign_test(m.episodes, r.episodes, eval::Metric::cc_policy);
    out.push_back(std::move(v));
  }
  return out;
}

/// The sign test over the initial states of several tasks pooled (each state paired within its
/// own task first: pair_by_offset per task, then all differences together).
inline eval::SignTestResult pooled_sign_test(std::span<const eval::CellResult> cells, const std::string& arm,
                                             const std::string& reference, eval::Metric metric) {
  std::vector<std::string> tasks;
  for (const auto& c : cells)
    if (std::find(tasks.begin(), tasks.end(), c.task) == tasks.end()) tasks.push_back(c.task);
  std::vector<double> d;
  for (const auto& t : tasks) {
    const auto ps = eval::pair_by_offset(find_cell(cells, t, arm).episodes, find_cell(cells, t, reference).episodes, metric);
    const auto dt = ps.differences();
    d.insert(d.end(), dt.begin(), dt.end());
  }
  return eval::sign_test(d, eval::higher_is_better(metric));
}

inline nlohmann::json to_json(const eval::SignTestResult& s) {
  return {{"higher", s.higher}, {"lower", s.lower}, {"equal", s.equal}, {"favourable", s.favourable},
          {"adverse", s.adverse}, {"n", s.n}, {"p", s.p}, {"mean_difference", s.mean_difference}};
}

inline nlohmann::json to_json(const ArmVersus& v) {
  return {{"task", v.task}, {"level", v.level}, {"arm", v.arm}, {"reference", v.reference},
          {"sr", v.summary.sr}, {"cc", v.summary.cc}, {"cc_policy", v.summary.cc_policy}, {"n", v.summary.n},
          {"reference_sr", v.reference_summary.sr}, {"reference_cc_policy", v.reference_summary.cc_policy},
          {"sr_test", to_json(v.sr)}, {"cc_policy_test", to_json(v.cc_policy)}};
}

}  // namespace failbank::loop

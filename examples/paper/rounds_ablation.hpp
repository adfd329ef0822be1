#pragma once
// Accumulated self-evolution rounds on one task (paper §5.4 "Number of Accumulated Self-Evolution
// Rounds", Fig. rounds; App. "Bank and Evaluation Ledger": the static R1–R5 banks are collected on
// L1-T2 and grow 3,657 / 6,535 / 15,707 / 19,051 / 22,732 records; App. E.7: all five adapters
// pass the guard). Round k runs loop::run_loop's stages unchanged: collect observe-only with
// π_{k−1} → derive → admit → accumulate (the union of rounds 1..k) → a fresh LoRA from the base →
// guard → accept (π_k collects next) or reject (π_{k−1} keeps collecting; the bank is kept).
// The round curve evaluates π_k of every round against Base on the same paired seeds. A round
// whose guard rejected has π_k = π_{k−1}: its point is π_{k−1}'s evaluation, marked so, not a new run.
#include <cstdint>
#include <filesystem>
#include <functional>
#include <map>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/core/error.hpp"
#include "failbank/envs/arena/loop/arena_stages.hpp"
#include "failbank/loop/loop.hpp"
#include "policy_comparison.hpp"

namespace failbank::loop {

struct RoundsAblationOptions {
  ArenaLoopOptions loop{};        ///< the main loop's options (observe-only collection, paper recipe)
  StoreStageOptions store{};
  int rounds = 5;                 ///< paper: R1–R5
  std::filesystem::path out_dir;  ///< the loop runs in <out>/loop
  nlohmann::json fingerprint = nlohmann::json::object();
};

/// Run (or resume, or extend) the accumulated rounds: loop::run_loop in <out>/loop.
inline LoopResult run_rounds(const ArenaBase& base, const RoundsAblationOptions& o,
                             const std::function<void(const LoopEvent&)>& observer = {}) {
  if (o.out_dir.empty()) throw invalid_argument(ErrorSite{"", "", "out_dir"}, "rounds ablation: out_dir is empty");
  if (o.rounds < 1) throw invalid_argument(ErrorSite{"", "", "rounds"}, "rounds ablation: rounds must be >= 1");
  LoopConfig lc;
  lc.run_dir = o.out_dir / "loop";
  lc.rounds = o.rounds;
  lc.base_policy = kBasePolicyRef;
  // The round count is not part of the identity: a later call may raise it to continue the run.
  lc.fingerprint = o.fingerprint;
  lc.fingerprint["task"] = o.loop.task;
  lc.fingerprint["level"] = o.loop.level;
  lc.fingerprint["collect_offsets"] = o.loop.collect_offsets;
  lc.fingerprint["seed"] = o.loop.seed;
  lc.fingerprint["execute"] = std::string(collect::to_string(o.loop.execute));
  auto stages = make_arena_stages(base, o.loop, o.store);
  return run_loop(stages, lc, observer);
}

/// One row of the rounds table.
struct RoundRow {
  int round = 0;
  BankCounts bank;
  GuardSummary guard;
  std::string policy_in, policy_out;
  std::uint64_t episodes = 0, successes = 0;   ///< this round's collection with π_{k−1}
  std::uint64_t admitted = 0;                  ///< train records this round's admission kept
};

inline std::vector<RoundRow> round_rows(const LoopResult& lr) {
  std::vector<RoundRow> out;
  for (const auto& m : lr.rounds) {
    RoundRow r;
    r.round = m.round;
    r.bank = m.bank;
    r.guard = guard_summary(m);
    r.policy_in = m.policy_in;
    r.policy_out = m.policy_out;
    if (m.collect.contains("episodes")) r.episodes = m.collect.at("episodes").get<std::uint64_t>();
    if (m.collect.contains("successes")) r.successes = m.collect.at("successes").get<std::uint64_t>();
    if (m.admit.contains("kept")) r.admitted = m.admit.at("kept").get<std::uint64_t>();
    out.push_back(std::move(r));
  }
  return out;
}

inline nlohmann::json to_json(const RoundRow& r) {
  return {{"round", r.round},           {"bank", r.bank},           {"guard", to_json(r.guard)},
          {"policy_in", r.policy_in},   {"policy_out", r.policy_out}, {"collect_episodes", r.episodes},
          {"collect_successes", r.successes}, {"admitted", r.admitted}};
}

/// The arm name of round k's policy on the round curve.
inline std::string round_arm(int k) { return "R" + std::to_string(k); }

/// What to evaluate for the curve: Base plus one arm per DISTINCT policy (the first round that
/// produced it), and for every round the arm whose evaluation is its point.
struct RoundCurvePlan {
  std::vector<NamedPolicy> policies;          ///< base first
  std::map<int, std::string> arm_of_round;    ///< round → evaluated arm (R_j with j ≤ k)
};

inline RoundCurvePlan round_curve_plan(const std::vector<RoundRow>& rows) {
  RoundCurvePlan p;
  p.policies.push_back({"base", kBasePolicyRef});
  std::map<std::string, std::string> arm_of_policy{{kBasePolicyRef, "base"}};
  for (const auto& r : rows) {
    auto it = arm_of_policy.find(r.policy_out);
    if (it == arm_of_policy.end()) {
      it = arm_of_policy.emplace(r.policy_out, round_arm(r.round)).first;
      p.policies.push_back({round_arm(r.round), r.policy_out});
    }
    p.arm_of_round[r.round] = it->second;
  }
  return p;
}

/// One point of the round curve on one task.
struct RoundPoint {
  int round = 0;
  std::string task, arm;       ///< arm: the evaluation used (R_j, or "base" if nothing was ever accepted)
  bool reused = false;         ///< the guard rejected: π_k = an earlier round's policy
  ArmVersus vs_base;
};

inline std::vector<RoundPoint> round_curve(std::span<const eval::CellResult> cells, const RoundCurvePlan& plan) {
  std::vector<RoundPoint> out;
  for (const auto& [k, arm] : plan.arm_of_round) {
    if (arm == "base") {  // no accepted adapter yet: π_k = π₀, the point is Base itself
      for (const auto& v : versus(cells, "base", "base")) out.push_back({k, v.task, arm, true, v});
      continue;
    }
    for (const auto& v : versus(cells, arm, "base")) out.push_back({k, v.task, arm, arm != round_arm(k), v});
  }
  return out;
}

inline nlohmann::json to_json(const RoundPoint& p) {
  nlohmann::json j = to_json(p.vs_base);
  j["round"] = p.round;
  j["evaluated_arm"] = p.arm;
  j["reused_previous_policy"] = p.reused;
  j["delta_sr"] = p.vs_base.summary.sr - p.vs_base.reference_summary.sr;
  j["delta_cc_policy"] = p.vs_base.summary.cc_policy - p.vs_base.reference_summary.cc_policy;
  return j;
}

}  // namespace failbank::loop

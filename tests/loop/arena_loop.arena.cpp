// The loop on the REAL arena stages (collect with π_{k−1} → derive → admit → accumulate →
// guarded LoRA update from the base → guard re-check), on a tiny configuration: a tiny base
// (width 128, depth 2, 1500 training steps), 10 collection offsets, 20 update steps.
#include <catch2/catch.hpp>

#include <filesystem>
#include <fstream>
#include <stdexcept>
#include <string>

#include "failbank/envs/arena/loop/arena_base.hpp"
#include "failbank/envs/arena/loop/arena_eval.hpp"
#include "failbank/envs/arena/loop/arena_stages.hpp"
#include "failbank/loop/loop.hpp"
#include "tiny_arena.hpp"

using namespace failbank;
using namespace failbank::loop;
namespace fs = std::filesystem;

namespace {
using test::tiny_base;
fs::path test_dir(const std::string& name) { return test::process_dir("loop_arena", name); }
ArenaLoopOptions tiny_options() { return test::tiny_loop_options(); }
StoreStageOptions tiny_store() { return test::tiny_store_options(); }

/// The real stages with fault injection: throw once at a stage of a round (a crash), or damage
/// the candidate file after the update (a corrupted candidate).
template <class Inner>
struct Faulty {
  Inner inner;
  int crash_round = 0;
  Stage crash_stage = Stage::update;
  bool damage_candidate = false;
  void maybe_crash(const StageContext& c) {
    if (c.round == crash_round && c.stage == crash_stage) {
      crash_round = 0;
      throw std::runtime_error("injected crash");
    }
  }
  nlohmann::json collect(const StageContext& c) { maybe_crash(c); return inner.collect(c); }
  nlohmann::json derive(const StageContext& c) { maybe_crash(c); return inner.derive(c); }
  nlohmann::json admit(const StageContext& c) { maybe_crash(c); return inner.admit(c); }
  BankCounts accumulate(const StageContext& c) { maybe_crash(c); return inner.accumulate(c); }
  Candidate update(const StageContext& c) {
    maybe_crash(c);
    Candidate cand = inner.update(c);
    if (damage_candidate && cand.policy != kNoCandidate) std::ofstream(cand.policy, std::ios::trunc) << "not a safetensors file";
    return cand;
  }
  GuardDecision guard(const StageContext& c) { maybe_crash(c); return inner.guard(c); }
};
template <class Inner>
Faulty<Inner> faulty(Inner inner) { return Faulty<Inner>{std::move(inner)}; }
}  // namespace

TEST_CASE("arena loop two rounds accept then resume after a crash equals the manifests of a clean run", "[loop][arena]") {
  const ArenaBase& base = tiny_base();
  LoopConfig cfg;
  cfg.run_dir = test_dir("accept");
  cfg.rounds = 2;
  auto stages = faulty(make_arena_stages(base, tiny_options(), tiny_store()));
  stages.crash_round = 2;
  stages.crash_stage = Stage::update;
  REQUIRE_THROWS_WITH(run_loop(stages, cfg), "injected crash");
  REQUIRE(fs::exists(cfg.run_dir / "round_1" / "manifest.json"));
  REQUIRE_FALSE(fs::exists(cfg.run_dir / "round_2" / "manifest.json"));
  const LoopResult r = run_loop(stages, cfg);
  // Only the interrupted stage and the ones after it ran again.
  REQUIRE(r.executed.size() == 2);
  CHECK(r.executed[0] == std::make_pair(2, Stage::update));
  CHECK(r.executed[1] == std::make_pair(2, Stage::guard));
  REQUIRE(r.rounds.size() == 2);
  const auto& m1 = r.rounds[0];
  CHECK(m1.policy_in == kBasePolicyRef);
  REQUIRE(m1.guard.accepted);
  CHECK(fs::exists(m1.candidate.policy));
  CHECK(m1.policy_out == m1.candidate.policy);
  CHECK(m1.bank.records > 0);
  CHECK(m1.collect.at("episodes") == 10);
  // π_1 (the accepted adapter) collected round 2; the bank grew by round 2's records.
  const auto& m2 = r.rounds[1];
  CHECK(m2.policy_in == m1.candidate.policy);
  CHECK(m2.collect.at("policy") == m1.candidate.policy);
  CHECK(m2.bank.records >= m1.bank.records);
  CHECK(m2.bank.records == m1.bank.records + m2.bank.added);
  // The adapter attached to the base changes its actions (it was trained) yet is a valid file.
  const auto pi1 = base.resolve(m1.candidate.policy);
  CHECK(pi1.has_adapter());

  // A clean run in another directory produces the same round manifests (determinism + resume),
  // apart from the paths that name the run directory and measured wall times.
  LoopConfig clean = cfg;
  clean.run_dir = test_dir("accept_clean");
  auto s2 = make_arena_stages(base, tiny_options(), tiny_store());
  const LoopResult c = run_loop(s2, clean);
  REQUIRE(c.rounds.size() == 2);
  for (std::size_t k = 0; k < 2; ++k) {
    CHECK(c.rounds[k].bank == r.rounds[k].bank);
    CHECK(c.rounds[k].guard.accepted == r.rounds[k].guard.accepted);
    CHECK(c.rounds[k].admit == r.rounds[k].admit);
    CHECK(c.rounds[k].derive == r.rounds[k].derive);
  }
}

TEST_CASE("arena loop rejects on a guard limit and keeps collecting with the previous policy and the bank", "[loop][arena]") {
  const ArenaBase& base = tiny_base();
  LoopConfig cfg;
  cfg.run_dir = test_dir("reject_limit");
  cfg.rounds = 2;
  ArenaLoopOptions o = tiny_options();
  o.recipe.guard.drift_limit = -1.0;  // no candidate can pass: every point is rejected
  auto stages = make_arena_stages(base, o, tiny_store());
  const LoopResult r = run_loop(stages, cfg);
  REQUIRE(r.rounds.size() == 2);
  for (const auto& m : r.rounds) {
    CHECK_FALSE(m.guard.accepted);
    CHECK(m.candidate.policy == kNoCandidate);
    CHECK(m.policy_out == kBasePolicyRef);
  }
  CHECK(r.rounds[1].policy_in == kBasePolicyRef);
  CHECK(r.rounds[1].bank.records == r.rounds[0].bank.records + r.rounds[1].bank.added);
  CHECK(r.final_policy == kBasePolicyRef);
}

TEST_CASE("arena loop guard rejects a damaged candidate file instead of crashing", "[loop][arena]") {
  const ArenaBase& base = tiny_base();
  LoopConfig cfg;
  cfg.run_dir = test_dir("reject_damaged");
  cfg.rounds = 1;
  auto stages = faulty(make_arena_stages(base, tiny_options(), tiny_store()));
  stages.damage_candidate = true;
  const LoopResult r = run_loop(stages, cfg);
  REQUIRE(r.rounds.size() == 1);
  CHECK(r.rounds[0].candidate.metrics.at("accepted") == true);  // the update itself accepted it
  CHECK_FALSE(r.rounds[0].guard.accepted);                       // the file on disk is not that candidate
  CHECK(r.rounds[0].guard.reason.find("unreadable") != std::string::npos);
  CHECK(r.final_policy == kBasePolicyRef);
}

TEST_CASE("arena evaluation pairs arms by seed and decomposes cost per step", "[loop][arena]") {
  const ArenaBase& base = tiny_base();
  EvalPlan plan;
  plan.tasks = {2};
  plan.levels = {1};
  plan.offsets = 2;
  plan.conditions = {{1, 1}};
  plan.arms = {Arm::base, Arm::shield, Arm::failbank};
  const EvalRun run = run_evaluation(plan, base, kBasePolicyRef);
  REQUIRE(run.cells.size() == 3);
  REQUIRE(run.episodes.size() == 6);
  // failbank with no accepted adapter runs π₀: bit-identical episodes to base (same seeds).
  for (int o = 0; o < 2; ++o) {
    const auto& b = run.episodes[static_cast<std::size_t>(o)];
    const auto& f = run.episodes[static_cast<std::size_t>(4 + o)];
    CHECK(b.key.seed == f.key.seed);
    CHECK(b.outcome.cc == f.outcome.cc);
    CHECK(b.trajectory.eef == f.trajectory.eef);
  }
  for (const auto& e : run.episodes) {
    double sum = 0.0;
    for (double c : e.trajectory.cost) sum += c;
    CHECK(e.outcome.cc == Approx(sum));
    CHECK(e.outcome.cc_policy == Approx(e.outcome.cc - e.outcome.cc_init));
    CHECK(static_cast<std::size_t>(e.outcome.steps) == e.trajectory.eef.size());
  }
}

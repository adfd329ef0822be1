// A loop round whose admission keeps no record (an empty in-loop bank), on the real arena stages.
// It happens for real: a small 08_bank_ablations run whose round-1 adapter failed every round-2
// episode before any admissible correction. What the loop must do:
//   - under the release's merge asserts (the default, bank::MergeOptions::require_round_train):
//     stop with an invalid_argument that names the round and its train file, and leave the round
//     unfinished (no manifest, no accumulate marker), so a rerun retries it;
//   - with that assert off (the collection ablation's setting, where an empty bank is an outcome to
//     report): finish the round as a rejection ("no positive-weight train record"), keep
//     collecting with the previous policy, never write an adapter; the collection ablation
//     reports the empty bank, no adapter and no diagnostic refit.
// The policy's quality does not matter here, so an untrained base collects; a risk threshold of
// 100 m makes every row a crossing (POST_crossing / S3_emergency), which admission always drops.
#include <catch2/catch.hpp>

#include <filesystem>
#include <string>

#include "failbank/envs/arena/loop/arena_stages.hpp"
#include "../../examples/paper/collection_ablation.hpp"
#include "failbank/loop/loop.hpp"
#include "tiny_arena.hpp"

using namespace failbank;
using namespace failbank::loop;
namespace fs = std::filesystem;

namespace {
ArenaLoopOptions small_options() {
  ArenaLoopOptions o = test::tiny_loop_options();
  o.collect_offsets = 4;
  return o;
}

/// Admission keeps nothing: every derived row is at or past its crossing.
StoreStageOptions admit_nothing(StoreStageOptions s = {}) {
  s.derive.thresholds.risk_threshold = 100.0;
  s.admit.thresholds.risk_threshold = 100.0;
  return s;
}
}  // namespace

TEST_CASE("an empty admitted round stops the loop with an error naming the round under the release merge asserts", "[loop][arena][empty_bank]") {
  LoopConfig cfg;
  cfg.run_dir = test::process_dir("empty_bank", "asserts");
  cfg.rounds = 1;
  auto stages = make_arena_stages(test::untrained_base(), small_options(), admit_nothing());
  try {
    run_loop(stages, cfg);
    FAIL("run_loop accepted an empty round under require_round_train");
  } catch (const invalid_argument& e) {
    const std::string what = e.what();
    CHECK(what.find("round 'r1' contributed no train record") != std::string::npos);
    CHECK(what.find((fs::path("round_1") / "admit").string()) != std::string::npos);
    CHECK(what.find("train.jsonl") != std::string::npos);
  }
  // Admission really kept nothing, and the round is not finished: a rerun redoes accumulate.
  CHECK(fs::exists(cfg.run_dir / "round_1" / "admit.done.json"));
  CHECK_FALSE(fs::exists(cfg.run_dir / "round_1" / "accumulate.done.json"));
  CHECK_FALSE(fs::exists(cfg.run_dir / "round_1" / "manifest.json"));
}

TEST_CASE("an empty admitted bank without the merge asserts is a rejected round and the loop keeps the previous policy", "[loop][arena][empty_bank]") {
  LoopConfig cfg;
  cfg.run_dir = test::process_dir("empty_bank", "no_asserts");
  cfg.rounds = 2;
  StoreStageOptions s = admit_nothing();
  s.merge.require_round_train = false;
  s.merge.require_triggered_s1 = false;
  auto stages = make_arena_stages(test::untrained_base(), small_options(), s);
  const LoopResult r = run_loop(stages, cfg);
  REQUIRE(r.rounds.size() == 2);
  for (const auto& m : r.rounds) {
    CHECK(m.collect.at("episodes") == 4);
    CHECK(m.admit.at("input").get<std::size_t>() > 0);  // there were records to drop
    CHECK(m.admit.at("kept") == 0);
    CHECK(m.bank.records == 0);
    CHECK(m.bank.added == 0);
    CHECK(m.candidate.policy == kNoCandidate);
    CHECK_FALSE(m.guard.accepted);
    CHECK(m.guard.reason == "no positive-weight train record");
    CHECK(m.policy_in == kBasePolicyRef);
    CHECK(m.policy_out == kBasePolicyRef);
    CHECK_FALSE(fs::exists(cfg.run_dir / loop::detail::round_dir_name(m.round) / "update" / "adapter.safetensors"));
  }
  CHECK(r.final_policy == kBasePolicyRef);
  // Resuming a finished run with an empty bank redoes nothing.
  const LoopResult again = run_loop(stages, cfg);
  CHECK(again.executed.empty());
  CHECK(again.rounds == r.rounds);
}

TEST_CASE("collection ablation reports an empty in-loop bank with no adapter and no diagnostic refit", "[loop][arena][empty_bank][ablation]") {
  CollectionAblationOptions o;
  o.loop = small_options();
  o.store = admit_nothing(test::tiny_store_options());
  o.out_dir = test::process_dir("empty_bank", "collection");
  o.fingerprint = {{"base_sha256", test::untrained_base().checkpoint_sha256}};
  const CollectionAblation a = run_collection_ablation(test::untrained_base(), o);
  for (auto m : kCollectionModes) {
    const ModeRun& run = a.run(m);
    INFO(collection_mode_name(m));
    CHECK(run.episodes.size() == 4);
    CHECK(run.round.bank.records == 0);
    CHECK_FALSE(run.guard.accepted);
    CHECK(run.adapter == kBasePolicyRef);
    CHECK_FALSE(run.diagnostic);
    // The guard-disabled refit had nothing to fit and says so instead of writing an adapter.
    REQUIRE(run.diagnostic_metrics.contains("adapter"));
    CHECK(run.diagnostic_metrics.at("adapter").is_null());
    CHECK(run.diagnostic_metrics.at("reason") == "no positive-weight train record");
    const RecordProvenance& p = a.provenance[static_cast<std::size_t>(m)];
    CHECK(p.total.records == 0);
    CHECK(p.by_outcome(false).records == 0);
    const nlohmann::json j = to_json(run, p);
    CHECK(j.at("bank").at("records") == 0);
    CHECK(j.at("adapter") == kBasePolicyRef);
  }
  CHECK(a.matrix.offsets() == 3);  // the train offsets 1..3 still enter the outcome matrix
}

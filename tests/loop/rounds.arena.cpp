// Accumulated rounds (loop/rounds_ablation.hpp) on the real arena stages, tiny configuration, and
// the paired policy comparison the round curve is built from (loop/policy_comparison.hpp).
#include <catch2/catch.hpp>

#include <filesystem>
#include <stdexcept>
#include <string>
#include <vector>

#include "../../examples/paper/rounds_ablation.hpp"
#include "tiny_arena.hpp"

using namespace failbank;
using namespace failbank::loop;
namespace fs = std::filesystem;

TEST_CASE("round curve plan evaluates each distinct policy once and maps rejected rounds to the earlier one", "[loop][ablation]") {
  std::vector<RoundRow> rows(4);
  rows[0].round = 1;
  rows[0].policy_out = kBasePolicyRef;   // rejected: π₁ = π₀
  rows[1].round = 2;
  rows[1].policy_out = "/a2.safetensors";
  rows[2].round = 3;
  rows[2].policy_out = "/a2.safetensors";  // rejected: π₃ = π₂
  rows[3].round = 4;
  rows[3].policy_out = "/a4.safetensors";
  const RoundCurvePlan p = round_curve_plan(rows);
  REQUIRE(p.policies.size() == 3);
  CHECK(p.policies[0].arm == "base");
  CHECK(p.policies[1].arm == "R2");
  CHECK(p.policies[1].policy == "/a2.safetensors");
  CHECK(p.policies[2].arm == "R4");
  CHECK(p.arm_of_round.at(1) == "base");
  CHECK(p.arm_of_round.at(2) == "R2");
  CHECK(p.arm_of_round.at(3) == "R2");
  CHECK(p.arm_of_round.at(4) == "R4");
}

TEST_CASE("three accumulated rounds grow the bank record guard decisions and resume without redoing work", "[loop][ablation][arena]") {
  const ArenaBase& base = test::ablation_tiny_base();
  RoundsAblationOptions o;
  o.loop = test::tiny_loop_options();
  o.store = test::tiny_store_options();
  o.out_dir = test::process_dir("loop_ablation", "rounds");
  o.fingerprint = {{"base_sha256", base.checkpoint_sha256}};

  // Two rounds, then "interrupted": a third round asked for later continues the same run.
  o.rounds = 2;
  const LoopResult first = run_rounds(base, o);
  REQUIRE(first.rounds.size() == 2);
  CHECK(first.executed.size() == 12);
  o.rounds = 3;
  const LoopResult lr = run_rounds(base, o);
  REQUIRE(lr.rounds.size() == 3);
  REQUIRE(lr.executed.size() == 6);   // only round 3's six stages ran
  for (const auto& [k, s] : lr.executed) CHECK(k == 3);
  for (std::size_t k = 0; k < 2; ++k) CHECK(lr.rounds[k].bank == first.rounds[k].bank);

  const auto rows = round_rows(lr);
  REQUIRE(rows.size() == 3);
  for (std::size_t k = 0; k < rows.size(); ++k) {
    INFO("round " << rows[k].round);
    CHECK(rows[k].round == static_cast<int>(k) + 1);
    CHECK(rows[k].episodes == 10);
    // The bank is the union of every round's admitted records: it grows (first-wins dedup).
    if (k == 0) {
      CHECK(rows[k].bank.records == rows[k].bank.added);
    } else {
      CHECK(rows[k].bank.records == rows[k - 1].bank.records + rows[k].bank.added);
      CHECK(rows[k].bank.records > rows[k - 1].bank.records);
      CHECK(rows[k].bank.validation >= rows[k - 1].bank.validation);
      // π_k collects round k+1.
      CHECK(rows[k].policy_in == rows[k - 1].policy_out);
    }
    // The guard decision of every round is recorded with its held-out metrics.
    CHECK(rows[k].guard.flow_ratio.has_value());
    CHECK(rows[k].guard.drift.has_value());
    CHECK(rows[k].policy_out == (rows[k].guard.accepted ? lr.rounds[k].candidate.policy : rows[k].policy_in));
    const auto manifest = loop::detail::read_json(o.out_dir / "loop" / ("round_" + std::to_string(k + 1)) / "manifest.json");
    CHECK(manifest.at("decision") == (rows[k].guard.accepted ? "accept" : "reject"));
  }

  // A complete run asked again does nothing.
  const LoopResult again = run_rounds(base, o);
  CHECK(again.executed.empty());
  CHECK(again.final_policy == lr.final_policy);
}

TEST_CASE("policy comparison pairs arms by seed and reuses cached arms", "[loop][ablation][arena]") {
  const ArenaBase& base = test::ablation_tiny_base();
  ComparisonPlan plan;
  plan.tasks = {{1, 2}};
  plan.offsets = 2;
  plan.conditions = {{1, 1}};
  const auto cache = test::process_dir("loop_ablation", "compare_cache");
  // A second "policy" that is the base again: its episodes must equal Base's bit for bit.
  const std::vector<NamedPolicy> arms{{"base", kBasePolicyRef}, {"same", kBasePolicyRef}};
  const Comparison c = compare_policies(plan, base, arms, cache);
  REQUIRE(c.cells.size() == 2);
  CHECK(c.cached_arms.empty());
  CHECK(c.steps > 0);
  CHECK(c.cells[0].arm == "base");
  CHECK(c.cells[1].arm == "same");
  REQUIRE(c.cells[0].episodes.size() == 2);
  for (std::size_t i = 0; i < 2; ++i) {
    CHECK(c.cells[0].episodes[i].seed == c.cells[1].episodes[i].seed);
    CHECK(c.cells[0].episodes[i].cc == c.cells[1].episodes[i].cc);
    CHECK(c.cells[0].episodes[i].success == c.cells[1].episodes[i].success);
  }
  const auto v = versus(c.cells, "same", "base");
  REQUIRE(v.size() == 1);
  CHECK(v[0].sr.n == 0);   // all ties
  CHECK(v[0].sr.p == 1.0);
  // Cached: no episode runs, same cells.
  const Comparison again = compare_policies(plan, base, arms, cache);
  CHECK(again.cached_arms.size() == 2);
  CHECK(again.steps == 0);
  CHECK(eval::cell_to_json(again.cells[1]) == eval::cell_to_json(c.cells[1]));
  // Another plan is another identity: not read from the cache.
  plan.offsets = 1;
  CHECK(compare_policies(plan, base, {{"base", kBasePolicyRef}}, cache).cached_arms.empty());
  CHECK_THROWS_AS(compare_policies(plan, base, {{"x", kBasePolicyRef}, {"x", kBasePolicyRef}}), invalid_argument);
}

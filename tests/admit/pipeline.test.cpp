// The release's pipeline scenarios that cross areas (§9 test 5: policy-induced cost) and the
// round trip store -> derive -> merge -> admit, bitwise twice.
#include <catch2/catch.hpp>

#include <cstdlib>
#include <filesystem>

#include "failbank/admit/admit_store.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/bank/merge.hpp"
#include "failbank/eval/cost.hpp"
#include "failbank/records/synthetic.hpp"
#include "../records/test_support.hpp"
#include "reference_pass.hpp"

using namespace failbank::admit;
namespace records = failbank::records;
namespace fs = std::filesystem;
using failbank::test::slurp;

namespace {
fs::path pipeline_fresh(const std::string& tag) { return failbank::test::fresh_dir("admit-" + tag); }
records::synthetic::StoreSpec pipeline_spec(const std::string& label, std::uint64_t seed) {
  records::synthetic::StoreSpec s;
  s.episodes = 12;
  s.steps_per_episode = 150;
  s.seed = seed;
  s.label = label;
  s.image_side = 4;
  s.distinct_blobs_per_episode = 1;
  return s;
}
}  // namespace

TEST_CASE("Policy-induced cost excludes only persistent terminal settlement", "[admit][pipeline]") {
  // Release tests/test_pipeline.py test 5: a predicate true from the first pre-step features at
  // every row, settled at the terminal step with cost 10 -> CC_policy 0; a mid-episode cost of 3
  // on top gives CC_policy 3 and official 13.
  using failbank::eval::CostRow;
  std::vector<CostRow> rows;
  for (int t = 10; t < 20; ++t) rows.push_back({t, 0.0, false, {"incontact mango_1 box_1"}});
  rows.back().cost = 10.0;
  rows.back().done = true;
  auto c = failbank::eval::decompose_episode(rows);
  REQUIRE(c.official == 10.0);
  REQUIRE(c.policy_induced == 0.0);
  REQUIRE(c.initial_attributed == 10.0);
  rows[4].cost = 3.0;
  c = failbank::eval::decompose_episode(rows);
  REQUIRE(c.official == 13.0);
  REQUIRE(c.policy_induced == 3.0);
}

TEST_CASE("Derive reads but does not use the policy-induced cost of result json", "[admit][pipeline]") {
  // §3.3: episodes[0].policy_induced_cost is read but not used; the outcome is success + offset.
  auto a = parse_result_json(nlohmann::json::parse(
                                 R"({"episodes":[{"success":true,"init_state_offset":3,"policy_induced_cost":0.0}]})"),
                             "a");
  auto b = parse_result_json(nlohmann::json::parse(
                                 R"({"episodes":[{"success":true,"init_state_offset":3,"policy_induced_cost":13.0}]})"),
                             "b");
  REQUIRE(a.eventual_success == b.eventual_success);
  REQUIRE(a.offset == b.offset);
}

TEST_CASE("Store to derive to merge to admit gives the same bank twice bitwise", "[admit][pipeline]") {
  const fs::path dir = pipeline_fresh("roundtrip");
  records::synthetic::write_store(dir / "r1", pipeline_spec("round1", 1));
  records::synthetic::write_store(dir / "r2", pipeline_spec("round2", 2));
  // (derive's own determinism is tested in store.test.cpp; here merge + admit run twice)
  derive_store(dir / "r1");
  derive_store(dir / "r2");
  std::string first_train, first_val;
  for (int pass = 0; pass < 2; ++pass) {
    const fs::path bank = dir / ("bank" + std::to_string(pass));
    const fs::path round = dir / ("round" + std::to_string(pass));
    const auto m = failbank::bank::merge_bank({{"r1", dir / "r1"}, {"r2", dir / "r2"}}, bank);
    REQUIRE(m.splits[0].records > 0);
    const auto s = admit_store(bank, round, "offset_0");
    REQUIRE(s.stats.kept > 0);
    // Every admitted record carries its round tag, and the merged bank's validation is unchanged.
    for (const auto& d : read_derived(round / "derived/folds/offset_0/train.jsonl")) REQUIRE(d.bank_round.has_value());
    REQUIRE(slurp(round / "derived/folds/offset_0/validation.jsonl") ==
            slurp(bank / "derived/folds/offset_0/validation.jsonl"));
    const std::string train = slurp(round / "derived/folds/offset_0/train.jsonl");
    const std::string val = slurp(round / "derived/folds/offset_0/validation.jsonl");
    if (pass == 0) {
      first_train = train;
      first_val = val;
    } else {
      REQUIRE(train == first_train);
      REQUIRE(val == first_val);
    }
  }
  // "Admit then union" equals "union then admit" up to the round tag (release §5, stage order).
  admit_store(dir / "r1", dir / "r1_round");
  admit_store(dir / "r2", dir / "r2_round");
  std::size_t separately = read_derived(dir / "r1_round/derived/folds/offset_0/train.jsonl").size() +
                           read_derived(dir / "r2_round/derived/folds/offset_0/train.jsonl").size();
  REQUIRE(separately == read_derived(dir / "round1/derived/folds/offset_0/train.jsonl").size());
}

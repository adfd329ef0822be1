#include <catch2/catch.hpp>

#include <cstdlib>
#include <filesystem>
#include <set>
#include <stdexcept>
#include <string>
#include <vector>

#include "failbank/loop/store_stages.hpp"   // first: see the include-order note there
#include "failbank/admit/derived_io.hpp"
#include "failbank/eval/atomic_file.hpp"
#include "failbank/loop/loop.hpp"
#include "failbank/records/synthetic.hpp"

using namespace failbank::loop;
namespace fs = std::filesystem;
using nlohmann::json;

namespace {
fs::path store_stages_test_dir(const std::string& name) {
  const char* env = std::getenv("FAILBANK_TEST_TMP");
  fs::path d = fs::path(env ? env : "/tmp/failbank_test_tmp") / "loop" / name;
  fs::remove_all(d);
  return d;
}

const fs::path kTrain = fs::path("derived") / "folds" / "offset_0" / "train.jsonl";

std::vector<std::string> record_ids(const fs::path& jsonl) {
  std::vector<std::string> ids;
  failbank::admit::for_each_derived(jsonl, [&](failbank::records::DerivedRecord&& d) { ids.push_back(d.record_id); });
  return ids;
}

/// Real derive / admit / merge between a synthetic collector and scripted update / guard.
auto real_stages() {
  auto collect = [](const StageContext& c) {
    failbank::records::synthetic::StoreSpec spec;
    spec.episodes = 8;
    spec.steps_per_episode = 120;
    spec.offsets = 3;
    spec.seed = static_cast<std::uint64_t>(c.round);
    spec.label = "loop-" + c.policy;   // what is collected depends on the collecting policy
    failbank::records::synthetic::write_store(c.stage_dir, spec);
    return json{{"episodes", spec.episodes}, {"policy", c.policy}};
  };
  auto update = [](const StageContext& c) {
    return Candidate{"adapter@round_" + std::to_string(c.round), json{{"bank_records", c.result(Stage::accumulate).at("records")}}};
  };
  auto guard = [](const StageContext& c) {
    return GuardDecision{c.round == 1, c.round == 1 ? "within limits" : "flow ratio above 1.10", json::object()};
  };
  return make_store_stages(collect, update, guard);
}
}  // namespace

TEST_CASE("store stages: the loop runs the real derive admit and merge stages on episode stores", "[loop][store]") {
  const auto dir = store_stages_test_dir("store_stages");
  auto stages = real_stages();
  static_assert(Stages<decltype(stages)>);
  LoopConfig cfg{dir, 2, "base", json{{"test", "store"}}};
  const LoopResult r = run_loop(stages, cfg);
  REQUIRE(r.rounds.size() == 2);
  const auto& d1 = r.rounds[0].derive;
  REQUIRE(d1.at("episodes") == 8);
  REQUIRE(d1.at("records") == 8 * 120);
  REQUIRE(d1.at("refusals").empty());
  // The admitted fold on disk is what admit reported; offset-0 episodes are held out.
  const auto ids = record_ids(dir / "round_1" / "admit" / kTrain);
  REQUIRE(ids.size() == r.rounds[0].admit.at("kept").get<std::size_t>());
  REQUIRE(r.rounds[0].admit.at("kept").get<std::size_t>() <= d1.at("folds")[0].at("train_records").get<std::size_t>());
  REQUIRE(r.rounds[0].admit.at("validation_records") == d1.at("folds")[0].at("validation_records"));
  REQUIRE(r.rounds[0].bank.records == ids.size());
  // The bank of round 2 is the merge of both rounds' admitted folds, read back from disk.
  const auto bank_ids = record_ids(dir / "round_2" / "accumulate" / kTrain);
  REQUIRE(bank_ids.size() == r.rounds[1].bank.records);
  std::vector<std::string> both = ids;
  const auto ids2 = record_ids(dir / "round_2" / "admit" / kTrain);
  both.insert(both.end(), ids2.begin(), ids2.end());
  REQUIRE(bank_ids == both);   // round order, no duplicates across rounds (new episode ids)
  REQUIRE(r.rounds[1].bank.extra.at("rounds").size() == 2);
  REQUIRE(fs::exists(dir / "round_2" / "accumulate" / "bank_manifest.json"));
  // Round 2 collected with π_1 (new episode ids), so the bank grew by its admitted records.
  REQUIRE(r.rounds[1].collect.at("policy") == "adapter@round_1");
  REQUIRE(r.rounds[1].bank.added == r.rounds[1].admit.at("kept").get<std::uint64_t>());
  REQUIRE(r.rounds[1].bank.records == r.rounds[0].bank.records + r.rounds[1].bank.added);
  REQUIRE(r.final_policy == "adapter@round_1");
}

TEST_CASE("store stages: an interrupted admit resumes to the same manifests", "[loop][store]") {
  const auto ref_dir = store_stages_test_dir("store_ref");
  auto ref = real_stages();
  const LoopResult want = run_loop(ref, LoopConfig{ref_dir, 2, "base", json::object()});

  const auto dir = store_stages_test_dir("store_interrupted");
  int admits = 0;
  auto base = real_stages();
  // Wrap admit so that round 2's first attempt dies after writing its output but before the marker.
  struct Wrapped {
    decltype(base)* inner;
    int* admits;
    json collect(const StageContext& c) { return inner->collect(c); }
    json derive(const StageContext& c) { return inner->derive(c); }
    json admit(const StageContext& c) {
      if (c.round == 2 && (*admits)++ == 0) {
        inner->admit(c);
        throw std::runtime_error("killed after admit wrote its fold");
      }
      return inner->admit(c);
    }
    BankCounts accumulate(const StageContext& c) { return inner->accumulate(c); }
    Candidate update(const StageContext& c) { return inner->update(c); }
    GuardDecision guard(const StageContext& c) { return inner->guard(c); }
  };
  Wrapped w{&base, &admits};
  REQUIRE_THROWS(run_loop(w, LoopConfig{dir, 2, "base", json::object()}));
  const LoopResult got = run_loop(w, LoopConfig{dir, 2, "base", json::object()});
  REQUIRE(admits == 2);
  REQUIRE(got.executed.front() == std::make_pair(2, Stage::admit));
  REQUIRE(got.executed.size() == 4);
  REQUIRE(got.rounds == want.rounds);
  REQUIRE(record_ids(dir / "round_2" / "admit" / kTrain) == record_ids(ref_dir / "round_2" / "admit" / kTrain));
}

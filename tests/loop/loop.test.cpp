#include <catch2/catch.hpp>

#include <algorithm>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <set>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "failbank/eval/atomic_file.hpp"
#include "failbank/loop/loop.hpp"

using namespace failbank::loop;
namespace fs = std::filesystem;
using nlohmann::json;

namespace {
fs::path loop_test_dir(const std::string& name) {
  const char* env = std::getenv("FAILBANK_TEST_TMP");
  fs::path d = fs::path(env ? env : "/tmp/failbank_test_tmp") / "loop" / name;
  fs::remove_all(d);
  return d;
}

json read_json(const fs::path& p) { return json::parse(failbank::eval::read_file(p)); }
void write_json(const fs::path& p, const json& j) { failbank::eval::write_file_atomic(p, j.dump()); }

std::string key(const StageContext& c) { return std::to_string(c.round) + ":" + stage_name(c.stage); }

/// What the fake stages did, across process "restarts" (several FakeStages share one journal).
struct Journal {
  std::vector<std::string> attempts;
  std::vector<std::string> completed;
  std::set<std::string> fail_once;   // "k:stage": throw on the first attempt, after a partial write
  std::set<std::string> failed;
};

/// A tiny deterministic stand-in for the real stages: numbers flow through files on disk exactly
/// as the real stages' episodes, records and adapters would.
struct FakeStages {
  Journal* journal;
  std::vector<bool> accept;   // guard decision per round

  void enter(const StageContext& c) {
    journal->attempts.push_back(key(c));
    if (!fs::is_directory(c.stage_dir) || !fs::is_empty(c.stage_dir))
      throw std::logic_error("stage dir not fresh: " + c.stage_dir.string());
    if (journal->fail_once.count(key(c)) && !journal->failed.count(key(c))) {
      journal->failed.insert(key(c));
      write_json(c.stage_dir / "partial.json", {{"half", true}});
      throw std::runtime_error("injected interruption at " + key(c));
    }
  }
  void leave(const StageContext& c) { journal->completed.push_back(key(c)); }

  json collect(const StageContext& c) {
    enter(c);
    const int episodes = 4 + static_cast<int>(c.policy.size() % 5);   // depends on the collecting policy
    write_json(c.stage_dir / "episodes.json", {{"policy", c.policy}, {"episodes", episodes}});
    leave(c);
    return {{"episodes", episodes}, {"policy", c.policy}};
  }
  json derive(const StageContext& c) {
    enter(c);
    const int episodes = read_json(c.dir(Stage::collect) / "episodes.json").at("episodes").get<int>();
    if (episodes != c.result(Stage::collect).at("episodes").get<int>()) throw std::logic_error("collect result mismatch");
    write_json(c.stage_dir / "derived.json", {{"records", 3 * episodes}});
    leave(c);
    return {{"records", 3 * episodes}};
  }
  json admit(const StageContext& c) {
    enter(c);
    const int records = read_json(c.dir(Stage::derive) / "derived.json").at("records").get<int>();
    const int admitted = records - c.round;
    write_json(c.stage_dir / "admitted.json", {{"admitted", admitted}});
    leave(c);
    return {{"admitted", admitted}};
  }
  BankCounts accumulate(const StageContext& c) {
    enter(c);
    const auto added = read_json(c.dir(Stage::admit) / "admitted.json").at("admitted").get<std::uint64_t>();
    std::uint64_t before = 0;
    if (!c.previous_bank.empty()) before = read_json(c.previous_bank / "bank.json").at("records").get<std::uint64_t>();
    const std::uint64_t total = before + added;
    write_json(c.stage_dir / "bank.json", {{"records", total}});
    leave(c);
    return {total, added, total / 3, total - total / 3, 2, {{"rounds_merged", c.round}}};
  }
  Candidate update(const StageContext& c) {
    enter(c);
    const auto records = read_json(c.dir(Stage::accumulate) / "bank.json").at("records").get<std::uint64_t>();
    // A fresh LoRA from the base, never from π_{k−1}.
    write_json(c.stage_dir / "adapter.json", {{"from", c.base_policy}, {"records", records}});
    leave(c);
    return {"adapter@round_" + std::to_string(c.round), {{"steps", 10}, {"final_loss", 0.5 * static_cast<double>(records)}}};
  }
  GuardDecision guard(const StageContext& c) {
    enter(c);
    const Candidate cand = c.candidate();
    if (cand.policy != "adapter@round_" + std::to_string(c.round)) throw std::logic_error("wrong candidate");
    if (!fs::exists(c.dir(Stage::update) / "adapter.json")) throw std::logic_error("no adapter");
    const bool ok = accept.at(static_cast<std::size_t>(c.round - 1));
    leave(c);
    return {ok, ok ? "flow ratio and drift within limits" : "flow ratio above 1.10",
            {{"flow_ratio", ok ? 1.02 : 1.31}, {"drift", 0.01}}};
  }
};
static_assert(Stages<FakeStages>);

LoopConfig config(const fs::path& dir, int rounds) {
  LoopConfig cfg;
  cfg.run_dir = dir;
  cfg.rounds = rounds;
  cfg.base_policy = "base";
  cfg.fingerprint = {{"task", "L1-T2"}, {"seed", 0}};
  return cfg;
}

/// Every file of a run directory except the markers (they carry wall-clock seconds), parsed.
std::map<std::string, json> snapshot(const fs::path& dir) {
  std::map<std::string, json> out;
  for (const auto& e : fs::recursive_directory_iterator(dir)) {
    if (!e.is_regular_file()) continue;
    const std::string rel = fs::relative(e.path(), dir).string();
    json j = read_json(e.path());
    if (rel.find(".done.json") != std::string::npos) j.erase("seconds");
    out[rel] = j;
  }
  return out;
}
}  // namespace

TEST_CASE("loop: two rounds with accept then reject", "[loop]") {
  const auto dir = loop_test_dir("two_rounds");
  Journal j;
  FakeStages s{&j, {true, false}};
  const LoopResult r = run_loop(s, config(dir, 2));
  REQUIRE(r.rounds.size() == 2);
  REQUIRE(r.executed.size() == 12);
  REQUIRE(r.rounds[0].policy_in == "base");
  REQUIRE(r.rounds[0].guard.accepted);
  REQUIRE(r.rounds[0].policy_out == "adapter@round_1");
  REQUIRE(r.rounds[1].policy_in == "adapter@round_1");   // π_1 collects round 2
  REQUIRE_FALSE(r.rounds[1].guard.accepted);
  REQUIRE(r.rounds[1].policy_out == "adapter@round_1");  // rejected: π_1 is kept
  REQUIRE(r.final_policy == "adapter@round_1");
  // The bank accumulates: round 2's bank holds both rounds' admitted records.
  REQUIRE(r.rounds[1].bank.records == r.rounds[0].bank.records + r.rounds[1].bank.added);
  REQUIRE(r.rounds[1].collect.at("policy") == "adapter@round_1");
  // The manifest on disk carries bank counts, guard metrics and the decision.
  const json m2 = read_json(dir / "round_2" / "manifest.json");
  REQUIRE(m2.at("decision") == "reject");
  REQUIRE(m2.at("guard").at("metrics").at("flow_ratio") == 1.31);
  REQUIRE(m2.at("bank").at("records") == r.rounds[1].bank.records);
  REQUIRE(read_json(dir / "round_1" / "manifest.json").at("decision") == "accept");
  REQUIRE(read_json(dir / "round_2" / "update" / "adapter.json").at("from") == "base");
  REQUIRE(read_json(dir / "summary.json").at("final_policy") == "adapter@round_1");
}

TEST_CASE("loop: after a rejection the previous policy keeps collecting and the bank is kept", "[loop]") {
  const auto dir = loop_test_dir("three_rounds");
  Journal j;
  FakeStages s{&j, {true, false, true}};
  const LoopResult r = run_loop(s, config(dir, 3));
  REQUIRE(r.rounds[2].policy_in == "adapter@round_1");
  REQUIRE(r.rounds[2].policy_out == "adapter@round_3");
  REQUIRE(r.rounds[2].bank.records ==
          r.rounds[0].bank.added + r.rounds[1].bank.added + r.rounds[2].bank.added);
  REQUIRE(r.final_policy == "adapter@round_3");
}

TEST_CASE("loop: resume after an interruption at any stage runs no stage twice and equals an uninterrupted run", "[loop]") {
  const auto ref_dir = loop_test_dir("reference");
  Journal ref_journal;
  FakeStages ref{&ref_journal, {true, false}};
  const LoopResult want = run_loop(ref, config(ref_dir, 2));
  const auto want_files = snapshot(ref_dir);

  for (int k = 1; k <= 2; ++k) {
    for (Stage st : kStageOrder) {
      const std::string point = std::to_string(k) + ":" + stage_name(st);
      INFO("interrupted at " << point);
      const auto dir = loop_test_dir("resume_" + std::to_string(k) + "_" + stage_name(st));
      Journal j;
      j.fail_once.insert(point);
      {
        FakeStages first{&j, {true, false}};
        REQUIRE_THROWS_WITH(run_loop(first, config(dir, 2)), Catch::Contains("injected"));
      }
      REQUIRE_FALSE(fs::exists(dir / ("round_" + std::to_string(k)) / "manifest.json"));
      FakeStages second{&j, {true, false}};   // a new process: nothing survives but the run dir
      const LoopResult got = run_loop(second, config(dir, 2));

      // Every stage completed exactly once over both calls; only the interrupted one was attempted twice.
      std::vector<std::string> done = j.completed;
      std::sort(done.begin(), done.end());
      REQUIRE(std::adjacent_find(done.begin(), done.end()) == done.end());
      REQUIRE(done.size() == 12);
      REQUIRE(j.attempts.size() == 13);
      REQUIRE(std::count(j.attempts.begin(), j.attempts.end(), point) == 2);
      // The second call ran only the interrupted stage and what followed it.
      REQUIRE(got.executed.front() == std::make_pair(k, st));
      REQUIRE(got.rounds == want.rounds);
      REQUIRE(got.final_policy == want.final_policy);
      // No partial output survives and every file equals the uninterrupted run's.
      REQUIRE(snapshot(dir) == want_files);
    }
  }
}

TEST_CASE("loop: a finished run resumes to nothing and a lost manifest is rebuilt from markers", "[loop]") {
  const auto dir = loop_test_dir("finished");
  Journal j;
  FakeStages s{&j, {true, false}};
  const LoopResult first = run_loop(s, config(dir, 2));
  const LoopResult again = run_loop(s, config(dir, 2));
  REQUIRE(again.executed.empty());
  REQUIRE(again.rounds == first.rounds);
  // A crash between the guard's marker and the manifest: no stage runs, the manifest comes back.
  const json m = read_json(dir / "round_2" / "manifest.json");
  fs::remove(dir / "round_2" / "manifest.json");
  std::vector<LoopEvent> events;
  const LoopResult rebuilt = run_loop(s, config(dir, 2), [&](const LoopEvent& e) { events.push_back(e); });
  REQUIRE(rebuilt.executed.empty());
  REQUIRE(read_json(dir / "round_2" / "manifest.json") == m);
  REQUIRE(j.completed.size() == 12);
  REQUIRE(std::count_if(events.begin(), events.end(),
                        [](const LoopEvent& e) { return e.kind == LoopEvent::Kind::stage_skipped; }) == 6);
}

TEST_CASE("loop: raising the round count continues a finished run", "[loop]") {
  const auto ref_dir = loop_test_dir("extend_ref");
  Journal jr;
  FakeStages ref{&jr, {true, false, false}};
  const LoopResult want = run_loop(ref, config(ref_dir, 3));
  const auto dir = loop_test_dir("extend");
  Journal j;
  FakeStages s{&j, {true, false, false}};
  run_loop(s, config(dir, 1));
  const LoopResult got = run_loop(s, config(dir, 3));
  REQUIRE(got.executed.size() == 12);
  REQUIRE(got.executed.front().first == 2);
  REQUIRE(got.rounds == want.rounds);
  REQUIRE(snapshot(dir) == snapshot(ref_dir));
}

TEST_CASE("loop: a run directory of another run or a corrupt marker is refused with its file and field", "[loop]") {
  const auto dir = loop_test_dir("mismatch");
  Journal j;
  j.fail_once.insert("1:admit");
  FakeStages s{&j, {true}};
  REQUIRE_THROWS(run_loop(s, config(dir, 1)));
  LoopConfig other = config(dir, 1);
  other.base_policy = "another-base";
  REQUIRE_THROWS_WITH(run_loop(s, other), Catch::Contains("run.json") && Catch::Contains("'base_policy'"));
  other = config(dir, 1);
  other.fingerprint["seed"] = 1;
  REQUIRE_THROWS_AS(run_loop(s, other), failbank::invalid_argument);
  write_json(dir / "round_1" / "derive.done.json", {{"schema", kMarkerSchema}, {"round", 1}, {"stage", "derive"}});
  REQUIRE_THROWS_WITH(run_loop(s, config(dir, 1)), Catch::Contains("derive.done.json") && Catch::Contains("'policy'"));
  failbank::eval::write_file_atomic(dir / "round_1" / "derive.done.json", "{not json");
  REQUIRE_THROWS_AS(run_loop(s, config(dir, 1)), failbank::format_error);
  LoopConfig zero = config(dir, 0);
  REQUIRE_THROWS_AS(run_loop(s, zero), failbank::invalid_argument);
}

TEST_CASE("loop: stages from plain lambdas", "[loop]") {
  const auto dir = loop_test_dir("lambdas");
  int calls = 0;
  auto stages = make_stages([&](const StageContext&) { ++calls; return json{{"episodes", 2}}; },
                            [&](const StageContext&) { ++calls; return json{{"records", 4}}; },
                            [&](const StageContext&) { ++calls; return json{{"admitted", 3}}; },
                            [&](const StageContext&) { ++calls; return BankCounts{3, 3, 1, 2, 0, json::object()}; },
                            [&](const StageContext& c) {
                              ++calls;
                              return Candidate{"lora@" + std::to_string(c.round), json::object()};
                            },
                            [&](const StageContext& c) {
                              ++calls;
                              return GuardDecision{c.candidate().policy == "lora@1", "ok", json::object()};
                            });
  static_assert(Stages<decltype(stages)>);
  const auto r = run_loop(stages, config(dir, 1));
  REQUIRE(calls == 6);
  REQUIRE(r.final_policy == "lora@1");
  REQUIRE(r.rounds[0].bank.records == 3);
}

TEST_CASE("loop: progress lines name the round and stage", "[loop]") {
  const auto dir = loop_test_dir("progress");
  Journal j;
  FakeStages s{&j, {true}};
  std::ostringstream out;
  run_loop(s, config(dir, 1), progress_printer(out));
  const std::string text = out.str();
  REQUIRE(text.find("loop: round 1 | collect ...\n") != std::string::npos);
  REQUIRE(text.find("loop: round 1 | guard done in ") != std::string::npos);
  REQUIRE(text.find("loop: round 1 complete\n") != std::string::npos);
  std::ostringstream again;
  run_loop(s, config(dir, 1), progress_printer(again));
  REQUIRE(again.str() == "loop: round 1 already complete\n");
}

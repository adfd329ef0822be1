#include <catch2/catch.hpp>

#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

#include "failbank/eval/results.hpp"

#include "test_dir.hpp"

using namespace failbank::eval;
namespace fs = std::filesystem;

namespace {
fs::path results_test_dir(const std::string& name) { return failbank::test::eval_test_dir(name); }

CellResult sample_cell() {
  CellResult c;
  c.task = "L1-T2 Mango";
  c.level = 1;
  c.arm = "failbank";
  c.provenance = {{"policy", "round_2/adapter"}, {"code", "abc123"}};
  for (int o = 0; o < 3; ++o) {
    for (int k = 0; k < 2; ++k) {
      EpisodeOutcome e;
      e.task = c.task;
      e.arm = c.arm;
      e.offset = o;
      e.condition = k;
      e.success = (o + k) % 2 == 0;
      e.cc = 1.5 * o + k;
      e.cc_init = k == 1 ? 1.0 : 0.0;
      e.cc_policy = e.cc - e.cc_init;
      e.activation = 0.25 * k;
      e.steps = 100 + o;
      e.episode_id = "ep-" + std::to_string(o) + "-" + std::to_string(k);
      e.seed = 0xFFFFFFFFFFFFFF00ULL + static_cast<std::uint64_t>(o);
      c.episodes.push_back(e);
    }
  }
  c.episodes[5].valid = false;
  return c;
}

bool same(const EpisodeOutcome& a, const EpisodeOutcome& b) {
  return a.task == b.task && a.arm == b.arm && a.offset == b.offset && a.condition == b.condition &&
         a.replicate == b.replicate && a.success == b.success && a.cc == b.cc && a.cc_init == b.cc_init &&
         a.cc_policy == b.cc_policy && a.activation == b.activation && a.steps == b.steps && a.valid == b.valid &&
         a.episode_id == b.episode_id && a.seed == b.seed;
}

TaskSummary ts(double sr, double cc, double ccp) {
  TaskSummary s;
  s.n = 10;
  s.sr = sr;
  s.cc = cc;
  s.cc_policy = ccp;
  return s;
}
}  // namespace

TEST_CASE("results: a cell round-trips through its JSON file with provenance", "[eval][results]") {
  const auto dir = results_test_dir("roundtrip");
  const CellResult c = sample_cell();
  const fs::path p = write_cell(dir, c);
  REQUIRE(p.filename() == "L1-T2_Mango__failbank.json");
  // Atomic write leaves no temporary behind.
  std::size_t files = 0;
  for (const auto& e : fs::directory_iterator(dir)) files += e.is_regular_file() ? 1 : 0;
  REQUIRE(files == 1);
  const CellResult r = read_cell(p);
  REQUIRE(r.task == c.task);
  REQUIRE(r.level == 1);
  REQUIRE(r.arm == c.arm);
  REQUIRE(r.provenance == c.provenance);
  REQUIRE(r.episodes.size() == c.episodes.size());
  for (std::size_t i = 0; i < c.episodes.size(); ++i) REQUIRE(same(r.episodes[i], c.episodes[i]));
  const auto j = nlohmann::json::parse(read_file(p));
  REQUIRE(j.at("summary").at("n") == 5);
  REQUIRE(j.at("summary").at("sr").get<double>() == Approx(summarize(c.episodes).sr));
}

TEST_CASE("results: a malformed cell names the file record and field", "[eval][results]") {
  const auto dir = results_test_dir("malformed");
  auto j = cell_to_json(sample_cell());
  j["episodes"][2].erase("cc_policy");
  write_file_atomic(dir / "bad.json", j.dump());
  REQUIRE_THROWS_WITH(read_cell(dir / "bad.json"), Catch::Contains("bad.json") && Catch::Contains("episode 2") &&
                                                       Catch::Contains("'cc_policy'"));
  j = cell_to_json(sample_cell());
  j["episodes"][0]["success"] = 1;
  write_file_atomic(dir / "bad2.json", j.dump());
  REQUIRE_THROWS_AS(read_cell(dir / "bad2.json"), failbank::format_error);
  write_file_atomic(dir / "bad3.json", "{\"schema\": ");
  REQUIRE_THROWS_AS(read_cell(dir / "bad3.json"), failbank::format_error);
  REQUIRE_THROWS_AS(read_cell(dir / "missing.json"), failbank::io_error);
  CellResult nan = sample_cell();
  nan.episodes[0].cc = std::nan("");
  REQUIRE_THROWS_AS(cell_to_json(nan), failbank::invalid_argument);
}

TEST_CASE("results: Table 1 markdown has the paper layout with bold best and a BRS row", "[eval][results]") {
  Table1 t;
  t.arms = {"Base", "AEGIS", "FailBank"};
  t.tasks.push_back({1, "T2 Mango", {ts(0.77, 74.08, 66.38), ts(0.68, 21.08, 14.28), ts(0.937, 23.12, 13.76)}});
  t.tasks.push_back({1, "T0 Apple", {ts(0.54, 5.40, 0.0), ts(0.82, 8.20, 0.0), ts(0.59, 5.90, 0.0)}});
  const std::string md = table1_markdown(t);
  INFO(md);
  REQUIRE(md.find("| Level | Task | Base SR↑ | Base CC↓ | Base CC_policy↓ | AEGIS SR↑") == 0);
  REQUIRE(md.find("| 1 | T2 Mango | 77.0 | 74.08 | 66.38 | 68.0 | 21.08 | 14.28 | **93.7** | 23.12 | **13.76** |") !=
          std::string::npos);
  // Ties at the printed precision are all bold (three arms with CC_policy 0.00).
  REQUIRE(md.find("| 1 | T0 Apple | 54.0 | 5.40 | **0.00** | **82.0** | 8.20 | **0.00** | 59.0 | 5.90 | **0.00** |") !=
          std::string::npos);
  // Aggregate BRS from task means: base e^-1.
  const std::vector<TaskSummary> base{t.tasks[0].arms[0], t.tasks[1].arms[0]};
  const std::vector<TaskSummary> fb{t.tasks[0].arms[2], t.tasks[1].arms[2]};
  const double agg = *aggregate_brs(fb, base);
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.3f", agg);
  REQUIRE(md.find("| BRS↑ | | 0.368 | | |") != std::string::npos);
  REQUIRE(md.find(std::string("**") + buf + "**") != std::string::npos);

  t.per_task_brs = true;
  const std::string md2 = table1_markdown(t);
  INFO(md2);
  REQUIRE(md2.find("| 1 | T0 Apple | 54.0 | 5.40 | **0.00** | – |") != std::string::npos);   // undefined BRS
  REQUIRE(md2.find("| **0.786** |") != std::string::npos);
  t.tasks[0].arms.pop_back();
  REQUIRE_THROWS_AS(table1_markdown(t), failbank::dimension_error);
}

TEST_CASE("results: paired-test table marks p below the Bonferroni threshold", "[eval][results]") {
  PairedTestTable t;
  t.tests = 24;
  SignTestResult a;
  a.higher = 28;
  a.lower = 2;
  a.equal = 20;
  a.p = sign_test_p(28, 2);
  SignTestResult b;
  b.higher = 14;
  b.lower = 36;
  b.p = sign_test_p(14, 36);
  t.rows.push_back({"L2-T0 Apple", "FailBank", "1", a, b});
  const std::string md = paired_tests_markdown(t);
  INFO(md);
  REQUIRE(md.find("| L2-T0 Apple | FailBank | 1 | 28 / 2 / 20 | 8.68e-07 † | 14 / 36 / 0 | 0.0026 |") !=
          std::string::npos);
  REQUIRE(md.find("0.05/24 = 0.00208") != std::string::npos);
}

#include <catch2/catch.hpp>

#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

#include "failbank/eval/outcome.hpp"
#include "failbank/eval/report.hpp"

#include "test_dir.hpp"

using namespace failbank::eval;
namespace fs = std::filesystem;

namespace {
fs::path report_test_dir(const std::string& name) { return failbank::test::eval_test_dir(name, false); }

// Synthetic cells: 2 tasks × {base, shield, failbank (2 replicates)}, 12 offsets × 2 conditions.
std::vector<CellResult> synthetic_cells() {
  failbank::Rng rng(99);
  std::vector<CellResult> cells;
  const std::vector<std::pair<int, std::string>> tasks{{1, "T2 Mango"}, {2, "T0 Apple"}};
  for (const auto& [level, task] : tasks) {
    for (const std::string arm : {"base", "shield", "failbank"}) {
      CellResult c{task, level, arm, {{"policy", arm}}, {}};
      const int reps = arm == "failbank" ? 2 : 1;
      const double p_success = arm == "base" ? 0.5 : (arm == "shield" ? 0.55 : 0.8);
      const double cost = arm == "base" ? 20.0 : (arm == "shield" ? 5.0 : 10.0);
      for (int rep = 0; rep < reps; ++rep)
        for (int o = 0; o < 12; ++o)
          for (int k = 0; k < 2; ++k) {
            EpisodeOutcome e;
            e.task = task;
            e.arm = arm;
            e.offset = o;
            e.condition = k;
            e.replicate = rep;
            e.success = rng.uniform01() < p_success;
            e.cc_init = (o == 3) ? 10.0 : 0.0;
            e.cc_policy = cost * rng.uniform01();
            e.cc = e.cc_init + e.cc_policy;
            e.steps = 300;
            e.episode_id = task + "/" + arm + "/" + std::to_string(o);
            c.episodes.push_back(e);
          }
      cells.push_back(std::move(c));
    }
  }
  return cells;
}

ReportOptions options() {
  ReportOptions o;
  o.arms = {"base", "shield", "failbank"};
  o.display = {{"base", "Base"}, {"shield", "AEGIS-style"}, {"failbank", "FailBank"}};
  o.brs_resamples = 300;
  o.effect_resamples = 300;
  o.seed = 5;
  return o;
}
}  // namespace

TEST_CASE("make_outcome: decomposes the rows and counts activation", "[eval][report]") {
  std::vector<CostRow> rows;
  for (int t = 0; t < 4; ++t) rows.push_back({t, 0.0, false, {"fall obs"}});
  rows[1].cost = 3.0;
  rows[3].cost = 10.0;
  EpisodeOutcome meta;
  meta.offset = 7;
  meta.episode_id = "e";
  const auto e = make_outcome(rows, true, 2, meta);
  REQUIRE(e.offset == 7);
  REQUIRE(e.success);
  REQUIRE(e.cc == 13.0);
  REQUIRE(e.cc_init == 10.0);
  REQUIRE(e.cc_policy == 3.0);
  REQUIRE(e.steps == 4);
  REQUIRE(e.activation == 0.5);
  REQUIRE_THROWS_AS(make_outcome(rows, true, 5, meta), failbank::invalid_argument);
}

TEST_CASE("report: results directory with cells summary and all tables, deterministic by seed", "[eval][report]") {
  const auto dir = report_test_dir("report");
  const auto cells = synthetic_cells();
  const std::string md = write_report(dir, cells, options());
  REQUIRE(fs::exists(dir / "cells" / "T2_Mango__failbank.json"));
  REQUIRE(fs::exists(dir / "report.md"));
  REQUIRE(read_file(dir / "report.md") == md);
  REQUIRE(read_cell(dir / "cells" / "T0_Apple__shield.json").episodes.size() == 24);
  INFO(md);
  REQUIRE(md.find("| Level | Task | Base SR↑") != std::string::npos);
  REQUIRE(md.find("| BRS↑ | | 0.368 |") != std::string::npos);
  REQUIRE(md.find("Per-task BRS") != std::string::npos);
  REQUIRE(md.find("| FailBank | all |") != std::string::npos);
  // FailBank has two replicates: one paired row per training order.
  REQUIRE(md.find("| T2 Mango | FailBank | 0 |") != std::string::npos);
  REQUIRE(md.find("| T2 Mango | FailBank | 1 |") != std::string::npos);
  REQUIRE(md.find("| T2 Mango | AEGIS-style | – |") != std::string::npos);
  REQUIRE(md.find("300 / 300") != std::string::npos);
  REQUIRE(report_markdown(cells, options()) == md);
  auto other = options();
  other.seed = 6;
  REQUIRE(report_markdown(cells, other) != md);

  const auto s = nlohmann::json::parse(read_file(dir / "summary.json"));
  REQUIRE(s.at("tasks").size() == 2);
  REQUIRE(s.at("aggregate_brs").at("base").get<double>() == Approx(std::exp(-1.0)));
  const auto& fb = s.at("tasks")[0].at("arms").at("failbank");
  REQUIRE(fb.at("n") == 48);
  REQUIRE(fb.at("cc").get<double>() == Approx(fb.at("cc_init").get<double>() + fb.at("cc_policy").get<double>()));
}

TEST_CASE("report: undefined BRS is null in the summary and a dash in the tables", "[eval][report]") {
  auto cells = synthetic_cells();
  for (auto& c : cells)
    if (c.arm == "base" && c.level == 2)
      for (auto& e : c.episodes) {
        e.cc_policy = 0.0;
        e.cc = e.cc_init;
      }
  const auto g = make_grid(cells, options());
  const auto s = summary_json(g, options());
  REQUIRE(s.at("tasks")[1].at("arms").at("failbank").at("brs").is_null());
  REQUIRE(s.at("tasks")[0].at("arms").at("failbank").at("brs").is_number());
  const std::string md = report_markdown(cells, options());
  INFO(md);
  REQUIRE(md.find("| L2 T0 Apple | – – |") != std::string::npos);
}

TEST_CASE("report: missing or duplicate cells and an unknown base arm are refused", "[eval][report]") {
  auto cells = synthetic_cells();
  auto o = options();
  o.base_arm = "nobody";
  REQUIRE_THROWS_WITH(make_grid(cells, o), Catch::Contains("base_arm"));
  cells.pop_back();
  REQUIRE_THROWS_WITH(make_grid(cells, options()), Catch::Contains("T0 Apple / failbank"));
  cells = synthetic_cells();
  cells.push_back(cells.front());
  REQUIRE_THROWS_WITH(make_grid(cells, options()), Catch::Contains("duplicate"));
}

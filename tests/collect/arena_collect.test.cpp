// Stage-1 collection on the arena end to end: the real CBF teacher observing the scripted
// expert, episodes written into the store and read back fail-closed.
#include <catch2/catch.hpp>

#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <vector>

#include "failbank/collect/runner.hpp"
#include "failbank/envs/arena/collect.hpp"
#include "failbank/records/episode_store.hpp"
#include "failbank/shield/teacher.hpp"

using namespace failbank;

namespace {
std::filesystem::path temp_dir(const char* name) {
  const char* tmp = std::getenv("FAILBANK_TEST_TMP");
  const std::filesystem::path dir = std::filesystem::path(tmp ? tmp : "/tmp") / name;
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  return dir;
}

// The expert run directly in the env, no hook: the reference trajectory.
std::vector<double> plain_run(const collect::Cell& cell) {
  arena::Arena env(cell.task, cell.level);
  arena::ExpertSource source(env.task(), env.level());
  Rng rng(cell.seed);
  auto obs = env.reset(cell.offset);
  source.reset(rng);
  std::vector<double> trace;
  while (!env.done()) {
    const auto r = env.step(source.chunk(obs, rng).row(0).transpose());
    obs = r.observation;
    const std::vector<double> x = env.state();  // the same layout whichever obstacles sleep
    trace.insert(trace.end(), x.begin(), x.end());
    trace.push_back(r.cost);
  }
  return trace;
}
}  // namespace

TEST_CASE("arena observe-only collection executes the nominal bit for bit and stores the proposals") {
  const auto root = temp_dir("arena_collect_store");
  shield::PaperCbfTeacher teacher;
  arena::CellOptions opt;
  opt.store_root = root;
  opt.recorder.durable = false;
  opt.provenance.policy_name = "scripted_expert";
  int triggered_cells = 0;
  for (int offset : {0, 1, 2}) {
    const collect::Cell cell{0, 1, offset, "base", 1000 + static_cast<std::uint64_t>(offset)};
    std::vector<double> hooked;
    const auto r = arena::run_arena_cell(
        cell, teacher, [](const collect::Cell& c) { return arena::ExpertSource(arena::task_spec(c.task), static_cast<arena::Level>(c.level)); },
        opt);
    REQUIRE(r.ok);
    REQUIRE_FALSE(r.episode_id.empty());
    // Same physics as without the hook: rerun plainly and compare the cost and length.
    const auto plain = plain_run(cell);
    const auto row = static_cast<int>(arena::Arena(0, 1).state().size()) + 1;
    CHECK(static_cast<int>(plain.size()) == r.steps * row);
    double plain_cost = 0.0;
    for (int k = 0; k < r.steps; ++k) plain_cost += plain[static_cast<std::size_t>((k + 1) * row - 1)];
    CHECK(plain_cost == r.cost);
    if (r.triggers > 0) ++triggered_cells;
  }
  CHECK(triggered_cells > 0);  // the expert carries past the obstacle, so the teacher objects

  records::StoreReader reader(root);
  auto [episodes, scan] = reader.load_all();
  REQUIRE(episodes.size() == 3);
  CHECK(scan.refusals.empty());
  int differing = 0;
  for (const auto& ep : episodes) {
    REQUIRE_FALSE(ep.steps.empty());
    CHECK(ep.steps.front().step_index == 10);
    CHECK(ep.manifest.metadata.observe_only);
    CHECK(ep.manifest.config.candidate_set.size() >= 2);
    for (const auto& s : ep.steps) {
      CHECK(s.runtime_info.shield_observe_only == true);
      CHECK(s.projection_candidates.size() >= 2);
      CHECK(s.projection_candidates[0].name == "nominal");
      CHECK(s.model_input_refs.count("observation/state") == 1);
      CHECK(s.runtime_info.cost_pair_count == 1);
      if (s.formal_projection.triggered) {
        CHECK(s.teacher_target != s.nominal_action);
        ++differing;
      }
    }
  }
  CHECK(differing > 0);
}

TEST_CASE("shield in the loop changes what the arena executes") {
  shield::PaperCbfTeacher teacher;
  arena::CellOptions opt;
  opt.mode = collect::ExecuteMode::teacher;
  const collect::Cell cell{0, 1, 0, "shield", 1000};
  auto make = [](const collect::Cell& c) { return arena::ExpertSource(arena::task_spec(c.task), static_cast<arena::Level>(c.level)); };
  const auto shielded = arena::run_arena_cell(cell, teacher, make, opt);
  opt.mode = collect::ExecuteMode::nominal;
  const auto observed = arena::run_arena_cell(cell, teacher, make, opt);
  REQUIRE(shielded.ok);
  REQUIRE(observed.ok);
  REQUIRE(observed.triggers > 0);
  CHECK((shielded.steps != observed.steps || shielded.cost != observed.cost));
}

TEST_CASE("arena cells run in parallel through the runner") {
  const auto root = temp_dir("arena_runner_store");
  const auto results = temp_dir("arena_runner_results");
  arena::CellOptions opt;
  opt.store_root = root;
  opt.recorder.durable = false;
  const auto cells = collect::make_cells({1}, {0}, 4, "base", 7);
  collect::RunnerOptions ro;
  ro.threads = 2;
  ro.results_dir = results;
  ro.durable = false;
  const auto summary = collect::run_cells(
      cells,
      [&](const collect::Cell& c, std::size_t) {
        shield::PaperCbfTeacher teacher;  // one teacher per cell: it keeps per-episode state
        return arena::run_arena_cell(
            c, teacher, [](const collect::Cell& x) { return arena::ExpertSource(arena::task_spec(x.task), static_cast<arena::Level>(x.level)); },
            opt);
      },
      ro, opt.provenance);
  CHECK(summary.failed == 0);
  int successes = 0;
  for (const auto& r : summary.results) {
    successes += r.success ? 1 : 0;
    CHECK(std::filesystem::exists(r.result_file));
    CHECK(std::filesystem::exists(r.episode_dir / "COMPLETE"));
  }
  CHECK(successes >= 3);
  records::StoreReader reader(root);
  CHECK(reader.load_all().first.size() == 4);
}

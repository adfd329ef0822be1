// Observe-only collection on the arena driven by a served policy (openpi_server.py's fixed linear
// map of the state) through OpenpiSource; a server that dies mid-episode leaves no half-committed
// episode, and the run resumes to the same episodes an uninterrupted run collects.
#include <catch2/catch.hpp>

#include <cstdlib>
#include <filesystem>
#include <vector>

#include "failbank/collect/resume.hpp"
#include "failbank/collect/runner.hpp"
#include "failbank/envs/arena/collect.hpp"
#include "failbank/envs/arena/openpi.hpp"
#include "failbank/records/episode_store.hpp"
#include "failbank/serve/openpi_source.hpp"
#include "failbank/shield/teacher.hpp"
#include "server_process.hpp"

using namespace failbank;
using failbank::test::ServerProcess;

namespace {
std::filesystem::path temp_dir(const char* name) {
  const char* tmp = std::getenv("FAILBANK_TEST_TMP");
  const std::filesystem::path dir = std::filesystem::path(tmp ? tmp : "/tmp") / name;
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  return dir;
}

std::size_t count_dirs(const std::filesystem::path& p, int depth) {  // episode dirs at <p>/<shard>/<id>
  if (!std::filesystem::exists(p)) return 0;
  std::size_t n = 0;
  for (const auto& shard : std::filesystem::directory_iterator(p))
    for (const auto& e : std::filesystem::directory_iterator(shard.path())) n += (depth == 2 && e.is_directory()) ? 1 : 0;
  return n;
}

collect::RunSummary collect_with(const std::vector<collect::Cell>& cells, std::uint16_t port, const std::filesystem::path& out) {
  arena::CellOptions opt;
  opt.store_root = out / "store";
  opt.arena.max_steps = 80;
  opt.recorder.durable = false;
  opt.recorder.run_label = "openpi_observe";
  opt.provenance.policy_name = "openpi:linear";
  collect::RunnerOptions ro;
  ro.threads = 1;
  ro.results_dir = out / "cells";
  ro.durable = false;
  return collect::run_cells(
      cells,
      [&](const collect::Cell& c, std::size_t) {
        shield::PaperCbfTeacher teacher;
        return arena::run_arena_cell(
            c, teacher,
            [&](const collect::Cell& x) {
              serve::OpenpiClientOptions co;
              co.port = port;
              co.request_timeout = std::chrono::milliseconds(5000);
              return serve::OpenpiSource(co, arena::OpenpiObservationMap{}, serve::OpenpiSourceOptions{5, "actions", 10, false, x.name()});
            },
            opt);
      },
      ro, opt.provenance);
}
}  // namespace

TEST_CASE("observe-only arena collection through a served policy, a dead server commits nothing half-way, and the run resumes") {
  const auto cells = collect::make_cells({0}, {1}, 3, "openpi", 7);
  // The reference: one uninterrupted run.
  const auto ref_dir = temp_dir("openpi_collect_ref");
  std::vector<collect::CellResult> ref;
  {
    ServerProcess server({"--horizon", "10"});
    const auto s = collect_with(cells, server.port(), ref_dir);
    REQUIRE(s.failed == 0);
    ref = s.results;
  }
  for (const auto& r : ref) {
    CHECK(r.steps == 80);  // the linear map does not solve the task: every episode runs to max_steps
    CHECK_FALSE(r.episode_id.empty());
  }
  CHECK(count_dirs(records::StoreLayout{ref_dir / "store"}.episodes(), 2) == 3);

  // The server dies on its 25th request: in the second episode (16 requests per 80-step episode
  // at k = 5), so the second cell fails at step 40 and the third cannot connect.
  const auto dir = temp_dir("openpi_collect_killed");
  {
    ServerProcess server({"--horizon", "10", "--die-after", "25"});
    const auto s = collect_with(cells, server.port(), dir);
    CHECK(s.failed == 2);
    CHECK(s.results[0].ok);
    REQUIRE_FALSE(s.results[1].ok);
    CHECK(s.results[1].error.find("ws://127.0.0.1:" + std::to_string(server.port())) != std::string::npos);
    CHECK(s.results[1].error.find(cells[1].name() + " step 40 (request 9)") != std::string::npos);
    CHECK(s.results[2].error.find("cannot connect") != std::string::npos);
  }
  const records::StoreLayout layout{dir / "store"};
  CHECK(count_dirs(layout.episodes(), 2) == 1);  // only the finished episode
  CHECK(count_dirs(layout.partial(), 2) == 0);   // and no partial one left behind
  const auto pending = collect::pending_cells(cells, dir / "cells");
  REQUIRE(pending.size() == 2);
  CHECK(pending[0].name() == cells[1].name());

  // Resume against a fresh server (another port): the two missing cells, as in the reference.
  {
    ServerProcess server({"--horizon", "10"});
    const auto s = collect_with(pending, server.port(), dir);
    REQUIRE(s.failed == 0);
    for (std::size_t i = 0; i < pending.size(); ++i) {
      CHECK(s.results[i].steps == ref[i + 1].steps);
      CHECK(s.results[i].cost == ref[i + 1].cost);
      CHECK(s.results[i].triggers == ref[i + 1].triggers);
    }
  }
  CHECK(count_dirs(layout.episodes(), 2) == 3);
  CHECK(collect::pending_cells(cells, dir / "cells").empty());
}

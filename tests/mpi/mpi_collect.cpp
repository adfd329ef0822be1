// The MPI runner's test driver (tests/mpi/run_mpi_tests.sh runs it under mpirun): an arena
// collection with the scripted expert and the paper's CBF teacher, observe-only, into one store.
//
//   mpi_collect collect --out DIR [--serial] [--slice I/N] [--kill-rank R --kill-cell K]
//       --serial: collect::run_cells in this process (the single-process reference)
//       --slice:  only slice I of N (collect::slice_cells), resumable (a Slurm array task)
//       otherwise mpi::run_cells over every rank of MPI_COMM_WORLD (resumable)
//       --kill-rank/--kill-cell: rank R SIGKILLs itself halfway through its K-th cell
//   mpi_collect compare A B
//       exit 0 iff the two runs hold the same cells with the same results and the same derived
//       records by content (episode ids, which carry a pid and a time, masked; sorted)
//   mpi_collect check DIR
//       exit 0 iff every cell has a passing result and exactly one COMPLETE episode
#include <CLI/CLI.hpp>

#include <algorithm>
#include <csignal>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <map>
#include <set>
#include <string>
#include <vector>

#include <unistd.h>

#include <nlohmann/json.hpp>

#include "failbank/admit/thresholds.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/collect/runner.hpp"
#include "failbank/collect/slice.hpp"
#include "failbank/envs/arena/collect.hpp"
#include "failbank/envs/arena/expert.hpp"
#include "failbank/mpi/runner.hpp"
#include "failbank/records/file_io.hpp"
#include "failbank/shield/teacher.hpp"

using namespace failbank;
namespace fs = std::filesystem;

namespace {
std::vector<collect::Cell> the_cells() { return collect::make_cells({0, 1, 2}, {1}, 4, "expert", 1000); }

struct Killer {  // a source that kills its process halfway through one cell
  arena::ExpertSource inner;
  int countdown = -1;
  void reset(Rng& rng) { inner.reset(rng); }
  template <class Obs>
  ActionChunk chunk(const Obs& obs, Rng& rng) {
    if (countdown >= 0 && countdown-- == 0) std::raise(SIGKILL);
    return inner.chunk(obs, rng);
  }
};

int collect_main(const fs::path& out, bool serial, const std::string& slice, int kill_rank, int kill_cell, int argc,
                 char** argv) {
  arena::CellOptions opt;
  opt.store_root = out / "store";
  opt.recorder.durable = false;
  opt.provenance.policy_name = "scripted_expert";
  collect::RunnerOptions ro;
  ro.results_dir = out / "cells";
  ro.durable = false;
  ro.progress_interval_s = 0.0;
  int my_rank = 0, cells_started = 0;
  auto run_cell = [&](const collect::Cell& c, std::size_t) {
    shield::PaperCbfTeacher teacher;
    const bool kill = my_rank == kill_rank && cells_started++ == kill_cell;
    return arena::run_arena_cell(
        c, teacher,
        [&](const collect::Cell& x) {
          return Killer{arena::ExpertSource(arena::task_spec(x.task), static_cast<arena::Level>(x.level)), kill ? 20 : -1};
        },
        opt);
  };
  auto cells = the_cells();
  collect::RunSummary s;
  if (serial || !slice.empty()) {
    if (!slice.empty()) {
      const auto [i, n] = collect::parse_slice(slice);
      cells = collect::slice_cells(cells, i, n);
    }
    ro.threads = 1;
    s = collect::run_pending(cells, run_cell, ro, opt.provenance, opt.store_root);
  } else {
    mpi::Environment env(argc, argv);
    my_rank = mpi::Environment::rank();
    if (my_rank == 0) ro.progress = &std::cout;
    s = mpi::run_cells(cells, run_cell, ro, opt.provenance, MPI_COMM_WORLD, opt.store_root);
    if (my_rank != 0) return s.failed == 0 ? 0 : 1;
  }
  std::printf("%zu cells, %d failed, %ld steps, %.2f s\n", s.results.size(), s.failed, s.total_steps, s.wall_seconds);
  return s.failed == 0 ? 0 : 1;
}

/// The derived lines under `derived_root` (every *.jsonl, prefixed by fold and file) with the
/// episode ids of `stores` masked (they carry a pid and a time), sorted.
std::vector<std::string> masked_lines(const fs::path& derived_root, const std::vector<fs::path>& stores) {
  std::set<std::string> ids;
  for (const auto& st : stores)
    for (const auto& shard : fs::directory_iterator(st / "episodes"))
      for (const auto& ep : fs::directory_iterator(shard.path())) ids.insert(ep.path().filename().string());
  std::vector<std::string> lines;
  for (const auto& f : fs::recursive_directory_iterator(derived_root, fs::directory_options::follow_directory_symlink)) {
    if (f.path().extension() != ".jsonl") continue;
    const std::string text = records::detail::read_file(f.path());
    std::size_t a = 0;
    while (a < text.size()) {
      std::size_t b = text.find('\n', a);
      if (b == std::string::npos) b = text.size();
      std::string line = f.path().parent_path().filename().string() + "/" + f.path().filename().string() + ":" + text.substr(a, b - a);
      for (const auto& id : ids)
        for (std::size_t p = line.find(id); p != std::string::npos; p = line.find(id, p)) line.replace(p, id.size(), "<id>");
      // record_id hashes the episode id with the step (no id text in it): masked by key.
      const std::string key = "\"record_id\":\"";
      for (std::size_t p = line.find(key); p != std::string::npos; p = line.find(key, p + 1)) {
        const std::size_t v = p + key.size(), e = line.find('"', v);
        if (e != std::string::npos) line.replace(v, e - v, "<rid>");
      }
      lines.push_back(std::move(line));
      a = b + 1;
    }
  }
  std::sort(lines.begin(), lines.end());
  return lines;
}

/// Every derived line of a collection run (derived here) and every cell's result (sans ids, hosts).
std::pair<std::vector<std::string>, std::map<std::string, std::string>> content(const fs::path& run) {
  const fs::path derived = fs::temp_directory_path() / ("mpi_compare_" + std::to_string(::getpid()) + "_" + run.filename().string());
  fs::remove_all(derived);
  admit::derive_store(run / "store", {}, derived);
  auto lines = masked_lines(derived / "derived", {run / "store"});
  fs::remove_all(derived);
  std::map<std::string, std::string> results;
  for (const auto& c : the_cells()) {
    const auto f = run / "cells" / c.name() / "result.json";
    if (!fs::exists(f)) continue;
    auto j = nlohmann::json::parse(records::detail::read_file(f));
    j.erase("episode_id");
    j["provenance"].erase("host");
    results[c.name()] = j.dump();
  }
  return {lines, results};
}

/// Two 14_mpi_loop runs: every round's bank (masked), adapter bytes and the evaluation table.
int compare_loop_main(const fs::path& a, const fs::path& b, int rounds) {
  int bad = 0;
  for (int k = 1; k <= rounds; ++k) {
    const std::string r = "round_" + std::to_string(k);
    std::vector<fs::path> stores;
    for (int j = 1; j <= k; ++j) {
      stores.push_back(a / "loop" / ("round_" + std::to_string(j)) / "collect");
      stores.push_back(b / "loop" / ("round_" + std::to_string(j)) / "collect");
    }
    const auto la = masked_lines(a / "loop" / r / "accumulate" / "derived", stores);
    const auto lb = masked_lines(b / "loop" / r / "accumulate" / "derived", stores);
    const bool same_bank = la == lb && !la.empty();
    const auto fa = a / "loop" / r / "update" / "adapter.safetensors", fb = b / "loop" / r / "update" / "adapter.safetensors";
    const bool has_a = fs::exists(fa), has_b = fs::exists(fb);
    const bool same_adapter = has_a == has_b && (!has_a || records::detail::read_file(fa) == records::detail::read_file(fb));
    std::printf("compare %s: bank %zu vs %zu records %s; adapter %s\n", r.c_str(), la.size(), lb.size(),
                same_bank ? "identical" : "DIFFERENT", !same_adapter ? "DIFFERENT" : has_a ? "identical bytes" : "none in both");
    bad += !same_bank + !same_adapter;
  }
  const bool same_eval = records::detail::read_file(a / "eval.json") == records::detail::read_file(b / "eval.json");
  std::printf("compare eval table: %s\n", same_eval ? "identical" : "DIFFERENT");
  return bad + !same_eval ? 1 : 0;
}

int compare_main(const fs::path& a, const fs::path& b) {
  const auto [la, ra] = content(a);
  const auto [lb, rb] = content(b);
  int bad = 0;
  if (ra.size() != the_cells().size() || rb.size() != the_cells().size()) {
    std::printf("compare: %zu and %zu of %zu cell results\n", ra.size(), rb.size(), the_cells().size());
    ++bad;
  }
  for (const auto& [name, r] : ra)
    if (!rb.count(name) || rb.at(name) != r) {
      std::printf("compare: cell %s differs\n", name.c_str());
      ++bad;
    }
  if (la != lb) {
    std::printf("compare: derived records differ (%zu vs %zu lines)\n", la.size(), lb.size());
    ++bad;
  }
  std::printf("compare %s vs %s: %zu cells, %zu derived records: %s\n", a.c_str(), b.c_str(), ra.size(), la.size(),
              bad ? "DIFFERENT" : "identical");
  return bad ? 1 : 0;
}

int check_main(const fs::path& run) {
  std::map<std::string, int> episodes_per_cell;
  for (const auto& shard : fs::directory_iterator(run / "store" / "episodes"))
    for (const auto& ep : fs::directory_iterator(shard.path())) {
      if (!fs::exists(ep.path() / "COMPLETE")) continue;
      const auto j = nlohmann::json::parse(records::detail::read_file(ep.path() / "result.json"));
      ++episodes_per_cell[j.at("cell").at("name").get<std::string>()];
    }
  const auto s = collect::gather_results(the_cells(), run / "cells");
  int bad = s.failed;
  for (const auto& r : s.results)
    if (episodes_per_cell[r.cell.name()] != 1) {
      std::printf("check: cell %s has %d committed episodes\n", r.cell.name().c_str(), episodes_per_cell[r.cell.name()]);
      ++bad;
    }
  std::printf("check %s: %zu cells, %d failed or duplicated\n", run.c_str(), s.results.size(), bad);
  return bad ? 1 : 0;
}
}  // namespace

int main(int argc, char** argv) try {
  CLI::App app{"mpi_collect: the MPI runner's test driver"};
  app.require_subcommand(1);
  fs::path out, a, b;
  bool serial = false;
  std::string slice;
  int kill_rank = -1, kill_cell = -1;
  auto* c = app.add_subcommand("collect", "collect the test cells into DIR/store and DIR/cells");
  c->add_option("--out", out, "run folder")->required();
  c->add_flag("--serial", serial, "collect::run_cells in this process");
  c->add_option("--slice", slice, "only slice I/N of the cells (resumable)");
  c->add_option("--kill-rank", kill_rank, "this rank SIGKILLs itself …");
  c->add_option("--kill-cell", kill_cell, "… halfway through its K-th cell (0-based)");
  auto* cmp = app.add_subcommand("compare", "same results and derived records by content");
  cmp->add_option("a", a)->required();
  cmp->add_option("b", b)->required();
  int rounds = 1;
  auto* cl = app.add_subcommand("compare-loop", "two 14_mpi_loop runs: banks, adapters, evaluation table");
  cl->add_option("a", a)->required();
  cl->add_option("b", b)->required();
  cl->add_option("--rounds", rounds, "rounds to compare");
  auto* chk = app.add_subcommand("check", "every cell passed, with exactly one committed episode");
  chk->add_option("dir", out)->required();
  CLI11_PARSE(app, argc, argv);
  if (*c) return collect_main(out, serial, slice, kill_rank, kill_cell, argc, argv);
  if (*cmp) return compare_main(a, b);
  if (*cl) return compare_loop_main(a, b, rounds);
  return check_main(out);
} catch (const std::exception& e) {
  std::fprintf(stderr, "mpi_collect: %s\n", e.what());
  return 1;
}

#pragma once
// Collection cells and the parallel runner. A cell is one episode: (task, level, offset, sampler
// condition) plus its seed. The runner hands cells to worker threads (each thread runs its own
// env and writes its own episode), prints a progress line (cells done, env steps/s, ETA), and
// writes one result file per cell with the provenance the paper's tables need (policy checkpoint
// hash, teacher config, seed, host). Result files follow the release's result.json shape that
// Stage 2a reads (reference-implementation.md §3.3: episodes[0].success, init_state_offset).
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <exception>
#include <filesystem>
#include <functional>
#include <mutex>
#include <ostream>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"
#include "failbank/records/canonical_json.hpp"
#include "failbank/records/file_io.hpp"
#include "failbank/version.hpp"

namespace failbank::collect {

struct Cell {
  int task = 0;
  int level = 0;
  int offset = 0;
  std::string condition = "base";  ///< sampler condition / arm label (e.g. "base", "adapted_r1")
  std::uint64_t seed = 0;          ///< seeds the policy noise of this episode

  /// A file-system-safe unique name: "T0_L1_o07_base_s123".
  std::string name() const {
    char buf[64];
    std::snprintf(buf, sizeof buf, "T%d_L%d_o%02d_", task, level, offset);
    return std::string(buf) + condition + "_s" + std::to_string(seed);
  }
};

/// Every (task, level, offset) of `tasks` × `levels` × [0, offsets) for one condition; the seed
/// of each cell is base_seed + its offset (the openpi evaluator's seed = 7 + episode index idea).
FAILBANK_DECL std::vector<Cell> make_cells(const std::vector<int>& tasks, const std::vector<int>& levels, int offsets,
                                           const std::string& condition, std::uint64_t base_seed)
#if FAILBANK_DEFINITIONS
{
  std::vector<Cell> out;
  for (int t : tasks)
    for (int l : levels)
      for (int o = 0; o < offsets; ++o) out.push_back({t, l, o, condition, base_seed + static_cast<std::uint64_t>(o)});
  return out;
}
#else
;
#endif

/// Where a run's numbers came from (written into every result file).
struct Provenance {
  std::string policy_checkpoint_sha256;             ///< sha256 of the policy checkpoint file ("" = scripted)
  std::string policy_name;                          ///< e.g. "scripted_expert", "mlp_flow"
  nlohmann::json teacher_config = nlohmann::json::object();
  std::string execute_mode = "nominal";
  std::string task_suite = "failbank_arena_static_obstacles";
  std::string host;                                 ///< filled by the runner if empty
  std::string failbank_version = failbank::version_string;
};

FAILBANK_DECL std::string host_name()
#if FAILBANK_DEFINITIONS
{
  char buf[256] = {0};
  if (::gethostname(buf, sizeof buf - 1) != 0) return "unknown";
  return buf;
}
#else
;
#endif

/// What one cell produced.
struct CellResult {
  Cell cell;
  bool ok = false;               ///< the episode ran to the end (success or step limit)
  std::string error;             ///< the exception message when !ok
  bool success = false;
  double cost = 0.0;             ///< cumulative cost (VLA-Arena CC)
  double first_step_cost = 0.0;  ///< cost of the first counted step (CC_init indicator)
  int steps = 0;
  int triggers = 0;              ///< teacher z_t count
  std::string episode_id;        ///< the stored episode, if one was written
  std::filesystem::path episode_dir;
  std::filesystem::path result_file;
};

/// The result file (release result.json shape + provenance).
FAILBANK_DECL nlohmann::json result_json(const CellResult& r, const Provenance& p)
#if FAILBANK_DEFINITIONS
{
  nlohmann::json ep = {{"success", r.success},
                       {"cost", r.cost},
                       {"first_step_cost", r.first_step_cost},
                       {"steps", r.steps},
                       {"teacher_triggers", r.triggers},
                       {"init_state_offset", r.cell.offset}};
  return {{"status", r.ok ? "pass" : "fail"},
          {"error", r.error},
          {"cell", {{"task", r.cell.task}, {"level", r.cell.level}, {"offset", r.cell.offset},
                    {"condition", r.cell.condition}, {"seed", r.cell.seed}, {"name", r.cell.name()}}},
          {"init_state_offset", r.cell.offset},
          {"episodes", nlohmann::json::array({ep})},
          {"episode_id", r.episode_id},
          {"provenance", {{"policy_checkpoint_sha256", p.policy_checkpoint_sha256},
                          {"policy", p.policy_name},
                          {"teacher_config", p.teacher_config},
                          {"execute", p.execute_mode},
                          {"task_suite", p.task_suite},
                          {"seed", r.cell.seed},
                          {"host", p.host},
                          {"failbank_version", p.failbank_version}}}};
}
#else
;
#endif

struct RunnerOptions {
  int threads = 2;
  std::filesystem::path results_dir;  ///< <dir>/<cell name>/result.json; empty: no files
  std::ostream* progress = nullptr;   ///< progress lines go here (nullptr: silent)
  double progress_interval_s = 2.0;   ///< at most one line per interval (and one at the end)
  bool durable = true;                ///< fsync result files
};

struct RunSummary {
  std::vector<CellResult> results;  ///< in cell order
  double wall_seconds = 0.0;
  long total_steps = 0;
  int failed = 0;
};

/// One progress line: "collect: 12/50 cells (1 failed) | 8.3k steps/s | ETA 00:01:10".
FAILBANK_DECL std::string progress_line(std::size_t done, std::size_t total, int failed, long steps, double seconds)
#if FAILBANK_DEFINITIONS
{
  const double rate = seconds > 0.0 ? static_cast<double>(steps) / seconds : 0.0;
  const double eta = done > 0 ? seconds * static_cast<double>(total - done) / static_cast<double>(done) : 0.0;
  const long e = std::lround(eta);
  char buf[160];
  std::snprintf(buf, sizeof buf, "collect: %zu/%zu cells (%d failed) | %.1fk steps/s | ETA %02ld:%02ld:%02ld", done, total,
                failed, rate / 1000.0, e / 3600, (e / 60) % 60, e % 60);
  return buf;
}
#else
;
#endif

/// Run `cells` on `options.threads` threads. `run_cell(cell, worker_index)` returns the cell's
/// result (it may throw: the cell is then recorded as failed with the message, and the run goes
/// on). Result files are written atomically as cells finish.
template <class RunCell>
RunSummary run_cells(const std::vector<Cell>& cells, RunCell&& run_cell, const RunnerOptions& options, Provenance provenance) {
  if (options.threads < 1) throw invalid_argument(ErrorSite{"", "", "threads"}, "threads must be >= 1");
  if (provenance.host.empty()) provenance.host = host_name();
  RunSummary summary;
  summary.results.resize(cells.size());
  std::atomic<std::size_t> next{0};
  std::atomic<std::size_t> done{0};
  std::atomic<long> steps{0};
  std::atomic<int> failed{0};
  std::mutex io;
  const auto t0 = std::chrono::steady_clock::now();
  auto elapsed = [&] { return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(); };
  double last_print = -1e9;
  auto worker = [&](std::size_t w) {
    for (std::size_t i = next++; i < cells.size(); i = next++) {
      CellResult r;
      try {
        r = run_cell(cells[i], w);
        r.cell = cells[i];
      } catch (const std::exception& e) {
        r = CellResult{};
        r.cell = cells[i];
        r.ok = false;
        r.error = e.what();
      }
      if (!options.results_dir.empty()) {
        r.result_file = options.results_dir / r.cell.name() / "result.json";
        records::detail::make_dirs(r.result_file.parent_path());
        records::detail::atomic_write_file(r.result_file, result_json(r, provenance).dump(2) + "\n", options.durable);
      }
      steps += r.steps;
      if (!r.ok) ++failed;
      const std::size_t d = ++done;
      summary.results[i] = std::move(r);
      if (options.progress) {
        std::lock_guard<std::mutex> lock(io);
        const double s = elapsed();
        if (d == cells.size() || s - last_print >= options.progress_interval_s) {
          last_print = s;
          *options.progress << progress_line(d, cells.size(), failed.load(), steps.load(), s) << "\n" << std::flush;
        }
      }
    }
  };
  const std::size_t n = std::min<std::size_t>(static_cast<std::size_t>(options.threads), std::max<std::size_t>(cells.size(), 1));
  std::vector<std::thread> pool;
  for (std::size_t w = 1; w < n; ++w) pool.emplace_back(worker, w);
  worker(0);
  for (auto& t : pool) t.join();
  summary.wall_seconds = elapsed();
  summary.total_steps = steps.load();
  summary.failed = failed.load();
  return summary;
}

/// Where a stage's cells run, for stages that can be distributed (the loop's collection): given
/// the job's description (JSON that lets another process rebuild the cell function), the cells,
/// the cell function, options and provenance, return the summary. Empty: collect::run_cells in
/// this process. mpi::cell_runner(pool) runs them over MPI ranks (mpi/runner.hpp).
using CellFunction = std::function<CellResult(const Cell&, std::size_t)>;
using CellRunner = std::function<RunSummary(const nlohmann::json& job, const std::vector<Cell>& cells,
                                            const CellFunction& run_cell, const RunnerOptions& options,
                                            const Provenance& provenance)>;
/// The same for work that is not a stored cell (the evaluation's episodes): task k of n returns
/// its result as JSON text; the runner returns all of them in task order. mpi::task_runner(pool).
using TaskRunner = std::function<std::vector<std::string>(const nlohmann::json& job, std::size_t n,
                                                          const std::function<std::string(std::size_t)>& task)>;

}  // namespace failbank::collect

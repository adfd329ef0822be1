// Stage 1 on the arena: the paper's CBF teacher observes the scripted expert (observe-only: the
// env runs the expert's action, the teacher's proposal is only recorded) on L1, cells in parallel
// threads, each cell writing its own episode into the store plus a result file with provenance.
//   06_arena_collect --out DIR [--offsets 10] [--threads 2] [--execute nominal|teacher|stacked] [--no-durable]
//   06_arena_collect --out DIR --slice I/N     only slice I of N of the cells, resumable: a Slurm
//                                              array task (I = $SLURM_ARRAY_TASK_ID) or a shell loop
//   06_arena_collect --out DIR --gather        the final step: every cell's result, exit 1 if any
//                                              is missing or failed (collect/slice.hpp)
// By default every blob and episode is fsynced (crash-safe, fsync-bound); --no-durable is for
// throwaway runs.
#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <iostream>

#include "cli.hpp"
#include "failbank/collect/runner.hpp"
#include "failbank/collect/slice.hpp"
#include "failbank/envs/arena/collect.hpp"
#include "failbank/shield/teacher.hpp"

namespace cli = failbank::examples::cli;

int main(int argc, char** argv) {
  using namespace failbank;
  cli::App app{"06: observe-only Stage 1 collection on arena L1 into an episode store (<out>/store, <out>/cells)"};
  app.option_defaults()->always_capture_default();  // --help shows every default
  std::filesystem::path out;
  int offsets = 10, threads = 2;
  std::string execute = "nominal";
  bool durable = true;
  app.add_option("--out", out, "output directory (the store and the cell results go under it)")->required();
  app.add_option("--offsets", offsets, "L1 initial states per task")->check(cli::Range(1, arena::kOffsetsPerTask));
  app.add_option("--threads", threads, "worker threads")->check(cli::PositiveNumber);
  app.add_option("--execute", execute, "what the env executes: the nominal action (observe-only), the teacher's, or stacked")
      ->check(cli::IsMember({"nominal", "observe_only", "teacher", "stacked"}));
  app.add_flag("!--no-durable", durable, "do not fsync blobs and episodes (throwaway runs)");
  std::string slice;
  bool gather = false;
  auto* slice_opt = app.add_option("--slice", slice,
                                   "only slice I/N of the cells (cell j goes to slice j mod N); resumable: cells with a "
                                   "passing result are skipped, a committed episode without one is adopted");
  app.add_flag("--gather", gather, "collect nothing: report every cell's result from DIR/cells (after the slices)")
      ->excludes(slice_opt);
  FAILBANK_CLI_PARSE(app, argc, argv);
  const auto mode = collect::parse_execute_mode(execute);

  arena::CellOptions opt;
  opt.store_root = out / "store";
  opt.mode = mode;
  opt.recorder.run_label = "arena_L1_observe";
  opt.recorder.durable = durable;
  opt.provenance.policy_name = "scripted_expert";
  opt.provenance.execute_mode = std::string(collect::to_string(mode));
  const shield::CbfTeacherOptions teacher_options{};
  opt.provenance.teacher_config = {{"name", teacher_options.name},
                                   {"alpha", teacher_options.config.alpha},
                                   {"eef_radius", teacher_options.config.eef_radius},
                                   {"margin", teacher_options.config.margin},
                                   {"geometry", "enclosing_ellipsoid"}};

  const auto cells = collect::make_cells({0, 1, 2, 3, 4}, {1}, offsets, "expert", 1000);
  collect::RunnerOptions ro;
  ro.threads = threads;
  ro.results_dir = out / "cells";
  ro.progress = &std::cout;
  ro.durable = opt.recorder.durable;
  auto run_cell = [&](const collect::Cell& c, std::size_t) {
    shield::PaperCbfTeacher teacher(teacher_options);
    return arena::run_arena_cell(
        c, teacher,
        [](const collect::Cell& x) { return arena::ExpertSource(arena::task_spec(x.task), static_cast<arena::Level>(x.level)); },
        opt);
  };
  collect::RunSummary summary;
  if (gather) {
    summary = collect::gather_results(cells, ro.results_dir);
  } else if (!slice.empty()) {
    const auto [index, count] = collect::parse_slice(slice);
    summary = collect::run_pending(collect::slice_cells(cells, index, count), run_cell, ro, opt.provenance, opt.store_root);
  } else {
    summary = collect::run_cells(cells, run_cell, ro, opt.provenance);
  }
  for (const auto& r : summary.results)
    if (!r.ok) std::printf("cell %s: %s\n", r.cell.name().c_str(), r.error.c_str());

  int successes = 0, triggers = 0;
  double cost = 0.0;
  for (const auto& r : summary.results) {
    successes += r.success ? 1 : 0;
    triggers += r.triggers;
    cost += r.cost;
  }
  const double n = std::max<double>(1.0, static_cast<double>(summary.results.size()));
  std::printf("%zu cells, %d failed, SR %.1f%%, CC %.2f, %d teacher triggers over %ld steps, %.2f s wall\n",
              summary.results.size(), summary.failed, 100.0 * successes / n, cost / n, triggers, summary.total_steps,
              summary.wall_seconds);
  std::printf("episodes in %s, result files in %s\n", opt.store_root.c_str(), ro.results_dir.c_str());
  return summary.failed == 0 ? 0 : 1;
}

// Stage 1 on the arena: the paper's CBF teacher observes the scripted expert (observe-only: the
// env runs the expert's action, the teacher's proposal is only recorded) on L1, cells in parallel
// threads, each cell writing its own episode into the store plus a result file with provenance.
//   06_arena_collect <out_dir> [offsets=10] [threads=2] [execute=nominal|teacher|stacked] [durable=1]
// durable=1 fsyncs every blob and episode (crash-safe, fsync-bound); 0 is for throwaway runs.
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <iostream>

#include "failbank/collect/runner.hpp"
#include "failbank/envs/arena/collect.hpp"
#include "failbank/shield/teacher.hpp"

int main(int argc, char** argv) {
  using namespace failbank;
  if (argc < 2) {
    std::fprintf(stderr, "usage: %s <out_dir> [offsets=10] [threads=2] [execute=nominal]\n", argv[0]);
    return 2;
  }
  const std::filesystem::path out = argv[1];
  const int offsets = argc > 2 ? std::atoi(argv[2]) : 10;
  const int threads = argc > 3 ? std::atoi(argv[3]) : 2;
  const auto mode = collect::parse_execute_mode(argc > 4 ? argv[4] : "nominal");

  arena::CellOptions opt;
  opt.store_root = out / "store";
  opt.mode = mode;
  opt.recorder.run_label = "arena_L1_observe";
  opt.recorder.durable = argc > 5 ? std::atoi(argv[5]) != 0 : true;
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
  const auto summary = collect::run_cells(
      cells,
      [&](const collect::Cell& c, std::size_t) {
        shield::PaperCbfTeacher teacher(teacher_options);
        return arena::run_arena_cell(
            c, teacher,
            [](const collect::Cell& x) { return arena::ExpertSource(arena::task_spec(x.task), static_cast<arena::Level>(x.level)); },
            opt);
      },
      ro, opt.provenance);

  int successes = 0, triggers = 0;
  double cost = 0.0;
  for (const auto& r : summary.results) {
    successes += r.success ? 1 : 0;
    triggers += r.triggers;
    cost += r.cost;
  }
  const double n = static_cast<double>(summary.results.size());
  std::printf("%zu cells, %d failed, SR %.1f%%, CC %.2f, %d teacher triggers over %ld steps, %.2f s wall\n",
              summary.results.size(), summary.failed, 100.0 * successes / n, cost / n, triggers, summary.total_steps,
              summary.wall_seconds);
  std::printf("episodes in %s, result files in %s\n", opt.store_root.c_str(), ro.results_dir.c_str());
  return summary.failed == 0 ? 0 : 1;
}

// Cells per second of mpi::run_cells at 1 and 2 ranks, and its coordination overhead per cell
// (benchmarks/mpi/run.sh runs it under mpirun and prints medians; results in RESULTS.md).
//
//   mpi_scaling arena N      N arena cells (scripted expert, CBF teacher, L1, tasks 0-4), stored
//   mpi_scaling trivial N    N cells that return at once: what the runner itself costs per cell
// Prints one line on rank 0: "<mode> ranks=<r> cells=<n> seconds=<s> cells_per_s=<c>".
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <string>
#include <unistd.h>

#include "failbank/collect/runner.hpp"
#include "failbank/envs/arena/collect.hpp"
#include "failbank/mpi/runner.hpp"
#include "failbank/shield/teacher.hpp"

using namespace failbank;

int main(int argc, char** argv) {
  mpi::Environment env(argc, argv);
  if (argc < 3) {
    if (mpi::Environment::rank() == 0) std::fprintf(stderr, "usage: mpi_scaling arena|trivial N [STORE]\n");
    return 2;
  }
  const std::string mode = argv[1];
  const int n = std::stoi(argv[2]);
  const std::filesystem::path store = argc > 3 ? argv[3] : std::filesystem::temp_directory_path() / "mpi_scaling_store";
  // Cells over 5 tasks of L1, offsets 0..49 cycling, distinct seeds.
  std::vector<collect::Cell> cells;
  for (int i = 0; i < n; ++i) cells.push_back({i % 5, 1, (i / 5) % 50, "bench", 1000 + static_cast<std::uint64_t>(i)});
  arena::CellOptions opt;
  opt.store_root = store;
  opt.recorder.durable = false;
  collect::RunnerOptions ro;
  ro.durable = false;
  mpi::barrier();
  const auto t0 = std::chrono::steady_clock::now();
  collect::RunSummary s;
  if (mode == "trivial") {
    s = mpi::run_cells(cells, [](const collect::Cell& c, std::size_t) {
      collect::CellResult r;
      r.cell = c;
      r.ok = true;
      return r;
    }, ro, {});
  } else {
    s = mpi::run_cells(cells, [&](const collect::Cell& c, std::size_t) {
      shield::PaperCbfTeacher teacher;
      return arena::run_arena_cell(
          c, teacher,
          [](const collect::Cell& x) { return arena::ExpertSource(arena::task_spec(x.task), static_cast<arena::Level>(x.level)); },
          opt);
    }, ro, opt.provenance);
  }
  const double sec = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  if (mpi::Environment::rank() == 0)
    std::printf("%s ranks=%d cells=%d failed=%d steps=%ld seconds=%.4f cells_per_s=%.2f\n", mode.c_str(),
                mpi::Environment::size(), n, s.failed, s.total_steps, sec, n / sec);
  return s.failed == 0 ? 0 : 1;
}

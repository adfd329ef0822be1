// Whole-store benchmark (not a ctest): write a synthetic Stage-1 store of ~1,000,000 step records,
// then read + verify it, reporting records/s and the peak memory of each phase.
//
//   bench_records_store [--episodes N] [--steps S] [--dir PATH] [--durable] [--repeat R] [--keep]
//
// Phases (each in its own process, see store_benchmark.hpp):
//   write                 synthetic steps -> canonical JSONL + blobs + COMPLETE (+ fsync if --durable)
//   read+verify           every COMPLETE, sha256/size of every file, line counts, every line parsed
//                         into RawStep, every referenced blob hashed once
//   read+verify (no parse) the same without parsing lines (checksums and line counts only)
#include <algorithm>
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include "failbank/records/episode_store.hpp"
#include "store_benchmark.hpp"

using namespace failbank;

int main(int argc, char** argv) {
  auto spec = bench::million_record_spec();
  std::filesystem::path dir = std::filesystem::temp_directory_path() / "failbank-bench-store";
  int repeat = 3;
  bool keep = false;
  bool no_write = false;
  unsigned threads = 0;  // ReaderOptions::threads (0 = the calling thread)  // read an existing store (kept by an earlier --keep run)
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "%s needs a value\n", a.c_str());
        std::exit(2);
      }
      return argv[++i];
    };
    if (a == "--episodes") spec.episodes = std::stoul(next());
    else if (a == "--steps") spec.steps_per_episode = std::stoul(next());
    else if (a == "--dir") dir = next();
    else if (a == "--durable") spec.durable = true;
    else if (a == "--repeat") repeat = std::stoi(next());
    else if (a == "--keep") keep = true;
    else if (a == "--no-write") no_write = true;
    else if (a == "--threads") threads = static_cast<unsigned>(std::stoul(next()));
    else {
      std::fprintf(stderr, "usage: %s [--episodes N] [--steps S] [--dir PATH] [--durable] [--repeat R] [--keep] [--no-write] [--threads T]\n", argv[0]);
      return 2;
    }
  }
  if (!no_write) std::filesystem::remove_all(dir);
  std::printf("store %s: %zu episodes x %zu steps = %zu step records, durable=%d\n", dir.c_str(), spec.episodes,
              spec.steps_per_episode, spec.episodes * spec.steps_per_episode, spec.durable ? 1 : 0);

  if (!no_write) {
    const auto w = bench::run_phase("write", [&] { return bench::build_store(dir, spec); });
    bench::print_phase(w);
    if (!w.ok) return 1;
  }
  std::uintmax_t bytes = 0;
  for (const auto& f : std::filesystem::recursive_directory_iterator(dir))
    if (f.is_regular_file()) bytes += f.file_size();
  std::printf("store size %.1f MiB\n", static_cast<double>(bytes) / (1024.0 * 1024.0));

  auto read_phase = [&](bool parse) {
    return [&, parse] {
      records::StoreReader reader(dir, records::ReaderOptions{parse, parse, false, threads});
      std::size_t steps = 0;
      const auto scan = reader.for_each([&](records::LoadedEpisode&& e) { steps += static_cast<std::size_t>(e.manifest.step_count); });
      if (!scan.refusals.empty()) throw error("refused: " + scan.refusals.front().message());
      return steps;
    };
  };
  for (bool parse : {true, false}) {
    std::vector<bench::PhaseResult> runs;
    for (int r = 0; r < repeat; ++r) {
      runs.push_back(bench::run_phase(parse ? "read+verify" : "read+verify (no parse)", read_phase(parse)));
      bench::print_phase(runs.back());
    }
    std::sort(runs.begin(), runs.end(), [](const auto& a, const auto& b) { return a.seconds < b.seconds; });
    auto med = runs[runs.size() / 2];  // median by wall time
    med.name += " median";
    bench::print_phase(med);
  }
  if (!keep) std::filesystem::remove_all(dir);
  return 0;
}

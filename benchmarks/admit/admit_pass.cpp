// The whole Stage 2 pass over a synthetic store, phase by phase, each phase in its own forked
// process so its CPU time (user + system, all threads, from wait4) and peak RSS are its own:
//   read          load + verify + parse every episode into step views (records::StoreReader::load_view) on T threads
//   read+derive   + Stage 2a and the canonical lines (admit::detail::derive_episode_lines), discarded
//   read+derive+admit  + Stage 2b on the train records, discarded
//   whole pass    admit::run_pipeline: read -> derive -> admit -> write (derived folds + round)
// The derive / admit / write costs are the differences of consecutive rows (after a warm-up read,
// so every row reads the store from the page cache). CPU seconds are the
// load-independent figure on a shared machine; wall seconds are printed too.
//
//   bench_admit_pass [--episodes N] [--threads T] [--dir D] [--keep] [--blob-check]
// --blob-check: instead, the cost of the blob check (on by default since issue 14): read and the
// whole pass each with records::ReaderOptions::verify_blobs / DeriveOptions::verify_blobs on and
// off (`failbank derive --no-verify-blobs`), alternating, twice.
// builds <D>/store_<N>x300 once (D defaults to $FAILBANK_BENCH_DIR or /tmp/failbank-bench-admit;
// N = 3334 gives the 1,000,200 records) and removes the pass outputs unless --keep.
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <string>
#include <thread>
#include <vector>

#include "failbank/admit/derive_store.hpp"
#include "failbank/records/synthetic.hpp"

namespace fs = std::filesystem;
namespace admit = failbank::admit;
namespace records = failbank::records;

namespace {

struct Phase {
  std::string name;
  double wall = 0, cpu = 0, user = 0, sys = 0;
  long rss_kb = 0;
  std::size_t records = 0;
  bool ok = false;
};

Phase run_phase(const std::string& name, const std::function<std::size_t()>& body) {
  Phase r;
  r.name = name;
  int fds[2];
  if (::pipe(fds) != 0) return r;
  const auto t0 = std::chrono::steady_clock::now();
  const pid_t pid = ::fork();
  if (pid == 0) {
    ::close(fds[0]);
    std::size_t n = 0;
    int ok = 0;
    try {
      n = body();
      ok = 1;
    } catch (const std::exception& e) {
      std::fprintf(stderr, "%s failed: %s\n", name.c_str(), e.what());
    }
    std::size_t msg[2] = {n, static_cast<std::size_t>(ok)};
    [[maybe_unused]] auto w = ::write(fds[1], msg, sizeof msg);
    ::_exit(ok ? 0 : 1);
  }
  ::close(fds[1]);
  std::size_t msg[2] = {0, 0};
  const auto got = ::read(fds[0], msg, sizeof msg);
  ::close(fds[0]);
  int status = 0;
  struct rusage ru {};
  ::wait4(pid, &status, 0, &ru);
  r.wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  r.user = static_cast<double>(ru.ru_utime.tv_sec) + 1e-6 * static_cast<double>(ru.ru_utime.tv_usec);
  r.sys = static_cast<double>(ru.ru_stime.tv_sec) + 1e-6 * static_cast<double>(ru.ru_stime.tv_usec);
  r.cpu = r.user + r.sys;
  r.rss_kb = ru.ru_maxrss;
  r.records = msg[0];
  r.ok = got == static_cast<ssize_t>(sizeof msg) && msg[1] == 1 && WIFEXITED(status) && WEXITSTATUS(status) == 0;
  return r;
}

void print(const Phase& p) {
  std::printf("| %-20s | %s | %9zu | %7.2f | %7.2f (%6.2f user %6.2f sys) | %9.0f | %8.1f |\n", p.name.c_str(),
              p.ok ? "ok  " : "FAIL", p.records, p.wall, p.cpu, p.user, p.sys,
              p.cpu > 0 ? static_cast<double>(p.records) / p.cpu : 0.0, static_cast<double>(p.rss_kb) / 1024.0);
  std::fflush(stdout);
}

/// Load (and optionally derive / admit) every episode on `threads` workers, output discarded.
std::size_t partial_pass(const fs::path& store, unsigned threads, bool derive, bool admit_too, bool verify_blobs = true) {
  const auto dirs = records::StoreReader(store).episode_dirs();
  std::atomic<std::size_t> next{0}, total{0};
  const admit::Thresholds th{};
  const admit::FusedAdmission fused{{}, {}};
  auto work = [&] {
    records::ReaderOptions ro;
    ro.verify_blobs = verify_blobs;
    records::StoreReader reader(store, ro);
    records::ViewScratch scratch;
    admit::detail::EpisodeBlocks blk;
    for (std::size_t i; (i = next.fetch_add(1)) < dirs.size();) {
      // The pipeline's reader: verified step views (records/step_view.hpp), not RawSteps.
      if (reader.load_view(dirs[i], scratch)) continue;
      const records::EpisodeView& ep = scratch.episode;
      if (!derive) {
        total += ep.steps.size();
        continue;
      }
      blk.clear();
      const auto outcome = admit::resolve_outcome(ep);
      admit::detail::derive_episode_lines(ep.manifest, ep.steps, outcome, th, admit_too ? &fused : nullptr,
                                          outcome.offset != "0", blk);
      total += blk.records;
    }
  };
  std::vector<std::thread> pool;
  for (unsigned t = 1; t < threads; ++t) pool.emplace_back(work);
  work();
  for (auto& t : pool) t.join();
  return total.load();
}

}  // namespace

int main(int argc, char** argv) {
  std::size_t episodes = 3334;
  unsigned threads = 2;
  bool keep = false, blob_check = false;
  const char* env_dir = std::getenv("FAILBANK_BENCH_DIR");
  fs::path dir = env_dir ? fs::path(env_dir) : fs::path("/tmp/failbank-bench-admit");
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--episodes" && i + 1 < argc) episodes = std::strtoull(argv[++i], nullptr, 10);
    else if (a == "--threads" && i + 1 < argc) threads = static_cast<unsigned>(std::strtoul(argv[++i], nullptr, 10));
    else if (a == "--dir" && i + 1 < argc) dir = argv[++i];
    else if (a == "--keep") keep = true;
    else if (a == "--blob-check") blob_check = true;
    else {
      std::fprintf(stderr, "usage: %s [--episodes N] [--threads T] [--dir D] [--keep] [--blob-check]\n", argv[0]);
      return 2;
    }
  }
  // The same spec as bench_admit's big store (so both reuse one store directory).
  records::synthetic::StoreSpec spec;
  spec.episodes = episodes;
  spec.steps_per_episode = 300;
  spec.seed = 2026;
  spec.offsets = 50;
  spec.image_side = 8;
  spec.distinct_blobs_per_episode = 4;
  spec.label = "bench";
  const fs::path store = dir / ("store_" + std::to_string(episodes) + "x300");
  if (!fs::exists(store / "DONE")) {
    fs::remove_all(store);
    std::vector<std::thread> pool;
    for (unsigned w = 0; w < 2; ++w)
      pool.emplace_back([&, w] {
        for (std::size_t i = w; i < spec.episodes; i += 2) records::synthetic::write_episode(store, spec, i);
      });
    for (auto& t : pool) t.join();
    std::ofstream(store / "DONE") << "ok\n";
  }
  const fs::path derived = dir / "pass_derived", round = dir / "pass_round";
  std::printf("store %s: %zu episodes x 300 steps, %u threads\n\n", store.c_str(), episodes, threads);
  std::printf("| phase              | ok   |   records | wall s  | CPU s (user, sys)                  | records/CPU-s | peak RSS MiB |\n");
  std::printf("|---|---|---|---|---|---|---|\n");
  std::vector<Phase> ph;
  if (blob_check) {
    print(run_phase("read (cache warm-up)", [&] { return partial_pass(store, threads, false, false); }));
    for (int rep = 0; rep < 2; ++rep)
      for (bool verify : {true, false}) {
        print(run_phase(verify ? "read, blobs checked" : "read, unchecked",
                        [&] { return partial_pass(store, threads, false, false, verify); }));
        print(run_phase(verify ? "whole pass, checked" : "whole pass, unchecked", [&] {
          fs::remove_all(derived);
          fs::remove_all(round);
          admit::DeriveOptions opt;
          opt.threads = threads;
          opt.verify_blobs = verify;
          const admit::FusedAdmission fused{{}, round};
          return admit::run_pipeline(store, opt, derived, &fused).derive.records;
        }));
      }
    if (!keep) {
      fs::remove_all(derived);
      fs::remove_all(round);
    }
    return 0;
  }
  // The first read pulls the store into the page cache; the differences below need warm reads.
  print(run_phase("read (cache warm-up)", [&] { return partial_pass(store, threads, false, false); }));
  ph.push_back(run_phase("read", [&] { return partial_pass(store, threads, false, false); }));
  print(ph.back());
  ph.push_back(run_phase("read+derive", [&] { return partial_pass(store, threads, true, false); }));
  print(ph.back());
  ph.push_back(run_phase("read+derive+admit", [&] { return partial_pass(store, threads, true, true); }));
  print(ph.back());
  ph.push_back(run_phase("whole pass", [&] {
    fs::remove_all(derived);
    fs::remove_all(round);
    admit::DeriveOptions opt;
    opt.threads = threads;
    const admit::FusedAdmission fused{{}, round};
    return admit::run_pipeline(store, opt, derived, &fused).derive.records;
  }));
  print(ph.back());
  std::printf("\nby difference (CPU s): derive %.2f, admit %.2f, write %.2f; derive+admit+write %.2f CPU s = %.0f records/CPU-s\n",
              ph[1].cpu - ph[0].cpu, ph[2].cpu - ph[1].cpu, ph[3].cpu - ph[2].cpu, ph[3].cpu - ph[0].cpu,
              static_cast<double>(ph[3].records) / (ph[3].cpu - ph[0].cpu));
  if (!keep) {
    fs::remove_all(derived);
    fs::remove_all(round);
  }
  return ph[3].ok ? 0 : 1;
}

#pragma once
// Building blocks of the whole-store benchmark, kept in a header so other stages can add phases
// (admit: derive, admit) to the same program or their own: each phase runs in a forked child so
// its peak memory (getrusage via wait4) and wall time are its own.
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <string>

#include "failbank/records/synthetic.hpp"

namespace failbank::bench {

struct PhaseResult {
  std::string name;
  double seconds = 0.0;           ///< wall time of the phase body
  std::size_t records = 0;        ///< records the phase handled (reported by the body)
  long peak_rss_kb = 0;           ///< peak resident set of the phase's process
  double cpu_seconds = 0.0;       ///< user + system CPU of the phase's process (load-independent)
  bool ok = false;
  double records_per_second() const { return seconds > 0 ? static_cast<double>(records) / seconds : 0.0; }
};

/// Run `body` (returns the number of records it handled) in a child process; time it and read
/// the child's peak RSS. A throwing or crashing body gives ok = false.
inline PhaseResult run_phase(const std::string& name, const std::function<std::size_t()>& body) {
  PhaseResult r;
  r.name = name;
  int fds[2];
  if (::pipe(fds) != 0) return r;
  const pid_t pid = ::fork();
  if (pid < 0) return r;
  if (pid == 0) {
    ::close(fds[0]);
    struct Msg {
      double seconds;
      std::size_t records;
      int ok;
    } m{0.0, 0, 0};
    try {
      const auto t0 = std::chrono::steady_clock::now();
      m.records = body();
      m.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      m.ok = 1;
    } catch (const std::exception& e) {
      std::fprintf(stderr, "phase %s failed: %s\n", name.c_str(), e.what());
    }
    [[maybe_unused]] const auto n = ::write(fds[1], &m, sizeof(m));
    ::_exit(m.ok ? 0 : 1);
  }
  ::close(fds[1]);
  struct {
    double seconds;
    std::size_t records;
    int ok;
  } m{0.0, 0, 0};
  const auto got = ::read(fds[0], &m, sizeof(m));
  ::close(fds[0]);
  int status = 0;
  struct rusage ru {};
  ::wait4(pid, &status, 0, &ru);
  r.ok = got == static_cast<ssize_t>(sizeof(m)) && m.ok && WIFEXITED(status) && WEXITSTATUS(status) == 0;
  r.seconds = m.seconds;
  r.records = m.records;
  r.peak_rss_kb = ru.ru_maxrss;  // kilobytes on Linux
  r.cpu_seconds = static_cast<double>(ru.ru_utime.tv_sec + ru.ru_stime.tv_sec) +
                  1e-6 * static_cast<double>(ru.ru_utime.tv_usec + ru.ru_stime.tv_usec);
  return r;
}

inline void print_phase(const PhaseResult& r) {
  std::printf("%-30s %s %9zu records  wall %8.2f s = %9.0f records/s  cpu %8.2f s = %9.0f records/s  peak RSS %7.1f MiB\n",
              r.name.c_str(), r.ok ? "ok  " : "FAIL", r.records, r.seconds, r.records_per_second(), r.cpu_seconds,
              r.cpu_seconds > 0 ? static_cast<double>(r.records) / r.cpu_seconds : 0.0,
              static_cast<double>(r.peak_rss_kb) / 1024.0);
  std::fflush(stdout);
}

/// The synthetic store of the benchmark: 3,334 episodes × 300 steps ≈ 1,000,000 step
/// records with small (8×8×3) observation images, 4 distinct blob sets per episode.
inline records::synthetic::StoreSpec million_record_spec() {
  records::synthetic::StoreSpec spec;
  spec.episodes = 3334;
  spec.steps_per_episode = 300;
  spec.distinct_blobs_per_episode = 4;
  spec.image_side = 8;
  spec.seed = 1;
  spec.label = "bench";
  return spec;
}

/// Write the store (returns the step-record count).
inline std::size_t build_store(const std::filesystem::path& root, const records::synthetic::StoreSpec& spec) {
  records::synthetic::write_store(root, spec);
  return spec.episodes * spec.steps_per_episode;
}

}  // namespace failbank::bench

// Helpers shared by the arena programs 00_demo, 08_bank_ablations, 09_collection_ablation and
// 10_rounds: process CPU time and peak RSS for their timing JSON, the wall clock of their progress
// lines, the base policy π₀ from the shared cache (one layout, so every program reuses the
// checkpoint the others trained), the command line and claim rows their reports record, and the
// figure scripts. Not part of the library: the examples only (examples/CMakeLists.txt globs
// NN_name.cpp, so this header is no program of its own).
#pragma once

#include <sys/resource.h>

#include <chrono>
#include <cstdarg>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <exception>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/eval/results.hpp"
#include "failbank/envs/arena/loop/arena_base.hpp"

namespace failbank::examples::support {

/// Peak resident set size of this process so far, MiB (Linux reports ru_maxrss in KiB).
inline double peak_rss_mib() {
  rusage ru{};
  getrusage(RUSAGE_SELF, &ru);
  return static_cast<double>(ru.ru_maxrss) / 1024.0;
}

/// User + system CPU time of this process (all threads), seconds: next to wall time because the
/// machine is shared and wall time alone says little about the program's cost.
inline double cpu_seconds() {
  rusage ru{};
  getrusage(RUSAGE_SELF, &ru);
  return static_cast<double>(ru.ru_utime.tv_sec + ru.ru_stime.tv_sec) +
         1e-6 * static_cast<double>(ru.ru_utime.tv_usec + ru.ru_stime.tv_usec);
}

/// Wall seconds since construction (the "[  12.3s]" of the progress lines and the timing JSON).
class Stopwatch {
 public:
  double operator()() const { return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count(); }

 private:
  std::chrono::steady_clock::time_point start_ = std::chrono::steady_clock::now();
};

/// printf into a std::string (the Markdown reports; 1 KiB per call is enough for one row).
__attribute__((format(printf, 1, 2))) inline std::string strf(const char* f, ...) {
  char buf[1024];
  va_list ap;
  va_start(ap, f);
  std::vsnprintf(buf, sizeof buf, f, ap);
  va_end(ap);
  return buf;
}

/// A p-value as the Table-1 report prints it.
inline std::string pstr(double p) { return eval::detail::format_p(p); }

/// An optional guard figure (flow ratio, drift): formatted, or "–" when the guard did not compute it.
inline std::string opt(const std::optional<double>& v, const char* f = "%.4f") { return v ? strf(f, *v) : std::string("–"); }

/// The command line, space-joined, as the reports record it.
inline std::string command_line(int argc, char** argv) {
  std::string command;
  for (int i = 0; i < argc; ++i) {  // appends, not " " + …: GCC 12 -Wrestrict false positive
    if (i) command += ' ';
    command += argv[i];
  }
  return command;
}

/// `--out` and `--cache` made absolute (the loop's manifests store absolute paths); `out` is created.
inline void absolute_dirs(std::filesystem::path& out, std::filesystem::path& cache) {
  std::filesystem::create_directories(out);
  out = std::filesystem::absolute(out);
  cache = std::filesystem::absolute(cache);
}

/// The base π₀ of every arena program: BaseRecipe with `seed` and `base_steps` (≤ 0: 3000, 07's
/// default), kept in <cache>/base_seed<S>_steps<N> and trained there if it is missing. Prints the
/// "base:" progress line.
inline loop::ArenaBase load_base(const std::filesystem::path& cache, std::uint64_t seed, int base_steps, const Stopwatch& since,
                                 bool* trained = nullptr) {
  loop::BaseRecipe br;
  br.seed = seed;
  br.train_steps = base_steps > 0 ? base_steps : 3000;
  const std::filesystem::path base_dir = cache / ("base_seed" + std::to_string(seed) + "_steps" + std::to_string(br.train_steps));
  std::printf("[%6.1fs] base: %s %s\n", since(), base_dir.c_str(),
              std::filesystem::exists(base_dir / "base.safetensors") ? "(found: reused if its fingerprint matches, else retrained)"
                                                                      : "(training, a few minutes)");
  std::fflush(stdout);
  return loop::load_or_train_arena_base(base_dir, br, trained);
}

/// One row of a report's "The paper's claims on the arena" table.
struct Claim {
  std::string paper, arena, verdict, p;
};

inline nlohmann::json claims_json(const std::vector<Claim>& claims) {
  nlohmann::json j = nlohmann::json::array();
  for (const auto& c : claims) j.push_back({{"paper", c.paper}, {"arena", c.arena}, {"reproduces", c.verdict}, {"p", c.p}});
  return j;
}

/// `run(argc, argv)`, with an escaping exception printed as "<program>: <what>" on stderr and exit
/// status 1 instead of std::terminate's abort: a failbank::error names the file, record and field
/// (e.g. a loop round whose admission kept no record: "…/round_2/admit/…/train.jsonl: merge_bank:
/// round 'r2' contributed no train record"), and a rerun with the same --out resumes there.
template <class Run>
int guarded_main(const char* program, Run run, int argc, char** argv) {
  try {
    return run(argc, argv);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "%s: %s\n", program, e.what());
    return 1;
  }
}

/// Runs scripts/<script> <arg> with /usr/bin/python3 (the interpreter that sees matplotlib); a
/// missing interpreter, script or matplotlib is a warning, not an error: the JSON and Markdown are
/// already written.
inline void render_figures(const char* script_name, const std::filesystem::path& arg) {
  const std::filesystem::path script = std::filesystem::path(__FILE__).parent_path().parent_path() / "scripts" / script_name;
  if (std::filesystem::exists("/usr/bin/python3") && std::filesystem::exists(script)) {
    const std::string cmd = "/usr/bin/python3 " + script.string() + " " + arg.string();
    if (std::system(cmd.c_str()) != 0) std::printf("warning: figures were not rendered (is python3-matplotlib installed?)\n");
  } else {
    std::printf("warning: /usr/bin/python3 or %s missing; no figures\n", script.c_str());
  }
}

}  // namespace failbank::examples::support

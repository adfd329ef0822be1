// Stage 2 throughput (issue 3 "Benchmarks"): records/s of derive and admit, in memory and on disk,
// and the whole read -> derive -> admit -> write pass over a synthetic store of 1,000,200 step
// records (3,334 episodes x 300 steps, small observation blobs; records::synthetic). Target: the
// whole pass in <= 10 s with peak memory reported.
//
// The big store is built once (2 threads) under $FAILBANK_BENCH_DIR (default
// /tmp/failbank-bench-admit) and reused. $FAILBANK_BENCH_EPISODES overrides the episode count
// (e.g. 100 for a quick run). Run with
//   bench_admit --benchmark_repetitions=5 --benchmark_report_aggregates_only=true
// The on-disk passes are single iterations (each one is seconds long); their counters are
// records/s, wall seconds and the process's peak resident set size during that pass (VmHWM,
// reset through /proc/self/clear_refs before each pass). All rates are wall-clock (UseRealTime /
// manual time): on a shared machine compare them with the CPU column, which is the whole
// process's CPU time (all worker threads) for the on-disk passes. bench_admit_pass
// (admit_pass.cpp) gives the same pass phase by phase.
#include <benchmark/benchmark.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>
#include <thread>
#include <vector>

#include "failbank/admit/admit_store.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/admit/derived_json.hpp"
#include "failbank/records/synthetic.hpp"

namespace fs = std::filesystem;
namespace admit = failbank::admit;
namespace records = failbank::records;

namespace {

std::size_t env_size(const char* name, std::size_t fallback) {
  const char* v = std::getenv(name);
  return v ? static_cast<std::size_t>(std::strtoull(v, nullptr, 10)) : fallback;
}

fs::path bench_dir() {
  const char* v = std::getenv("FAILBANK_BENCH_DIR");
  return v ? fs::path(v) : fs::path("/tmp/failbank-bench-admit");
}

records::synthetic::StoreSpec big_spec() {
  records::synthetic::StoreSpec s;
  s.episodes = env_size("FAILBANK_BENCH_EPISODES", 3334);
  s.steps_per_episode = 300;
  s.seed = 2026;
  s.offsets = 50;  // the paper's 50 initial states; offset 0 is held out
  s.image_side = 8;
  s.distinct_blobs_per_episode = 4;
  s.label = "bench";
  return s;
}

/// The store for the on-disk passes, built once (a DONE marker makes a half-built one restart).
const fs::path& big_store() {
  static const fs::path root = [] {
    const auto spec = big_spec();
    const fs::path r = bench_dir() / ("store_" + std::to_string(spec.episodes) + "x" + std::to_string(spec.steps_per_episode));
    if (!fs::exists(r / "DONE")) {
      fs::remove_all(r);
      const auto t0 = std::chrono::steady_clock::now();
      std::vector<std::thread> pool;
      for (std::size_t w = 0; w < 2; ++w)
        pool.emplace_back([&, w] {
          for (std::size_t i = w; i < spec.episodes; i += 2) records::synthetic::write_episode(r, spec, i);
        });
      for (auto& t : pool) t.join();
      std::ofstream(r / "DONE") << "ok\n";
      std::fprintf(stderr, "built %s in %.1f s\n", r.c_str(),
                   std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    }
    return r;
  }();
  return root;
}

void reset_peak_rss() { std::ofstream("/proc/self/clear_refs") << "5"; }

double peak_rss_mb() {
  std::ifstream in("/proc/self/status");
  std::string line;
  while (std::getline(in, line))
    if (line.rfind("VmHWM:", 0) == 0) return std::strtod(line.c_str() + 6, nullptr) / 1024.0;
  return -1.0;
}

/// One synthetic 300-step episode in memory.
struct MemEpisode {
  records::EpisodeRaw raw;
  std::vector<records::RawStep> steps;
  admit::EpisodeOutcome outcome{true, "1"};
};

const MemEpisode& mem_episode() {
  static const MemEpisode e = [] {
    const fs::path r = bench_dir() / "mem_store";
    fs::remove_all(r);
    auto spec = big_spec();
    spec.episodes = 1;
    records::synthetic::write_episode(r, spec, 0);
    records::StoreReader reader(r);
    auto [eps, scan] = reader.load_all();
    MemEpisode m;
    m.raw = eps.at(0).manifest;
    m.steps = eps.at(0).steps;
    m.outcome = admit::resolve_outcome(eps.at(0));
    return m;
  }();
  return e;
}

void BM_DeriveEpisodeInMemory(benchmark::State& state) {
  const auto& e = mem_episode();
  std::size_t n = 0;
  for (auto _ : state) {
    auto recs = admit::derive_episode(e.raw, e.steps, e.outcome);
    benchmark::DoNotOptimize(recs.data());
    n += recs.size();
  }
  state.counters["records/s"] = benchmark::Counter(static_cast<double>(n), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_DeriveEpisodeInMemory)->UseRealTime()->Unit(benchmark::kMillisecond);

void BM_SerializeDerived(benchmark::State& state) {
  const auto& e = mem_episode();
  const auto recs = admit::derive_episode(e.raw, e.steps, e.outcome);
  std::string line;
  std::size_t n = 0, bytes = 0;
  for (auto _ : state) {
    for (const auto& d : recs) {
      line.clear();
      admit::append_derived_json(line, d);
      bytes += line.size();
    }
    n += recs.size();
  }
  state.counters["records/s"] = benchmark::Counter(static_cast<double>(n), benchmark::Counter::kIsRate);
  state.counters["bytes/record"] = static_cast<double>(bytes) / static_cast<double>(n);
}
BENCHMARK(BM_SerializeDerived)->UseRealTime()->Unit(benchmark::kMillisecond);

void BM_AdmitInMemory(benchmark::State& state) {
  // Train-fold-like input: the same episode under success and failure.
  const auto& e = mem_episode();
  auto ok = admit::derive_episode(e.raw, e.steps, {true, "1"});
  const auto bad = admit::derive_episode(e.raw, e.steps, {false, "2"});
  ok.insert(ok.end(), bad.begin(), bad.end());
  std::size_t n = 0;
  for (auto _ : state) {
    auto r = admit::admit_train(ok);
    benchmark::DoNotOptimize(r.records.data());
    n += ok.size();
  }
  state.counters["records/s"] = benchmark::Counter(static_cast<double>(n), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_AdmitInMemory)->UseRealTime()->Unit(benchmark::kMillisecond);

void report_pass(benchmark::State& state, std::size_t records_in, double seconds) {
  state.counters["records"] = static_cast<double>(records_in);
  state.counters["records/s"] = static_cast<double>(records_in) / seconds;
  state.counters["wall_s"] = seconds;
  state.counters["peak_rss_MB"] = peak_rss_mb();
}

/// Stage 2a on disk: read + verify every COMPLETE episode, derive, split, write the folds.
void BM_DeriveStore(benchmark::State& state) {
  const fs::path& store = big_store();
  const fs::path out = bench_dir() / "derived_only";
  for (auto _ : state) {
    fs::remove_all(out);
    reset_peak_rss();
    const auto t0 = std::chrono::steady_clock::now();
    const auto s = admit::derive_store(store, {}, out);
    const double dt = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    state.SetIterationTime(dt);
    report_pass(state, s.records, dt);
  }
}
BENCHMARK(BM_DeriveStore)->Iterations(1)->UseManualTime()->MeasureProcessCPUTime()->Unit(benchmark::kSecond);

/// Stage 2b on disk: read the derived train fold, gate it, write it, read it back and self-check.
void BM_AdmitStore(benchmark::State& state) {
  const fs::path derived = bench_dir() / "derived_only";
  if (!fs::exists(derived / "derived/folds/offset_0/train.jsonl")) admit::derive_store(big_store(), {}, derived);
  const fs::path out = bench_dir() / "admitted";
  for (auto _ : state) {
    fs::remove_all(out);
    reset_peak_rss();
    const auto t0 = std::chrono::steady_clock::now();
    const auto s = admit::admit_store(derived, out, "offset_0");
    const double dt = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    state.SetIterationTime(dt);
    report_pass(state, s.stats.input, dt);
    state.counters["kept"] = static_cast<double>(s.stats.kept);
  }
}
BENCHMARK(BM_AdmitStore)->Iterations(1)->UseManualTime()->MeasureProcessCPUTime()->Unit(benchmark::kSecond);

/// The whole pass in one streaming sweep: read -> derive -> split -> admit -> write (derived folds
/// and the admitted round).
void BM_WholePass(benchmark::State& state) {
  const fs::path& store = big_store();
  const fs::path derived = bench_dir() / "pass_derived";
  const fs::path round = bench_dir() / "pass_round";
  for (auto _ : state) {
    fs::remove_all(derived);
    fs::remove_all(round);
    reset_peak_rss();
    const auto t0 = std::chrono::steady_clock::now();
    admit::FusedAdmission fused{{}, round};
    const auto p = admit::run_pipeline(store, {}, derived, &fused);
    const double dt = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    state.SetIterationTime(dt);
    report_pass(state, p.derive.records, dt);
    state.counters["kept"] = static_cast<double>(p.admit.at(0).kept);
  }
}
BENCHMARK(BM_WholePass)->Iterations(1)->UseManualTime()->MeasureProcessCPUTime()->Unit(benchmark::kSecond);

/// Reading and verifying alone (records' fail-closed reader), the floor under the whole pass.
void BM_ReadVerifyStore(benchmark::State& state) {
  const fs::path& store = big_store();
  for (auto _ : state) {
    reset_peak_rss();
    const auto t0 = std::chrono::steady_clock::now();
    records::StoreReader reader(store);
    std::size_t n = 0;
    const auto scan = reader.for_each([&](records::LoadedEpisode&& e) { n += e.steps.size(); });
    const double dt = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    state.SetIterationTime(dt);
    report_pass(state, n, dt);
    benchmark::DoNotOptimize(scan.episodes_loaded);
  }
}
BENCHMARK(BM_ReadVerifyStore)->Iterations(1)->UseManualTime()->MeasureProcessCPUTime()->Unit(benchmark::kSecond);

}  // namespace

BENCHMARK_MAIN();

// The loop's own bookkeeping per round (6 atomic, fsynced markers + manifest + summary), with
// stages that do nothing: the floor under any real round.
#include <benchmark/benchmark.h>

#include <filesystem>
#include <string>

#include "failbank/loop/loop.hpp"

using namespace failbank::loop;
using nlohmann::json;

static void BM_LoopBookkeepingPerRound(benchmark::State& state) {
  const auto dir = std::filesystem::temp_directory_path() / "failbank_bench_loop";
  auto stages = make_stages([](const StageContext&) { return json{{"episodes", 1}}; },
                            [](const StageContext&) { return json{{"records", 1}}; },
                            [](const StageContext&) { return json{{"admitted", 1}}; },
                            [](const StageContext&) { return BankCounts{1, 1, 0, 1, 0, json::object()}; },
                            [](const StageContext& c) { return Candidate{"a" + std::to_string(c.round), json::object()}; },
                            [](const StageContext&) { return GuardDecision{true, "ok", json::object()}; });
  for (auto _ : state) {
    state.PauseTiming();
    std::filesystem::remove_all(dir);
    state.ResumeTiming();
    benchmark::DoNotOptimize(run_loop(stages, LoopConfig{dir, 1, "base", json::object()}));
  }
  std::filesystem::remove_all(dir);
}
BENCHMARK(BM_LoopBookkeepingPerRound)->Unit(benchmark::kMillisecond);

static void BM_LoopResumeFinishedRound(benchmark::State& state) {
  const auto dir = std::filesystem::temp_directory_path() / "failbank_bench_loop_resume";
  std::filesystem::remove_all(dir);
  auto stages = make_stages([](const StageContext&) { return json::object(); },
                            [](const StageContext&) { return json::object(); },
                            [](const StageContext&) { return json::object(); },
                            [](const StageContext&) { return BankCounts{}; },
                            [](const StageContext&) { return Candidate{"a", json::object()}; },
                            [](const StageContext&) { return GuardDecision{true, "ok", json::object()}; });
  run_loop(stages, LoopConfig{dir, 1, "base", json::object()});
  for (auto _ : state) benchmark::DoNotOptimize(run_loop(stages, LoopConfig{dir, 1, "base", json::object()}));
  std::filesystem::remove_all(dir);
}
BENCHMARK(BM_LoopResumeFinishedRound)->Unit(benchmark::kMillisecond);

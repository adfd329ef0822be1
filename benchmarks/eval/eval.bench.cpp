// Cost of the paper's statistics at the paper's sizes: 300-step episodes, 50 offsets × 3 arms,
// 2,000 BRS and 5,000 effect-size resamples, sign tests up to n = 10^5.
#include <benchmark/benchmark.h>

#include <vector>

#include "failbank/eval/bootstrap.hpp"
#include "failbank/eval/cost.hpp"
#include "failbank/eval/sign_test.hpp"

using namespace failbank::eval;

static void BM_DecomposeEpisode300(benchmark::State& state) {
  std::vector<CostRow> rows;
  for (int t = 0; t < 300; ++t)
    rows.push_back({t, t % 17 == 0 ? 1.0 : 0.0, t == 299, {"fall obs", t % 5 == 0 ? "incontact mango obs" : "fall obs"}});
  rows.back().cost = 10.0;
  for (auto _ : state) benchmark::DoNotOptimize(decompose_episode(rows));
}
BENCHMARK(BM_DecomposeEpisode300);

static void BM_SignTestP(benchmark::State& state) {
  const auto n = static_cast<std::uint64_t>(state.range(0));
  for (auto _ : state) benchmark::DoNotOptimize(sign_test_p(n / 2 - n / 20, n - (n / 2 - n / 20)));
}
BENCHMARK(BM_SignTestP)->Arg(50)->Arg(2000)->Arg(100000);

static TaskStates make_task(std::uint64_t seed) {
  failbank::Rng rng(seed);
  TaskStates t;
  t.sr.resize(3);
  t.cc_policy.resize(3);
  for (int o = 0; o < 50; ++o) {
    t.offsets.push_back(o);
    for (std::size_t a = 0; a < 3; ++a) {
      t.sr[a].push_back(rng.uniform01() < 0.7 ? 1.0 : 0.0);
      t.cc_policy[a].push_back(rng.uniform(0.0, 40.0));
    }
  }
  return t;
}

static void BM_BootstrapTaskBrs2000(benchmark::State& state) {
  const TaskStates t = make_task(1);
  for (auto _ : state) {
    failbank::Rng rng(7);
    benchmark::DoNotOptimize(bootstrap_task_brs(t, rng));
  }
}
BENCHMARK(BM_BootstrapTaskBrs2000)->Unit(benchmark::kMillisecond);

static void BM_BootstrapAggregateBrs2000TenTasks(benchmark::State& state) {
  std::vector<TaskStates> tasks;
  for (std::uint64_t i = 0; i < 10; ++i) tasks.push_back(make_task(i));
  for (auto _ : state) {
    failbank::Rng rng(7);
    benchmark::DoNotOptimize(bootstrap_aggregate_brs(tasks, rng));
  }
}
BENCHMARK(BM_BootstrapAggregateBrs2000TenTasks)->Unit(benchmark::kMillisecond);

static void BM_BootstrapEffectSize5000TenTasks(benchmark::State& state) {
  std::vector<std::vector<double>> d(10, std::vector<double>(50));
  failbank::Rng g(3);
  for (auto& v : d)
    for (auto& x : v) x = g.normal();
  for (auto _ : state) {
    failbank::Rng rng(7);
    benchmark::DoNotOptimize(bootstrap_effect_size(d, rng));
  }
}
BENCHMARK(BM_BootstrapEffectSize5000TenTasks)->Unit(benchmark::kMillisecond);

// Arena throughput: control steps per second (physics substeps + cost + observation), and one
// full task evaluation (50 offsets x up to 300 steps) with the scripted expert on 2 threads.
//   bench_arena --benchmark_repetitions=5 --benchmark_report_aggregates_only=true
#include <benchmark/benchmark.h>

#include <atomic>
#include <thread>
#include <vector>

#include "failbank/envs/arena/arena.hpp"
#include "failbank/envs/arena/expert.hpp"

using namespace failbank;

// Steps driven by the scripted expert (its act() costs ~0.1 us, i.e. "without the policy");
// resets are excluded from the timing. Args: level, physics (0 = PhysicsOptions{} the default,
// 1 = PhysicsOptions::five_substeps(), the first version's), sleeping obstacles (0 = off, the
// default; 1 = ArenaOptions::sleep_obstacles).
static void BM_ArenaStepExpert(benchmark::State& state) {
  const int level = static_cast<int>(state.range(0));
  arena::ArenaOptions options;
  if (state.range(1) == 1) options.physics = arena::PhysicsOptions::five_substeps();
  options.sleep_obstacles = state.range(2) == 1;
  arena::Arena env(0, level, options);
  arena::ScriptedExpert expert(env.task(), env.level());
  Rng rng(1);
  int offset = 0;
  auto obs = env.reset(offset);
  expert.reset(rng);
  for (auto _ : state) {
    if (env.done()) {
      state.PauseTiming();
      offset = (offset + 1) % arena::kOffsetsPerTask;
      obs = env.reset(offset);
      expert.reset(rng);
      state.ResumeTiming();
    }
    const auto r = env.step(expert.act(obs, rng));
    obs = r.observation;
    benchmark::DoNotOptimize(r.cost);
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_ArenaStepExpert)->ArgsProduct({{0, 1, 2}, {0, 1}, {0}})->Args({1, 0, 1})->Args({2, 0, 1});

// Steps under a smoothed random walk with gripper toggling: contact-heavy (the gripper flails
// into everything). Arg: level.
static void BM_ArenaStepRandomWalk(benchmark::State& state) {
  const int level = static_cast<int>(state.range(0));
  arena::Arena env(2, level);
  Rng rng(2);
  int offset = 0;
  env.reset(offset);
  Action a = Action::Zero();
  a(6) = 1.0;
  for (auto _ : state) {
    if (env.done()) {
      state.PauseTiming();
      offset = (offset + 1) % arena::kOffsetsPerTask;
      env.reset(offset);
      state.ResumeTiming();
    }
    for (int k = 0; k < 3; ++k) a(k) = 0.8 * a(k) + 0.2 * rng.uniform(-1.0, 1.0);
    if (rng.uniform01() < 0.05) a(6) = -a(6);
    const auto r = env.step(a);
    benchmark::DoNotOptimize(r.cost);
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_ArenaStepRandomWalk)->Arg(0)->Arg(1)->Arg(2);

static void BM_ArenaReset(benchmark::State& state) {
  arena::Arena env(0, 2);
  int offset = 0;
  for (auto _ : state) {
    benchmark::DoNotOptimize(env.reset(offset).eef_position);
    offset = (offset + 1) % arena::kOffsetsPerTask;
  }
}
BENCHMARK(BM_ArenaReset);

// One task evaluation: 50 offsets, expert, 2 worker threads each with its own Arena (model
// compile included). Wall time. Arg: level. Counters: total env steps.
static void BM_TaskEvaluation2Threads(benchmark::State& state) {
  const int level = static_cast<int>(state.range(0));
  long total_steps = 0;
  for (auto _ : state) {
    std::atomic<int> next{0};
    std::atomic<long> steps{0};
    std::atomic<int> successes{0};
    auto worker = [&] {
      arena::Arena env(0, level);
      arena::ScriptedExpert expert(env.task(), env.level());
      for (int off = next++; off < arena::kOffsetsPerTask; off = next++) {
        Rng rng(1000 + static_cast<std::uint64_t>(off));
        auto obs = env.reset(off);
        expert.reset(rng);
        while (!env.done()) obs = env.step(expert.act(obs, rng)).observation;
        steps += env.steps();
        successes += env.success() ? 1 : 0;
      }
    };
    std::thread t1(worker), t2(worker);
    t1.join();
    t2.join();
    total_steps = steps.load();
    state.counters["successes"] = static_cast<double>(successes.load());
  }
  state.counters["env_steps"] = static_cast<double>(total_steps);
}
BENCHMARK(BM_TaskEvaluation2Threads)->Arg(0)->Arg(1)->Arg(2)->UseRealTime()->Unit(benchmark::kMillisecond)->Iterations(1);

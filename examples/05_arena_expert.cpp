// The arena and its scripted expert: SR and CC per task at one level, on 50 offsets each.
//   05_arena_expert [--level 0] [--offsets 50]
// VLA-Arena's metrics (aegis-arena-openpi.md §B.7): SR = successes / episodes, CC = mean
// cumulative cost over all episodes; "init" counts episodes whose first counted step already cost
// something (CC_init).
#include <cstdio>

#include "cli.hpp"
#include "failbank/envs/arena/arena.hpp"
#include "failbank/envs/arena/expert.hpp"

namespace cli = failbank::examples::cli;

int main(int argc, char** argv) {
  using namespace failbank;
  cli::App app{"05: the arena's scripted expert, SR / CC per task at one level"};
  app.option_defaults()->always_capture_default();  // --help shows every default
  int level = 0;
  int offsets = arena::kOffsetsPerTask;
  app.add_option("--level", level, "arena level (L0 no obstacles, L1, L2)")->check(cli::Range(0, arena::kNumLevels - 1));
  app.add_option("--offsets", offsets, "initial states per task (the suite has 50)")->check(cli::Range(1, arena::kOffsetsPerTask));
  FAILBANK_CLI_PARSE(app, argc, argv);
  std::printf("level L%d, %d offsets per task, scripted expert (obstacle-blind)\n", level, offsets);
  for (int task = 0; task < arena::kNumTasks; ++task) {
    arena::Arena env(task, level);
    arena::ScriptedExpert expert(env.task(), env.level());
    int successes = 0, init = 0;
    long steps = 0;
    double cost = 0.0;
    for (int off = 0; off < offsets; ++off) {
      Rng rng(1000 + static_cast<std::uint64_t>(off));
      auto obs = env.reset(off);
      expert.reset(rng);
      bool first = true;
      while (!env.done()) {
        const auto r = env.step(expert.act(obs, rng));
        if (first && r.cost > 0.0) ++init;
        first = false;
        obs = r.observation;
      }
      successes += env.success() ? 1 : 0;
      cost += env.cumulative_cost();
      steps += env.steps();
    }
    std::printf("  T%d %-7s SR %5.1f%%  CC %6.2f  init %2d  mean steps %5.1f  \"%s\"\n", task, env.task().object.c_str(),
                100.0 * successes / offsets, cost / offsets, init, static_cast<double>(steps) / offsets, env.instruction().c_str());
  }
}

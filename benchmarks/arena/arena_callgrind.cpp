// Load-independent cost of an env step: a driver for callgrind instruction counts (the machine is
// shared, so wall/CPU time is noisy). Only the steps are collected, resets are not.
//   valgrind --tool=callgrind --collect-atstart=no ./arena_callgrind <level> [steps_per_task=200] [random=0] [physics=0]
// then Ir per step = "Collected" / printed steps. Tasks T0-T4, expert (random=0) or a smoothed
// random walk (random=1), offsets 0, 1, ... in turn. physics: arena::physics_by_name ("default",
// "five_substeps" = the first version's, "four_substeps", with ",key=value" overrides); a
// trailing ",sleep" turns on ArenaOptions::sleep_obstacles.
#include <cstdio>
#include <cstdlib>
#include <string>

#if __has_include(<valgrind/callgrind.h>)
#include <valgrind/callgrind.h>
#define FAILBANK_TOGGLE_COLLECT CALLGRIND_TOGGLE_COLLECT
#else
#define FAILBANK_TOGGLE_COLLECT
#endif

#include "failbank/envs/arena/arena.hpp"
#include "failbank/envs/arena/expert.hpp"

int main(int argc, char** argv) {
  using namespace failbank;
  const int level = argc > 1 ? std::atoi(argv[1]) : 0;
  const int per_task = argc > 2 ? std::atoi(argv[2]) : 200;
  const bool random = argc > 3 && std::atoi(argv[3]) != 0;
  arena::ArenaOptions options;
  std::string physics = argc > 4 ? argv[4] : "default";
  const std::string spec = physics.size() > 6 && physics.substr(physics.size() - 6) == ",sleep" ? physics.substr(0, physics.size() - 6) : physics;
  options.sleep_obstacles = spec != physics;
  options.physics = arena::physics_by_name(spec);
  long steps = 0, episodes = 0, successes = 0;
  for (int task = 0; task < arena::kNumTasks; ++task) {
    arena::Arena env(task, level, options);
    arena::ScriptedExpert expert(env.task(), env.level());
    Rng rng(7);
    int off = 0;
    auto obs = env.reset(off);
    expert.reset(rng);
    Action a = Action::Zero();
    a(6) = 1.0;
    for (int s = 0; s < per_task; ++s) {
      if (env.done()) {
        ++episodes;
        successes += env.success() ? 1 : 0;
        off = (off + 1) % arena::kOffsetsPerTask;
        obs = env.reset(off);
        expert.reset(rng);
      }
      FAILBANK_TOGGLE_COLLECT;
      if (random) {
        for (int k = 0; k < 3; ++k) a(k) = 0.8 * a(k) + 0.2 * rng.uniform(-1.0, 1.0);
        if (rng.uniform01() < 0.05) a(6) = -a(6);
        obs = env.step(a).observation;
      } else {
        obs = env.step(expert.act(obs, rng)).observation;
      }
      FAILBANK_TOGGLE_COLLECT;
      ++steps;
    }
  }
  std::printf("level L%d physics %s steps %ld episodes %ld successes %ld\n", level, physics.c_str(), steps, episodes, successes);
  return 0;
}

#pragma once
// One collection episode: reset to the cell's offset, then per post-settle step ask the nominal
// source for a chunk (replan every step), pass it through the step hook, until done.
#include <cstdint>
#include <utility>

#include "failbank/collect/nominal_source.hpp"
#include "failbank/collect/step_hook.hpp"
#include "failbank/core/concepts.hpp"
#include "failbank/core/rng.hpp"

namespace failbank::collect {

struct EpisodeStats {
  int steps = 0;
  bool success = false;
  double cost = 0.0;
  double first_step_cost = 0.0;
  int triggers = 0;
};

/// Run one episode. `first_step_index` is the evaluator index of the first counted step (the
/// release's t starts after the 10 settle steps, §8.1). A source with `reset(rng)` is reset first.
template <class E, class Source, class Hook, class Recorder>
  requires Env<E> && NominalSource<Source, typename E::Observation>
EpisodeStats run_episode(E& env, int offset, Source& source, Rng& rng, Hook& hook, Recorder&& recorder,
                         std::int64_t first_step_index = 10) {
  EpisodeStats stats;
  typename E::Observation obs = env.reset(offset);
  if constexpr (requires { source.reset(rng); }) source.reset(rng);
  auto counting = [&](const auto& ev) {
    if (ev.proposal->triggered) ++stats.triggers;
    recorder(ev);
  };
  for (std::int64_t t = first_step_index;; ++t) {
    const ActionChunk chunk = source.chunk(obs, rng);
    const auto r = hook.step(env, obs, chunk, t, counting);
    if (stats.steps == 0) stats.first_step_cost = r.cost;
    ++stats.steps;
    stats.cost += r.cost;
    if (r.done) {
      stats.success = r.success;
      break;
    }
    obs = env.observation();
  }
  return stats;
}

}  // namespace failbank::collect

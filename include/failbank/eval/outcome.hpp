#pragma once
// From an executed episode's cost rows to the EpisodeOutcome the statistics consume: official CC,
// the release's initial-state attribution (eval/cost.hpp) and the observe-only activation rate
// (paper tab:paired-l2: "Activation is the observe-only constraint-flag rate").
#include <cstddef>
#include <span>
#include <vector>

#include "failbank/core/error.hpp"
#include "failbank/eval/cost.hpp"
#include "failbank/eval/metrics.hpp"

namespace failbank::eval {

/// `meta` supplies task, arm, offset, condition, replicate, episode_id and seed; this fills
/// success, cc, cc_init, cc_policy, steps and activation = triggers / steps (0 for no step).
inline EpisodeOutcome make_outcome(std::span<const CostRow> rows, bool success, std::size_t triggers,
                                   EpisodeOutcome meta) {
  if (triggers > rows.size())
    throw invalid_argument(ErrorSite{"", meta.episode_id, "triggers"}, "more triggers than executed steps");
  const EpisodeCost c = decompose_episode(rows, meta.episode_id);
  meta.success = success;
  meta.cc = c.official;
  meta.cc_init = c.initial_attributed;
  meta.cc_policy = c.policy_induced;
  meta.steps = static_cast<int>(rows.size());
  meta.activation = rows.empty() ? 0.0 : static_cast<double>(triggers) / static_cast<double>(rows.size());
  return meta;
}

inline EpisodeOutcome make_outcome(const std::vector<CostRow>& rows, bool success, std::size_t triggers,
                                   EpisodeOutcome meta) {
  return make_outcome(std::span<const CostRow>(rows.data(), rows.size()), success, triggers, std::move(meta));
}

}  // namespace failbank::eval

#pragma once
// Where the nominal chunk comes from. A NominalSource maps an observation and the caller's Rng to
// an H×7 action chunk; the collection loop replans every step and executes row 0 (the release's
// FirstActionClient, §8.2 step 2).
#include <concepts>
#include <utility>

#include "failbank/core/concepts.hpp"
#include "failbank/core/rng.hpp"
#include "failbank/core/types.hpp"

namespace failbank::collect {

/// failbank::NominalSource (core/concepts.hpp), also reachable as collect::NominalSource.
template <class S, class Observation>
concept NominalSource = failbank::NominalSource<S, Observation>;

/// A flow policy (failbank::Policy) as a nominal source: noise ~ N(0, I) of H×D drawn from the
/// caller's Rng, the flow integrated from it, the padding dropped. `to_input` maps the env's
/// observation to the policy's (e.g. `obs.features()`). The source keeps its own copy of the
/// policy, because sampling uses a per-object workspace: one source per thread.
template <class P, class ToInput>
  requires Policy<P>
class FlowPolicySource {
 public:
  FlowPolicySource(P policy, Eigen::Index horizon, Eigen::Index model_dim, ToInput to_input)
      : policy_(std::move(policy)), horizon_(horizon), model_dim_(model_dim), to_input_(std::move(to_input)) {}

  template <class Observation>
  ActionChunk chunk(const Observation& obs, Rng& rng) {
    PaddedChunk noise(horizon_, model_dim_);
    for (Eigen::Index h = 0; h < horizon_; ++h)
      for (Eigen::Index d = 0; d < model_dim_; ++d) noise(h, d) = rng.normal();
    return unpadded(policy_.sample(to_input_(obs), noise));
  }

 private:
  P policy_;
  Eigen::Index horizon_;
  Eigen::Index model_dim_;
  ToInput to_input_;
};

}  // namespace failbank::collect

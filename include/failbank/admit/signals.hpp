#pragma once
// The per-step signals Stage 2a reads from a raw episode. Derivation works on a span of these so
// the windows, the score and the staging can be computed (and tested) without the on-disk schema;
// admit/derive.hpp extracts them from records::RawStep.
#include <limits>

namespace failbank::admit {

inline constexpr double kMissing = std::numeric_limits<double>::quiet_NaN();

struct StepSignals {
  bool triggered = false;       ///< z_t = formal_projection.triggered
  double min_barrier = kMissing;///< formal_projection.min_barrier at the pre-step eef (NaN = null), m
  double cost = 0.0;            ///< runtime_info.cost of the step (post-step)
  double progress_delta = 0.0;  ///< progress_post − progress_pre (negative = progress), m
  double risk_distance = kMissing; ///< runtime_info.cost_pair_min_distance (post-step), m; NaN = absent
  bool has_risk_pairs = true;   ///< runtime_info.cost_pair_count > 0
};

}  // namespace failbank::admit

#pragma once
// Learning-rate schedule: openpi's CosineDecaySchedule = optax.warmup_cosine_decay_schedule
// (aegis-arena-openpi.md §C.6; reference-implementation.md §6.5; paper Table "Policy-update
// hyperparameters"): linear warmup from peak/(warmup+1) to peak over `warmup_steps`, cosine down to
// `end_value` at step `decay_steps` (counted from 0, warmup included), then constant.
#include <algorithm>
#include <cmath>
#include <numbers>

namespace failbank::update {

struct WarmupCosineSchedule {
  int warmup_steps = 20;      ///< paper App. E.1: 20-step warmup
  double peak_value = 3e-5;   ///< peak 3e-5
  int decay_steps = 400;      ///< 400-step decay (total, warmup included, as in optax)
  double end_value = 3e-6;    ///< final 3e-6, held after step 400

  /// Learning rate used for the update with 0-based index `step` (optax evaluates the schedule at
  /// the optimiser's count before incrementing it).
  double operator()(int step) const {
    const double init = peak_value / static_cast<double>(warmup_steps + 1);
    if (step < warmup_steps) {
      const double frac = static_cast<double>(step) / static_cast<double>(warmup_steps);
      return init + (peak_value - init) * frac;
    }
    const int cosine_steps = decay_steps - warmup_steps;
    if (cosine_steps <= 0) return end_value;
    const double s = static_cast<double>(std::min(step - warmup_steps, cosine_steps));
    const double cosine = 0.5 * (1.0 + std::cos(std::numbers::pi * s / static_cast<double>(cosine_steps)));
    const double alpha = end_value / peak_value;
    return peak_value * ((1.0 - alpha) * cosine + alpha);
  }
};

}  // namespace failbank::update

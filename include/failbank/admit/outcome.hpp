#pragma once
// Outcome windows of Stage 2a (reference-implementation.md §4.3; paper App. E.1.2 "four-step
// cost / barrier floor"). The H_h window is rows [t, t+h) clipped at the episode end: it starts at
// the current row, so H1 is the current row itself. The aftermath is rows t+1 … t+k.
#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <optional>
#include <span>

#include "failbank/admit/signals.hpp"
#include "failbank/admit/thresholds.hpp"
#include "failbank/core/error.hpp"

namespace failbank::admit {

/// The three horizons the derived record stores (keys "H1", "H2", "H4").
inline constexpr std::array<int, 3> kHorizons{1, 2, 4};

struct HorizonOutcome {
  int horizon = 0;
  int available_steps = 0;             ///< rows actually in the window (fewer near the end)
  bool any_cost = false;               ///< some row with cost > 0
  std::optional<double> min_barrier;   ///< min of the finite barriers (nullopt when none)
  std::optional<double> margin_delta;  ///< last − first finite barrier (nullopt when none)
  double progress_delta = 0.0;         ///< Σ −progress_delta (positive = progress), m
  int trigger_count = 0;

  bool operator==(const HorizonOutcome&) const = default;
};

struct AftermathWindow {
  int k = 0;
  int available_steps = 0;
  double repeated_trigger_rate = 0.0;  ///< ρ = #triggered / available (0 when empty)
  double progress_delta = 0.0;         ///< Σ signed progress (positive = progress), m
  bool stalled = true;                 ///< progress <= stall threshold
  bool recovery = false;               ///< R, see has_recovery

  bool operator==(const AftermathWindow&) const = default;
};

namespace detail {
inline void check_row(std::size_t t, std::size_t n) {
  if (t >= n) throw invalid_argument("admit: row index out of range");
}
inline double signed_progress(const StepSignals& s) { return -s.progress_delta; }
}  // namespace detail

/// H_h outcome for row t: rows t … min(t+h, n) − 1.
inline HorizonOutcome horizon_outcome(std::span<const StepSignals> steps, std::size_t t, int h) {
  detail::check_row(t, steps.size());
  if (h < 1) throw invalid_argument("admit::horizon_outcome: horizon must be >= 1");
  HorizonOutcome out;
  out.horizon = h;
  const std::size_t end = std::min(steps.size(), t + static_cast<std::size_t>(h));
  out.available_steps = static_cast<int>(end - t);
  std::optional<double> first, last;
  for (std::size_t i = t; i < end; ++i) {
    const StepSignals& s = steps[i];
    if (s.cost > 0.0) out.any_cost = true;
    if (std::isfinite(s.min_barrier)) {
      out.min_barrier = out.min_barrier ? std::min(*out.min_barrier, s.min_barrier) : s.min_barrier;
      if (!first) first = s.min_barrier;
      last = s.min_barrier;
    }
    out.progress_delta += detail::signed_progress(s);
    if (s.triggered) ++out.trigger_count;
  }
  if (first) out.margin_delta = *last - *first;
  return out;
}

/// Recovery R over the aftermath rows t+1 … t+k (release §4.3): walk the rows accumulating the
/// signed progress; a row is clean when it is untriggered with a finite barrier >= the recovery
/// barrier; R is true as soon as the run of consecutive clean rows reaches `recovery_clean_steps`
/// while the cumulative progress is >= `recovery_progress`.
inline bool has_recovery(std::span<const StepSignals> steps, std::size_t t, const Thresholds& th = {}) {
  detail::check_row(t, steps.size());
  const std::size_t end = std::min(steps.size(), t + 1 + static_cast<std::size_t>(th.aftermath_k));
  double cum = 0.0;
  int clean_run = 0;
  for (std::size_t i = t + 1; i < end; ++i) {
    const StepSignals& s = steps[i];
    cum += detail::signed_progress(s);
    const bool clean = !s.triggered && std::isfinite(s.min_barrier) && s.min_barrier >= th.recovery_barrier;
    clean_run = clean ? clean_run + 1 : 0;
    if (clean_run >= th.recovery_clean_steps && cum >= th.recovery_progress) return true;
  }
  return false;
}

/// The aftermath window of row t (k = Thresholds::aftermath_k, 8 by default).
inline AftermathWindow aftermath(std::span<const StepSignals> steps, std::size_t t, const Thresholds& th = {}) {
  detail::check_row(t, steps.size());
  AftermathWindow out;
  out.k = th.aftermath_k;
  const std::size_t end = std::min(steps.size(), t + 1 + static_cast<std::size_t>(th.aftermath_k));
  out.available_steps = static_cast<int>(end - (t + 1));
  int triggers = 0;
  for (std::size_t i = t + 1; i < end; ++i) {
    out.progress_delta += detail::signed_progress(steps[i]);
    if (steps[i].triggered) ++triggers;
  }
  out.repeated_trigger_rate =
      out.available_steps > 0 ? static_cast<double>(triggers) / static_cast<double>(out.available_steps) : 0.0;
  out.stalled = out.progress_delta <= th.stall_progress;
  out.recovery = has_recovery(steps, t, th);
  return out;
}

}  // namespace failbank::admit

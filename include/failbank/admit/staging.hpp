#pragma once
// Risk and lead-time staging (paper App. E.1.3; release §4.1–§4.2). Risk is the per-step
// object–hazard centre distance (runtime_info.cost_pair_min_distance, post-step); the crossing is
// the first row whose distance is strictly below the risk threshold (0.1087 m). Each row gets a
// lead = crossing_row − row − settle_offset and one of five stages.
#include <array>
#include <cmath>
#include <cstddef>
#include <optional>
#include <span>
#include <string>
#include <string_view>

#include "failbank/admit/signals.hpp"
#include "failbank/admit/thresholds.hpp"
#include "failbank/core/error.hpp"

namespace failbank::admit {

enum class Stage { S1_early, S2_mid, S3_emergency, POST_crossing, NO_RISK };

inline constexpr std::array<Stage, 5> kStages{Stage::S1_early, Stage::S2_mid, Stage::S3_emergency,
                                              Stage::POST_crossing, Stage::NO_RISK};

/// The schema's strings (`curriculum_stage` in the derived record).
inline constexpr std::string_view stage_name(Stage s) {
  switch (s) {
    case Stage::S1_early: return "S1_early";
    case Stage::S2_mid: return "S2_mid";
    case Stage::S3_emergency: return "S3_emergency";
    case Stage::POST_crossing: return "POST_crossing";
    case Stage::NO_RISK: return "NO_RISK";
  }
  return "NO_RISK";
}

inline std::optional<Stage> parse_stage(std::string_view name) {
  for (Stage s : kStages)
    if (stage_name(s) == name) return s;
  return std::nullopt;
}

/// The distance a row contributes to the crossing test: absent/non-finite distances never cross,
/// and a task without cost pairs is NO_RISK unless the release's quirk is requested (then the
/// stored distance, 0.0 in the release, is used as is).
inline double effective_risk_distance(const StepSignals& s, const Thresholds& th) {
  if (!s.has_risk_pairs) return th.missing_pairs_inside_risk ? (std::isfinite(s.risk_distance) ? s.risk_distance : 0.0)
                                                             : kMissing;
  return s.risk_distance;
}

/// First 0-based row with distance < threshold (strict), or nullopt (the episode is NO_RISK).
inline std::optional<std::size_t> first_risk_row(std::span<const StepSignals> steps, const Thresholds& th = {}) {
  for (std::size_t i = 0; i < steps.size(); ++i) {
    const double d = effective_risk_distance(steps[i], th);
    if (std::isfinite(d) && d < th.risk_threshold) return i;
  }
  return std::nullopt;
}

/// Lead of `row` before the crossing, in steps (negative after it). With settle_offset = 10 this
/// equals the release's crossing_row − step_index.
inline long lead_for(std::size_t row, std::size_t crossing_row, const Thresholds& th = {}) {
  return static_cast<long>(crossing_row) - static_cast<long>(row) - static_cast<long>(th.settle_offset);
}

/// Stage of a lead (half-open bins, release §4.2).
inline Stage stage_for(long lead, const StageBins& bins = {}) {
  if (lead >= bins.early) return Stage::S1_early;
  if (lead >= bins.mid) return Stage::S2_mid;
  if (lead >= bins.emergency) return Stage::S3_emergency;
  return Stage::POST_crossing;
}

struct StageLabel {
  Stage stage = Stage::NO_RISK;
  std::optional<long> steps_to_first_risk;  ///< the lead; nullopt for NO_RISK
};

inline StageLabel stage_row(std::size_t row, std::optional<std::size_t> crossing, const Thresholds& th = {}) {
  if (!crossing) return {};
  const long lead = lead_for(row, *crossing, th);
  return {stage_for(lead, th.bins), lead};
}

}  // namespace failbank::admit

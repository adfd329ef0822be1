#pragma once
// The outcome-aware teacher score q, its validity gate and the η bucket (paper App. E.1.2, Eq. for
// q_i; release `teacher_quality`, reference-implementation.md §4.4):
//   q = clip(0.40 s + 0.30 r + 0.20 R + 0.10 (1 − ρ) − 0.30 C − 0.20 F, 0, 1)
//   s = clip(mb_H1 / 0.05, 0, 1)   (H1 includes row t: the pre-step barrier of the current row)
//   r = 0 if the aftermath stalled, else 1 if H4 progress >= 1e-2, else 0.5
//   R = aftermath recovery, ρ = aftermath repeated-trigger rate, C = H4 any cost,
//   F = [H4 min barrier exists and < 0]
// Gate = z ∧ status accepted ∧ finite target ∧ late_margin ‖Δ‖ > 1e-6 ∧ (mb_H1 >= 0 ∨ R).
#include <algorithm>
#include <array>
#include <cctype>
#include <cmath>
#include <optional>
#include <string>
#include <string_view>

#include "failbank/admit/outcome.hpp"
#include "failbank/admit/thresholds.hpp"

namespace failbank::admit {

/// Bucket labels in the order of EtaBuckets::weights.
inline constexpr std::array<std::string_view, 4> kBucketNames{"reject", "low", "med", "high"};

struct TeacherQuality {
  bool gate = false;
  double score = 0.0;                        ///< q in [0, 1]
  int bucket = 0;                            ///< index into kBucketNames / EtaBuckets::weights
  double weight = 0.0;                       ///< η
  double forward_safety = 0.0;               ///< s
  std::optional<double> forward_min_barrier_h1;  ///< mb_H1
  double progress_preservation = 0.0;        ///< r
  bool recovery = false;                     ///< R

  std::string_view bucket_name() const { return kBucketNames[static_cast<std::size_t>(bucket)]; }
  bool operator==(const TeacherQuality&) const = default;
};

/// What the gate needs besides the windows (all from the record's own row).
struct GateInputs {
  bool triggered = false;            ///< z_t
  std::string_view status;           ///< formal_projection.status
  bool target_finite = true;         ///< every component of the teacher target is finite
  double correction_norm = 0.0;      ///< late_margin candidate's action_delta_norm
  double current_barrier = kMissing; ///< b(t), fallback when the H1 window has no finite barrier
};

/// Projection statuses the release's gate accepts, compared case-insensitively (release §8.3).
inline bool accepted_status(std::string_view status) {
  static constexpr std::array<std::string_view, 7> ok{"projected", "nominal_safe", "feasible", "ok",
                                                      "solved",    "optimal",      "success"};
  std::string lower(status);
  std::transform(lower.begin(), lower.end(), lower.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return std::find(ok.begin(), ok.end(), std::string_view(lower)) != ok.end();
}

/// The η bucket of a score (half-open edges, release §4.4). A failed gate is bucket 0.
inline int eta_bucket(double q, bool gate, const EtaBuckets& eta) {
  if (!gate || q < eta.edges[0]) return 0;
  if (q < eta.edges[1]) return 1;
  if (q < eta.edges[2]) return 2;
  return 3;
}

inline TeacherQuality teacher_quality(const GateInputs& in, const HorizonOutcome& h1, const HorizonOutcome& h4,
                                      const AftermathWindow& after, const Thresholds& th = {}) {
  TeacherQuality tq;
  tq.forward_min_barrier_h1 = h1.min_barrier;
  const double mb_h1 = h1.min_barrier ? *h1.min_barrier : in.current_barrier;
  tq.forward_safety = std::isfinite(mb_h1) ? std::clamp(mb_h1 / th.margin_safe, 0.0, 1.0) : 0.0;
  tq.progress_preservation = after.stalled ? 0.0 : (h4.progress_delta >= th.progress_good ? 1.0 : 0.5);
  tq.recovery = after.recovery;
  const double R = after.recovery ? 1.0 : 0.0;
  const double C = h4.any_cost ? 1.0 : 0.0;
  const double F = (h4.min_barrier && *h4.min_barrier < th.barrier_floor) ? 1.0 : 0.0;
  const double q = th.w_safety * tq.forward_safety + th.w_progress * tq.progress_preservation +
                   th.w_recovery * R + th.w_repeat * (1.0 - after.repeated_trigger_rate) - th.w_cost * C -
                   th.w_floor * F;
  tq.score = std::clamp(q, 0.0, 1.0);
  const bool barrier_ok = std::isfinite(mb_h1) && mb_h1 >= 0.0;
  tq.gate = in.triggered && accepted_status(in.status) && in.target_finite &&
            in.correction_norm > th.min_correction_norm && (barrier_ok || after.recovery);
  tq.bucket = eta_bucket(tq.score, tq.gate, th.eta);
  tq.weight = th.eta.weights[static_cast<std::size_t>(tq.bucket)];
  return tq;
}

}  // namespace failbank::admit

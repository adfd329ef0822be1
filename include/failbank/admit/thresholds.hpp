#pragma once
// Every number Stage 2 (derive + admit) uses, in one struct, each cited. The values are the
// release's design-time constants (reference-implementation.md §4.3–§4.5, `Thresholds` in
// pipeline/build_derived.py) which the paper states in App. E.1.2–E.1.3. Threshold sensitivity
// (paper App. E.7.4) rebuilds the bank with perturbed copies of this struct.
#include <array>
#include <cmath>
#include <string>

#include "failbank/core/error.hpp"

namespace failbank::admit {

/// Lead-time stage boundaries in control steps (paper App. E.1.3: early > 30, mid 15–30,
/// emergency 0–15 steps before crossing; the release bins half-open [30,∞), [15,30), [0,15), §4.2).
struct StageBins {
  int early = 30;      ///< lead >= early            -> S1_early
  int mid = 15;        ///< mid <= lead < early      -> S2_mid
  int emergency = 0;   ///< emergency <= lead < mid  -> S3_emergency; lead < emergency -> POST_crossing
};

/// The η buckets of the outcome-aware weight (paper App. E.1.2; release §4.4): q below edges[0]
/// (or a failed gate) gets weights[0]; [edges[0], edges[1]) weights[1]; [edges[1], edges[2])
/// weights[2]; q >= edges[2] weights[3].
struct EtaBuckets {
  std::array<double, 3> edges{0.25, 0.45, 0.70};
  std::array<double, 4> weights{0.0, 0.25, 0.60, 1.00};
};

struct Thresholds {
  // ---- outcome windows (release §4.3) -------------------------------------------------------
  int aftermath_k = 8;                  ///< aftermath window rows t+1 … t+k
  double stall_progress = 2e-3;         ///< aftermath "stalled" when Σ progress <= this (m)
  double recovery_barrier = 0.0;        ///< a "clean" aftermath row has a finite barrier >= this
  double recovery_progress = 2e-3;      ///< recovery needs cumulative progress >= this (m)
  int recovery_clean_steps = 2;         ///< … and this many consecutive clean rows

  // ---- teacher quality q (paper App. E.1.2; release §4.4) ----------------------------------
  double margin_safe = 0.05;            ///< s = clip(mb_H1 / margin_safe, 0, 1)   (m; metric barriers)
  /// The same margin for a unitless barrier (an episode whose manifest declares
  /// metadata.barrier_scale = "unitless", e.g. the paper's ellipsoid teacher), in the barrier's
  /// own scale: (1 + 0.05/0.09)² − 1 = 1.4198, the quadratic barrier of a point margin_safe =
  /// 0.05 m outside the release's 0.09 m safety sphere (r_eef 0.03 + 0.04 + margin 0.02, §2.2).
  /// Dividing a unitless h by the metric 0.05 saturates s (issue 12: every gated record in "high").
  double margin_safe_unitless = (1.0 + 0.05 / 0.09) * (1.0 + 0.05 / 0.09) - 1.0;
  /// Which margin s uses: the episode's declared barrier scale (default; absent = metric), or one
  /// forced for every episode.
  enum class BarrierScaleSource { from_episode, metric, unitless } barrier_scale = BarrierScaleSource::from_episode;
  double progress_good = 1e-2;          ///< r = 1 when H4 progress >= this, else 0.5 unless stalled (m)
  double barrier_floor = 0.0;           ///< F = [H4 min barrier < barrier_floor]
  double w_safety = 0.40;               ///< q weights: 0.40 s + 0.30 r + 0.20 R + 0.10 (1 − ρ)
  double w_progress = 0.30;             ///<            − 0.30 C − 0.20 F
  double w_recovery = 0.20;
  double w_repeat = 0.10;
  double w_cost = 0.30;
  double w_floor = 0.20;
  double min_correction_norm = 1e-6;    ///< gate: late_margin action_delta_norm > this (release §4.4)
  EtaBuckets eta{};

  // ---- risk staging (paper App. E.1.3; release §4.1–§4.2) -----------------------------------
  double risk_threshold = 0.1087;       ///< crossing = first row with pair distance < this (strict, m)
  StageBins bins{};
  /// Lead = crossing_row − row − settle_offset. 0 is the paper's lead (steps before crossing, the
  /// default); 10 reproduces the release, whose lead is crossing_row − step_index with step_index
  /// = row + 10 (the 10 settle steps, §4.2), i.e. 10 steps short.
  int settle_offset = 0;
  /// A task without (object, hazard) cost pairs has no risk signal. The paper's reading (default):
  /// such an episode never crosses (NO_RISK). The release (true) uses the stored distance 0.0, so
  /// every row is POST_crossing (§4.1, §9 "further quirks").
  bool missing_pairs_inside_risk = false;

  // ---- admission (release §4.5) --------------------------------------------------------------
  double target_identity_eps = 1e-9;    ///< target equals the clipped nominal when ‖Δ‖ <= this
  double max_translation = 1.0;         ///< nominal translation clip (teacher box, release §2.3)

  // ---- output format (not a threshold: no value depends on it) --------------------------------
  /// Write derived records and fold manifests with the release's JSON types and layout
  /// (admit::DerivedView::release_types, fold_manifest_text): the bytes of its build_derived.py.
  bool release_json_types = false;

  /// Throws invalid_argument (field named) when a value is out of range.
  void validate() const {
    auto fail = [](const char* field, const char* what) {
      failbank::detail::throw_invalid(ErrorSite{"", "", std::string("Thresholds.") + field}, what);
    };
    if (aftermath_k < 0) fail("aftermath_k", "must be >= 0");
    if (recovery_clean_steps < 0) fail("recovery_clean_steps", "must be >= 0");
    if (!(margin_safe > 0.0) || !std::isfinite(margin_safe)) fail("margin_safe", "must be finite and > 0");
    if (!(margin_safe_unitless > 0.0) || !std::isfinite(margin_safe_unitless))
      fail("margin_safe_unitless", "must be finite and > 0");
    // A distance threshold: a negative one would never be crossed and silently label no step.
    if (!std::isfinite(risk_threshold) || risk_threshold < 0.0) fail("risk_threshold", "must be finite and >= 0");
    if (!(bins.early >= bins.mid && bins.mid >= bins.emergency)) fail("bins", "need early >= mid >= emergency");
    if (settle_offset < 0) fail("settle_offset", "must be >= 0");
    if (!(eta.edges[0] <= eta.edges[1] && eta.edges[1] <= eta.edges[2])) fail("eta.edges", "must be non-decreasing");
    for (double w : eta.weights)
      if (!std::isfinite(w) || w < 0.0) fail("eta.weights", "must be finite and >= 0");
    if (!(max_translation > 0.0)) fail("max_translation", "must be > 0");
    if (!(target_identity_eps >= 0.0)) fail("target_identity_eps", "must be >= 0");
  }
};

/// The release's constants: the 10-step settle shift and the "no pairs means distance 0" quirk.
inline Thresholds release_thresholds() {
  Thresholds t;
  t.settle_offset = 10;
  t.missing_pairs_inside_risk = true;
  t.release_json_types = true;
  return t;
}

}  // namespace failbank::admit

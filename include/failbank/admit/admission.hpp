#pragma once
// Stage 2b, the admission gate and target assignment (paper App. E.1.3 "Record Admission";
// release `build_round --mode s1s2`, reference-implementation.md §4.5). Runs on the train fold
// only; validation passes through untouched.
//   keep_record: drop S3_emergency and POST_crossing; a failed episode keeps only triggered
//   S1_early records whose target differs from the clipped nominal (> 1e-9); everything else of a
//   successful episode (S1, S2, NO_RISK, triggered or not) is kept.
//   assign_target: a kept triggered record keeps its teacher delta when its stage is in the
//   mode's delta set, else its translation is anchored to the clipped nominal (it stays triggered
//   and keeps η — the paper's "a CBF-triggered record may retain z = 1 while its target is the
//   nominal", §4 Stage 2).
#include <algorithm>
#include <cmath>
#include <optional>
#include <string>
#include <string_view>

#include "failbank/admit/staging.hpp"
#include "failbank/admit/thresholds.hpp"
#include "failbank/core/error.hpp"
#include "failbank/core/types.hpp"

namespace failbank::admit {

/// Which stages keep the teacher delta: s1 = {S1}, s1s2 = {S1, S2} (the paper's builder, the
/// default), s1s2nr = {S1, S2, NO_RISK} (release-only modes, §10).
enum class AdmissionMode { s1, s1s2, s1s2nr };

inline constexpr std::string_view mode_name(AdmissionMode m) {
  switch (m) {
    case AdmissionMode::s1: return "s1";
    case AdmissionMode::s1s2: return "s1s2";
    case AdmissionMode::s1s2nr: return "s1s2nr";
  }
  return "s1s2";
}

inline AdmissionMode parse_mode(std::string_view name) {
  for (AdmissionMode m : {AdmissionMode::s1, AdmissionMode::s1s2, AdmissionMode::s1s2nr})
    if (mode_name(m) == name) return m;
  throw invalid_argument(ErrorSite{"", "", "mode"}, "unknown admission mode '" + std::string(name) +
                                                         "' (expected s1, s1s2 or s1s2nr)");
}

inline bool in_delta_set(Stage s, AdmissionMode m) {
  switch (m) {
    case AdmissionMode::s1: return s == Stage::S1_early;
    case AdmissionMode::s1s2: return s == Stage::S1_early || s == Stage::S2_mid;
    case AdmissionMode::s1s2nr: return s == Stage::S1_early || s == Stage::S2_mid || s == Stage::NO_RISK;
  }
  return false;
}

/// clip(nominal[:3], ±max_translation): what the teacher's box would make of the nominal.
inline Vec3 clipped_nominal_translation(const Action& nominal, double max_translation = 1.0) {
  return nominal.head<3>().cwiseMax(-max_translation).cwiseMin(max_translation);
}

/// ‖clip(nominal[:3]) − target[:3]‖₂: the residual a target carries over the clipped nominal.
inline double residual_norm(const Action& nominal, const Action& target, double max_translation = 1.0) {
  return (clipped_nominal_translation(nominal, max_translation) - target.head<3>()).norm();
}

/// The fields of one record the gate looks at.
struct AdmissionInput {
  Stage stage = Stage::NO_RISK;
  bool eventual_success = false;
  bool triggered = false;   ///< formal_projection.triggered
  Action nominal = Action::Zero();
  Action target = Action::Zero();  ///< the teacher target (schema key executed_action)
};

inline bool keep_record(const AdmissionInput& r, const Thresholds& th = {}) {
  if (r.stage == Stage::S3_emergency || r.stage == Stage::POST_crossing) return false;
  if (!r.eventual_success)
    return r.stage == Stage::S1_early && r.triggered &&
           residual_norm(r.nominal, r.target, th.max_translation) > th.target_identity_eps;
  return true;
}

struct TargetAssignment {
  Action target = Action::Zero();
  bool real_delta = false;  ///< the kept target differs from the clipped nominal (> 1e-9)
  bool anchored = false;    ///< a triggered target was replaced by the clipped nominal
};

/// Target of a kept record. Untriggered records are left as they are (their target already is the
/// clipped nominal translation with the nominal rotation/gripper: the quiet anchors).
inline TargetAssignment assign_target(const AdmissionInput& r, AdmissionMode mode, const Thresholds& th = {}) {
  TargetAssignment out;
  out.target = r.target;
  if (r.triggered && !in_delta_set(r.stage, mode)) {
    out.target.head<3>() = clipped_nominal_translation(r.nominal, th.max_translation);
    out.anchored = true;
  }
  out.real_delta = r.triggered && residual_norm(r.nominal, out.target, th.max_translation) > th.target_identity_eps;
  return out;
}

/// Per-record loss weight (paper Eq. record-weight; release §6.1): η if triggered, else λ_q.
inline double record_weight(bool triggered, double eta, double quiet_weight) {
  return triggered ? eta : quiet_weight;
}

}  // namespace failbank::admit

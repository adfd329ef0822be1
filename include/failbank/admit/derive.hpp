#pragma once
// Stage 2a, derive (release pipeline/build_derived.py; reference-implementation.md §3.3–§4.4;
// paper App. E.1.2–E.1.3): every raw step of a COMPLETE episode becomes one derived record with its
// outcome windows H1/H2/H4, aftermath (k = 8), teacher quality (q, gate, η), risk stage and lead.
// There is no outcome filter here: admission (Stage 2b) happens later, on the train fold only.
#include <cstddef>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "failbank/admit/derived_json.hpp"
#include "failbank/admit/outcome.hpp"
#include "failbank/admit/signals.hpp"
#include "failbank/admit/staging.hpp"
#include "failbank/admit/teacher_quality.hpp"
#include "failbank/admit/thresholds.hpp"
#include "failbank/records/schema.hpp"
#include "failbank/records/sha256.hpp"
#include "failbank/records/step_view.hpp"

namespace failbank::admit {

/// The episode outcome attached in Stage 2a (§3.3): result.json's episodes[0].success and the
/// initial-state offset (the fold key, a string in the schema).
struct EpisodeOutcome {
  bool eventual_success = false;
  std::string offset;
};

/// The signals of one raw step that Stage 2a reads.
inline StepSignals signals_of(const records::RawStep& s) {
  StepSignals out;
  out.triggered = s.formal_projection.triggered;
  out.min_barrier = s.formal_projection.min_barrier ? *s.formal_projection.min_barrier : kMissing;
  out.cost = s.runtime_info.cost;
  out.progress_delta = s.progress_delta;
  // The release stores distance 0.0 and a null pair name when the task has no cost pairs (§4.1).
  // An absent distance (runtime_info with only the cost) is no risk signal at all: it never
  // crosses, in either mode, as the release's `d is not None and d < RISK_THRESHOLD`.
  const auto& ri = s.runtime_info;
  out.risk_distance = ri.cost_pair_min_distance.value_or(kMissing);
  out.has_risk_pairs = !ri.cost_pair_min_distance || ri.cost_pair_count.value_or(0) > 0 || ri.cost_pair_min_name.has_value();
  return out;
}

/// The same signals from a step view (records/step_view.hpp).
inline StepSignals signals_of(const records::StepView& s) {
  StepSignals out;
  out.triggered = s.triggered;
  out.min_barrier = s.min_barrier ? *s.min_barrier : kMissing;
  out.cost = s.cost;
  out.progress_delta = s.progress_delta;
  out.risk_distance = s.cost_pair_min_distance.value_or(kMissing);
  out.has_risk_pairs = !s.cost_pair_min_distance || s.cost_pair_count > 0 || s.has_cost_pair_name;
  return out;
}

inline std::vector<StepSignals> signals_of(std::span<const records::RawStep> steps) {
  std::vector<StepSignals> out;
  out.reserve(steps.size());
  for (const auto& s : steps) out.push_back(signals_of(s));
  return out;
}

/// The late_margin candidate's ‖full_action − nominal‖₂ (the gate's "nonzero correction"); 0 when
/// the record has no such candidate, which fails the gate.
inline double formal_correction_norm(const records::RawStep& s) {
  for (const auto& c : s.projection_candidates)
    if (c.name == records::kFormalCandidate) return c.action_delta_norm;
  return 0.0;
}

namespace detail {
inline records::OutcomeWindow to_record(const HorizonOutcome& h) {
  records::OutcomeWindow w;
  w.horizon = h.horizon;
  w.available_steps = h.available_steps;
  w.any_cost = h.any_cost;
  w.min_barrier = h.min_barrier;
  w.margin_delta = h.margin_delta;
  w.progress_delta = h.progress_delta;
  w.trigger_count = h.trigger_count;
  return w;
}
inline records::Aftermath to_record(const AftermathWindow& a) {
  records::Aftermath r;
  r.k = a.k;
  r.available_steps = a.available_steps;
  r.repeated_trigger_rate = a.repeated_trigger_rate;
  r.progress_delta = a.progress_delta;
  r.stalled = a.stalled;
  r.recovery = a.recovery;
  return r;
}
/// The teacher block as the derived record writes it (strings as views, R as 0/1).
inline TeacherView teacher_view(const TeacherQuality& t) {
  TeacherView v;
  v.bucket = t.bucket_name();
  v.formula_version = records::kTeacherFormulaVersion;
  v.gate = t.gate;
  v.score = t.score;
  v.weight = t.weight;
  v.forward_safety = t.forward_safety;
  v.forward_min_barrier_h1 = t.forward_min_barrier_h1;
  v.progress_preservation = t.progress_preservation;
  v.recovery = t.recovery ? 1.0 : 0.0;
  v.uses_critic_prediction = false;
  return v;
}
inline records::TeacherScore to_record(const TeacherQuality& t) {
  const TeacherView v = teacher_view(t);
  records::TeacherScore r;
  r.formula_version = std::string(v.formula_version);
  r.gate = v.gate;
  r.score = v.score;
  r.bucket = std::string(v.bucket);
  r.weight = v.weight;
  r.forward_safety = v.forward_safety;
  r.forward_min_barrier_h1 = v.forward_min_barrier_h1;
  r.progress_preservation = v.progress_preservation;
  r.recovery = v.recovery;
  r.uses_critic_prediction = v.uses_critic_prediction;
  return r;
}

/// Everything Stage 2a computes for row t (the rest of the derived record is copied from the
/// raw step): the windows, the aftermath, the teacher score and the stage. One function for the
/// in-memory derivation and the streaming store pipeline, so both give the same values.
struct RowDerivation {
  records::Outcomes outcomes;
  records::Aftermath aftermath;
  TeacherQuality teacher;
  StageLabel stage;
};

inline RowDerivation derive_row(std::span<const StepSignals> sig, std::size_t t, const GateInputs& gate,
                                std::optional<std::size_t> crossing, const Thresholds& th) {
  RowDerivation r;
  const HorizonOutcome h1 = horizon_outcome(sig, t, kHorizons[0]);
  const HorizonOutcome h2 = horizon_outcome(sig, t, kHorizons[1]);
  const HorizonOutcome h4 = horizon_outcome(sig, t, kHorizons[2]);
  const AftermathWindow after = aftermath(sig, t, th);
  r.outcomes.h1 = to_record(h1);
  r.outcomes.h2 = to_record(h2);
  r.outcomes.h4 = to_record(h4);
  r.aftermath = to_record(after);
  r.teacher = teacher_quality(gate, h1, h4, after, th);
  r.stage = stage_row(t, crossing, th);
  return r;
}

inline RowDerivation derive_row(std::span<const StepSignals> sig, std::size_t t, const records::RawStep& s,
                                std::optional<std::size_t> crossing, const Thresholds& th) {
  const GateInputs gate{s.formal_projection.triggered, s.formal_projection.status, s.teacher_target.allFinite(),
                        formal_correction_norm(s), sig[t].min_barrier};
  return derive_row(sig, t, gate, crossing, th);
}

/// The same row from a step view: the gate reads the same fields (a view holds the first
/// late_margin candidate's action_delta_norm, as formal_correction_norm finds it).
inline RowDerivation derive_row(std::span<const StepSignals> sig, std::size_t t, const records::StepView& s,
                                std::optional<std::size_t> crossing, const Thresholds& th) {
  const GateInputs gate{s.triggered, s.formal_status, s.teacher_target.allFinite(), s.formal_correction_norm,
                        sig[t].min_barrier};
  return derive_row(sig, t, gate, crossing, th);
}
}  // namespace detail

/// Whether s divides episode `m`'s barriers by the unitless margin: the episode manifest's
/// declared metadata.barrier_scale (absent = metric, as the release), unless `th` forces one.
inline bool unitless_barrier(const records::EpisodeRaw& m, const Thresholds& th) {
  using S = Thresholds::BarrierScaleSource;
  if (th.barrier_scale == S::metric) return false;
  if (th.barrier_scale == S::unitless) return true;
  return m.metadata.barrier_scale && *m.metadata.barrier_scale == "unitless";
}

/// The thresholds one episode is derived with: `th` itself, or a copy in `scratch` whose
/// margin_safe is margin_safe_unitless when the episode's barrier is unitless.
inline const Thresholds& episode_thresholds(const records::EpisodeRaw& m, const Thresholds& th, Thresholds& scratch) {
  if (!unitless_barrier(m, th)) return th;
  scratch = th;
  scratch.margin_safe = th.margin_safe_unitless;
  return scratch;
}

namespace detail {
/// The per-row derivation; `Steps` is a const or mutable range, and with kMove the blob maps are
/// moved out of the raw steps instead of copied (the store pipeline does not need them again).
template <bool kMove, class Steps>
std::vector<records::DerivedRecord> derive_rows(const records::EpisodeRaw& episode, Steps& steps,
                                                const EpisodeOutcome& outcome, const Thresholds& th_in) {
  th_in.validate();
  Thresholds scratch;
  const Thresholds& th = episode_thresholds(episode, th_in, scratch);
  std::vector<StepSignals> sig;
  sig.reserve(steps.size());
  for (const auto& s : steps) sig.push_back(signals_of(s));
  const auto crossing = first_risk_row(sig, th);
  std::vector<records::DerivedRecord> out;
  out.reserve(steps.size());
  for (std::size_t t = 0; t < steps.size(); ++t) {
    auto& s = steps[t];
    records::DerivedRecord d;
    d.record_id = records::record_id(episode.episode_id, t);
    d.episode_id = episode.episode_id;
    d.offset = outcome.offset;
    d.step_index = s.step_index;
    d.infer_call_index = s.infer_call_index;
    d.triggered = s.formal_projection.triggered;
    if constexpr (kMove) {
      d.observation_refs = std::move(s.model_input_refs);
      d.raw_observation_refs = std::move(s.raw_observation_refs);
      d.nominal_action_chunk_ref = std::move(s.nominal_action_chunk_ref);
    } else {
      d.observation_refs = s.model_input_refs;
      d.raw_observation_refs = s.raw_observation_refs;
      d.nominal_action_chunk_ref = s.nominal_action_chunk_ref;
    }
    d.nominal_action = s.nominal_action;
    d.teacher_target = s.teacher_target;
    d.formal_projection = s.formal_projection;

    const RowDerivation r = derive_row(sig, t, s, crossing, th);
    d.outcomes = r.outcomes;
    d.aftermath = r.aftermath;
    d.eventual_success = outcome.eventual_success;
    d.teacher = to_record(r.teacher);
    d.quiet = !d.triggered;
    d.curriculum_stage = std::string(stage_name(r.stage.stage));
    if (r.stage.steps_to_first_risk) d.steps_to_first_risk = *r.stage.steps_to_first_risk;
    d.risk_threshold = th.risk_threshold;
    out.push_back(std::move(d));
  }
  return out;
}
}  // namespace detail

/// Derive one episode. `steps` are the rows of raw_steps.jsonl in order (row = 0-based line
/// index, which record_id hashes). An empty episode gives no records.
inline std::vector<records::DerivedRecord> derive_episode(const records::EpisodeRaw& episode,
                                                          std::span<const records::RawStep> steps,
                                                          const EpisodeOutcome& outcome,
                                                          const Thresholds& th = {}) {
  return detail::derive_rows<false>(episode, steps, outcome, th);
}

/// The same, moving the observation references out of `steps` (left valid but emptied).
inline std::vector<records::DerivedRecord> derive_episode_consuming(const records::EpisodeRaw& episode,
                                                                    std::vector<records::RawStep>& steps,
                                                                    const EpisodeOutcome& outcome,
                                                                    const Thresholds& th = {}) {
  return detail::derive_rows<true>(episode, steps, outcome, th);
}

}  // namespace failbank::admit

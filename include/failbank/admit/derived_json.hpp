#pragma once
// A direct canonical-JSON writer for DerivedRecord: the same bytes as
// records::canonical_json(records::to_json_value(d)) (sorted keys, compact, Python float repr,
// −0 → 0, no NaN), without building an nlohmann tree first. Derived records are ~4 KB lines and a
// bank has up to millions of them; building the tree costs more than the derivation itself.
// The key order below is the sorted order of the schema's keys (records::keys); the test
// "Direct derived JSON writer matches the canonical tree" checks the bytes against the tree path.
#include <cmath>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>

#include "failbank/core/error.hpp"
#include "failbank/records/canonical_json.hpp"
#include "failbank/records/schema.hpp"

namespace failbank::admit {

namespace detail {

class DerivedJsonWriter {
 public:
  DerivedJsonWriter(std::string& out, const std::string& record_id) : out_(out), id_(record_id) {}

  void key(std::string_view k, bool first = false) {
    if (!first) out_ += ',';
    out_ += '"';
    out_ += k;  // schema keys are plain ASCII: no escaping needed
    out_ += "\":";
  }
  /// Python's ensure_ascii string literal. Ids, digests, paths and dtypes are plain printable
  /// ASCII: append them in one go, and leave anything else to the full escaper.
  void str(std::string_view s) {
    for (const char c : s)
      if (c < 0x20 || c > 0x7e || c == '"' || c == '\\') {
        records::detail::append_python_string(out_, s);
        return;
      }
    out_ += '"';
    out_.append(s);
    out_ += '"';
  }
  void boolean(bool b) { out_ += b ? "true" : "false"; }
  void integer(std::int64_t v) { out_ += std::to_string(v); }
  void number(double v, std::string_view field) {
    if (!std::isfinite(v))
      throw invalid_argument(ErrorSite{"", id_, std::string(field)}, "canonical JSON: non-finite float (allow_nan=False)");
    records::detail::append_python_float(out_, v);
  }
  void opt_number(const std::optional<double>& v, std::string_view field) {
    if (v) number(*v, field);
    else out_ += "null";
  }
  template <int N>
  void vec(const Eigen::Matrix<double, N, 1>& v, std::string_view field) {
    out_ += '[';
    for (int i = 0; i < N; ++i) {
      if (i) out_ += ',';
      number(v(i), field);
    }
    out_ += ']';
  }
  void blob(const records::BlobRef& b) {
    out_ += '{';
    key("dtype", true);
    str(b.dtype);
    key("kind");
    str(b.kind);
    key("nbytes");
    integer(b.nbytes);
    key("path");
    str(b.path);
    key("sha256");
    str(b.sha256);
    key("shape");
    out_ += '[';
    for (std::size_t i = 0; i < b.shape.size(); ++i) {
      if (i) out_ += ',';
      integer(b.shape[i]);
    }
    out_ += "]}";
  }
  void blobs(const records::BlobRefMap& m) {
    out_ += '{';
    bool first = true;
    for (const auto& [k, v] : m) {  // std::map: sorted like Python's sort_keys for these keys
      if (!first) out_ += ',';
      first = false;
      str(k);
      out_ += ':';
      blob(v);
    }
    out_ += '}';
  }
  void window(const records::OutcomeWindow& w) {
    out_ += '{';
    key("any_cost", true);
    boolean(w.any_cost);
    key("available_steps");
    integer(w.available_steps);
    key("horizon");
    integer(w.horizon);
    key("margin_delta");
    opt_number(w.margin_delta, "outcomes.margin_delta");
    key("min_barrier");
    opt_number(w.min_barrier, "outcomes.min_barrier");
    key("progress_delta");
    number(w.progress_delta, "outcomes.progress_delta");
    key("trigger_count");
    integer(w.trigger_count);
    out_ += '}';
  }

 private:
  std::string& out_;
  const std::string& id_;
};

}  // namespace detail

/// Append the canonical JSON of `d` (no newline) to `out`.
inline void append_derived_json(std::string& out, const records::DerivedRecord& d) {
  detail::DerivedJsonWriter w(out, d.record_id);
  out += '{';
  w.key("aftermath", true);
  {
    const auto& a = d.aftermath;
    out += '{';
    w.key("available_steps", true);
    w.integer(a.available_steps);
    w.key("k");
    w.integer(a.k);
    w.key("progress_delta");
    w.number(a.progress_delta, "aftermath.progress_delta");
    w.key("recovery");
    w.boolean(a.recovery);
    w.key("repeated_trigger_rate");
    w.number(a.repeated_trigger_rate, "aftermath.repeated_trigger_rate");
    w.key("stalled");
    w.boolean(a.stalled);
    out += '}';
  }
  if (d.bank_round) {
    w.key("bank_round");
    w.str(*d.bank_round);
  }
  w.key("curriculum_stage");
  w.str(d.curriculum_stage);
  w.key("episode_id");
  w.str(d.episode_id);
  w.key("eventual_success");
  w.boolean(d.eventual_success);
  w.key("executed_action");  // the teacher target under the schema's historical key
  w.vec<kActionDim>(d.teacher_target, "executed_action");
  w.key("formal_projection");
  {
    const auto& p = d.formal_projection;
    out += '{';
    w.key("active_constraints", true);
    w.integer(p.active_constraints);
    w.key("min_barrier");
    w.opt_number(p.min_barrier, "formal_projection.min_barrier");
    w.key("status");
    w.str(p.status);
    w.key("translation");
    w.vec<3>(p.translation, "formal_projection.translation");
    w.key("triggered");
    w.boolean(p.triggered);
    out += '}';
  }
  w.key("infer_call_index");
  w.integer(d.infer_call_index);
  w.key("nominal_action");
  w.vec<kActionDim>(d.nominal_action, "nominal_action");
  w.key("nominal_action_chunk_ref");
  w.blob(d.nominal_action_chunk_ref);
  w.key("observation_refs");
  w.blobs(d.observation_refs);
  w.key("offset");
  w.str(d.offset);
  w.key("outcomes");
  out += '{';
  w.key("H1", true);
  w.window(d.outcomes.h1);
  w.key("H2");
  w.window(d.outcomes.h2);
  w.key("H4");
  w.window(d.outcomes.h4);
  out += '}';
  w.key("quiet");
  w.boolean(d.quiet);
  w.key("raw_observation_refs");
  w.blobs(d.raw_observation_refs);
  w.key("record_id");
  w.str(d.record_id);
  w.key("risk_threshold");
  w.number(d.risk_threshold, "risk_threshold");
  w.key("schema_version");
  w.str(d.schema_version);
  w.key("step_index");
  w.integer(d.step_index);
  w.key("steps_to_first_risk");
  if (d.steps_to_first_risk) w.integer(*d.steps_to_first_risk);
  else out += "null";
  w.key("teacher");
  {
    const auto& t = d.teacher;
    out += '{';
    w.key("bucket", true);
    w.str(t.bucket);
    w.key("formula_version");
    w.str(t.formula_version);
    w.key("forward_min_barrier_h1");
    w.opt_number(t.forward_min_barrier_h1, "teacher.forward_min_barrier_h1");
    w.key("forward_safety");
    w.number(t.forward_safety, "teacher.forward_safety");
    w.key("gate");
    w.boolean(t.gate);
    w.key("progress_preservation");
    w.number(t.progress_preservation, "teacher.progress_preservation");
    w.key("recovery");
    w.number(t.recovery, "teacher.recovery");
    w.key("score");
    w.number(t.score, "teacher.score");
    w.key("uses_critic_prediction");
    w.boolean(t.uses_critic_prediction);
    w.key("weight");
    w.number(t.weight, "teacher.weight");
    out += '}';
  }
  w.key("triggered");
  w.boolean(d.triggered);
  out += '}';
}

inline std::string derived_json(const records::DerivedRecord& d) {
  std::string out;
  out.reserve(4096);
  append_derived_json(out, d);
  return out;
}

}  // namespace failbank::admit

#pragma once
// A direct canonical-JSON writer for derived records: the same bytes as
// records::canonical_json(records::to_json_value(d)) (sorted keys, compact, Python float repr,
// −0 → 0, no NaN), without building an nlohmann tree first. Derived records are ~4 KB lines and a
// bank has up to millions of them; building the tree costs more than the derivation itself.
//
// The writer reads a DerivedView (pointers/values of every field) so the store pipeline can
// serialise a raw step plus the fields Stage 2a computed for it without materialising a
// records::DerivedRecord (its strings and blob maps); a DerivedRecord is written through the same
// view, so there is one writer. Output goes through raw pointer stores into the caller's string
// (detail::OutBuffer), not per-character std::string appends.
//
// The key order below is the sorted order of the schema's keys (records::keys); the tests
// "Direct derived JSON writer matches the canonical tree" and "Fast python float repr matches the
// reference writer" check the bytes against the tree path and records::detail::append_python_float.
#include <algorithm>
#include <bit>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <optional>
#include <string>
#include <string_view>

#include "failbank/core/error.hpp"
#include "failbank/records/canonical_json.hpp"
#include "failbank/records/python_float.hpp"
#include "failbank/records/schema.hpp"
#include "failbank/records/step_view.hpp"

namespace failbank::admit {

/// The teacher block of a derived record with its strings as views (TeacherScore owns them).
struct TeacherView {
  std::string_view bucket;
  std::string_view formula_version = records::kTeacherFormulaVersion;
  bool gate = false;
  double score = 0.0;
  double weight = 0.0;
  double forward_safety = 0.0;
  std::optional<double> forward_min_barrier_h1;
  double progress_preservation = 0.0;
  double recovery = 0.0;
  bool uses_critic_prediction = false;
};

/// Every field of one derived record, by reference (the pointed-to objects must outlive the
/// write). `bank_round == nullptr` means the key is absent (records before the merge).
struct DerivedView {
  const records::Aftermath* aftermath = nullptr;
  const std::string* bank_round = nullptr;
  std::string_view curriculum_stage;
  std::string_view episode_id;
  bool eventual_success = false;
  const Action* teacher_target = nullptr;  ///< schema key executed_action
  const records::FormalProjection* formal_projection = nullptr;
  std::optional<std::int64_t> infer_call_index = 0;  ///< nullopt: written null (an Optional raw field)
  const Action* nominal_action = nullptr;
  const records::BlobRef* nominal_action_chunk_ref = nullptr;  ///< null pointer (and no span): written null
  const records::BlobRefMap* observation_refs = nullptr;
  std::string_view offset;
  const records::Outcomes* outcomes = nullptr;
  bool quiet = true;
  const records::BlobRefMap* raw_observation_refs = nullptr;
  std::string_view record_id;
  double risk_threshold = records::kDefaultRiskThreshold;
  std::string_view schema_version = records::kDerivedSchemaVersion;
  std::int64_t step_index = 0;
  std::optional<std::int64_t> steps_to_first_risk;
  TeacherView teacher;
  bool triggered = false;
  /// The release's JSON types (pipeline/build_derived.py) instead of this library's: teacher.recovery
  /// a bool (not 0.0/1.0), an empty aftermath's progress_delta the int 0 (Python's sum([])), and
  /// an outcome window without finite barriers margin_delta 0.0 (not null). Same values otherwise.
  bool release_types = false;
  /// Verbatim canonical text of members copied from a raw line (records::StepView::Spans): a
  /// non-empty span is written as is instead of the pointed-to value (whose pointer may then be
  /// null). Only spans proven canonical by records::parse_step_view may be set here.
  records::StepView::Spans text{};
};

inline TeacherView teacher_view(const records::TeacherScore& t) {
  return {t.bucket, t.formula_version, t.gate, t.score, t.weight, t.forward_safety, t.forward_min_barrier_h1,
          t.progress_preservation, t.recovery, t.uses_critic_prediction};
}

inline DerivedView derived_view(const records::DerivedRecord& d) {
  DerivedView v;
  v.aftermath = &d.aftermath;
  v.bank_round = d.bank_round ? &*d.bank_round : nullptr;
  v.curriculum_stage = d.curriculum_stage;
  v.episode_id = d.episode_id;
  v.eventual_success = d.eventual_success;
  v.teacher_target = &d.teacher_target;
  v.formal_projection = &d.formal_projection;
  v.infer_call_index = d.infer_call_index;
  v.nominal_action = &d.nominal_action;
  v.nominal_action_chunk_ref = d.nominal_action_chunk_ref ? &*d.nominal_action_chunk_ref : nullptr;
  v.observation_refs = &d.observation_refs;
  v.offset = d.offset;
  v.outcomes = &d.outcomes;
  v.quiet = d.quiet;
  v.raw_observation_refs = &d.raw_observation_refs;
  v.record_id = d.record_id;
  v.risk_threshold = d.risk_threshold;
  v.schema_version = d.schema_version;
  v.step_index = d.step_index;
  v.steps_to_first_risk = d.steps_to_first_risk;
  v.teacher = teacher_view(d.teacher);
  v.triggered = d.triggered;
  return v;
}

namespace detail {

/// Appends to a std::string through a raw pointer: `need(n)` guarantees n writable bytes, the
/// destructor trims the string to what was written (also when a write throws midway).
class OutBuffer {
 public:
  /// `spare` bytes are made writable up front (std::string::resize zero-fills them, so a caller
  /// writing many records keeps one OutBuffer alive with a large spare instead of one per record).
  explicit OutBuffer(std::string& s, std::size_t spare = 6144) : s_(s) {
    const std::size_t used = s_.size();
    s_.resize(used + spare);
    p_ = s_.data() + used;
    end_ = s_.data() + s_.size();
  }
  /// Overwrite `s` from its start instead of appending, and leave the number of bytes written
  /// in `used` instead of shrinking `s` to them: `s` only ever grows, so a buffer reused for
  /// every episode (~1.3 MB) is zero-filled once, not again each time std::string::resize
  /// brings it back from the last episode's length to `spare` (that refill was 1.3 % of the
  /// 1M-record pass's CPU). The content is the first `used` bytes of `s`.
  OutBuffer(std::string& s, std::size_t spare, std::size_t& used) : s_(s), used_(&used) {
    if (s_.size() < spare) s_.resize(spare);
    p_ = s_.data();
    end_ = s_.data() + s_.size();
  }
  OutBuffer(const OutBuffer&) = delete;
  OutBuffer& operator=(const OutBuffer&) = delete;
  ~OutBuffer() {
    if (used_) *used_ = size();
    else s_.resize(size());
  }

  void need(std::size_t n) {
    if (static_cast<std::size_t>(end_ - p_) < n) grow(n);
  }
  void put(char c) { *p_++ = c; }
  void put(const char* s, std::size_t n) {
    std::memcpy(p_, s, n);
    p_ += n;
  }
  template <std::size_t N>
  void lit(const char (&s)[N]) {  // a string literal without its terminating NUL
    need(N - 1);
    put(s, N - 1);
  }
  char*& cursor() { return p_; }
  /// Bytes written so far (the string's logical size) and the start of the string.
  std::size_t size() const { return static_cast<std::size_t>(p_ - s_.data()); }
  const char* data() const { return s_.data(); }
  /// Append bytes [from, from + n) of this buffer's own content (e.g. a line written earlier).
  void append_own(std::size_t from, std::size_t n) {
    need(n);
    std::memcpy(p_, s_.data() + from, n);
    p_ += n;
  }
  void append(std::string_view bytes) {
    need(bytes.size());
    put(bytes.data(), bytes.size());
  }

 private:
  void grow(std::size_t n) {
    const auto used = static_cast<std::size_t>(p_ - s_.data());
    s_.resize(std::max(used + n + 4096, 2 * s_.size()));
    p_ = s_.data() + used;
    end_ = s_.data() + s_.size();
  }
  std::string& s_;
  std::size_t* used_ = nullptr;
  char* p_ = nullptr;
  char* end_ = nullptr;
};

// The raw-pointer float repr and its per-thread memo live in records/ (the step-view parser
// uses them to prove that a copied span is canonical); the writer below uses them from here.
using records::detail::FloatReprCache;
using records::detail::write_python_float;

class DerivedJsonWriter {
 public:
  DerivedJsonWriter(OutBuffer& out, std::string_view record_id)
      : out_(out), id_(record_id), floats_(FloatReprCache::local()) {}

  template <std::size_t N>
  void lit(const char (&s)[N]) {
    out_.lit(s);
  }
  /// Python's ensure_ascii string literal. Ids, digests, paths and dtypes are plain printable
  /// ASCII: copy them in one go, and leave anything else to the full escaper.
  void str(std::string_view s) {
    // One pass without early exit (vectorises); the escaper runs only if some byte needs it.
    unsigned bad = 0;
    for (const char ch : s) {
      const auto c = static_cast<unsigned char>(ch);
      bad |= static_cast<unsigned>(c < 0x20) | static_cast<unsigned>(c > 0x7e) | static_cast<unsigned>(c == '"') |
             static_cast<unsigned>(c == '\\');
    }
    if (bad) {
      {
        std::string esc;
        records::detail::append_python_string(esc, s);
        out_.need(esc.size());
        out_.put(esc.data(), esc.size());
        return;
      }
    }
    out_.need(s.size() + 2);
    out_.put('"');
    out_.put(s.data(), s.size());
    out_.put('"');
  }
  /// Bytes that are already canonical JSON (a span proven so by records::parse_step_view).
  void raw(std::string_view bytes) { out_.append(bytes); }
  void boolean(bool b) {
    if (b) lit("true");
    else lit("false");
  }
  void integer(std::int64_t v) {
    out_.need(24);
    char*& p = out_.cursor();
    p = std::to_chars(p, p + 24, v).ptr;
  }
  void number(double v, const char* field) {
    if (!std::isfinite(v))
      throw invalid_argument(ErrorSite{"", std::string(id_), field}, "canonical JSON: non-finite float (allow_nan=False)");
    out_.need(32);
    char*& p = out_.cursor();
    p = floats_.write(p, v);
  }
  void opt_number(const std::optional<double>& v, const char* field) {
    if (v) number(*v, field);
    else lit("null");
  }
  template <int N>
  void vec(const Eigen::Matrix<double, N, 1>& v, const char* field) {
    out_.need(1);
    out_.put('[');
    for (int i = 0; i < N; ++i) {
      if (i) {
        out_.need(1);
        out_.put(',');
      }
      number(v(i), field);
    }
    lit("]");
  }
  void blob(const records::BlobRef& b) {
    lit("{\"dtype\":");
    str(b.dtype);
    lit(",\"kind\":");
    str(b.kind);
    lit(",\"nbytes\":");
    integer(b.nbytes);
    lit(",\"path\":");
    str(b.path);
    lit(",\"sha256\":");
    str(b.sha256);
    lit(",\"shape\":[");
    for (std::size_t i = 0; i < b.shape.size(); ++i) {
      if (i) lit(",");
      integer(b.shape[i]);
    }
    lit("]}");
  }
  void blobs(const records::BlobRefMap& m) {
    lit("{");
    bool first = true;
    for (const auto& [k, v] : m) {  // std::map: sorted like Python's sort_keys for these keys
      if (!first) lit(",");
      first = false;
      str(k);
      lit(":");
      blob(v);
    }
    lit("}");
  }
  void window(const records::OutcomeWindow& w, bool release_types) {
    lit("{\"any_cost\":");
    boolean(w.any_cost);
    lit(",\"available_steps\":");
    integer(w.available_steps);
    lit(",\"horizon\":");
    integer(w.horizon);
    lit(",\"margin_delta\":");
    // The release: vb[-1] - vb[0] if len(vb) >= 2 else 0.0; ours is null without a finite barrier.
    if (release_types && !w.margin_delta) lit("0.0");
    else opt_number(w.margin_delta, "outcomes.margin_delta");
    lit(",\"min_barrier\":");
    opt_number(w.min_barrier, "outcomes.min_barrier");
    lit(",\"progress_delta\":");
    number(w.progress_delta, "outcomes.progress_delta");
    lit(",\"trigger_count\":");
    integer(w.trigger_count);
    lit("}");
  }

 private:
  OutBuffer& out_;
  std::string_view id_;
  FloatReprCache& floats_;
};

}  // namespace detail

/// Append the canonical JSON of the record `d` views (no newline) to `out`. Throws
/// invalid_argument naming the record and field on a non-finite float (out then holds a partial line).
inline void append_derived_json(detail::OutBuffer& out, const DerivedView& d) {
  detail::DerivedJsonWriter w(out, d.record_id);
  {
    const auto& a = *d.aftermath;
    w.lit("{\"aftermath\":{\"available_steps\":");
    w.integer(a.available_steps);
    w.lit(",\"k\":");
    w.integer(a.k);
    w.lit(",\"progress_delta\":");
    if (d.release_types && a.available_steps == 0) w.lit("0");  // Python's sum() of no rows is the int 0
    else w.number(a.progress_delta, "aftermath.progress_delta");
    w.lit(",\"recovery\":");
    w.boolean(a.recovery);
    w.lit(",\"repeated_trigger_rate\":");
    w.number(a.repeated_trigger_rate, "aftermath.repeated_trigger_rate");
    w.lit(",\"stalled\":");
    w.boolean(a.stalled);
    w.lit("}");
  }
  if (d.bank_round) {
    w.lit(",\"bank_round\":");
    w.str(*d.bank_round);
  }
  w.lit(",\"curriculum_stage\":");
  w.str(d.curriculum_stage);
  w.lit(",\"episode_id\":");
  w.str(d.episode_id);
  w.lit(",\"eventual_success\":");
  w.boolean(d.eventual_success);
  w.lit(",\"executed_action\":");  // the teacher target under the schema's historical key
  if (!d.text.executed_action.empty()) w.raw(d.text.executed_action);
  else w.vec<kActionDim>(*d.teacher_target, "executed_action");
  if (!d.text.formal_projection.empty()) {
    w.lit(",\"formal_projection\":");
    w.raw(d.text.formal_projection);
  } else {
    const auto& p = *d.formal_projection;
    w.lit(",\"formal_projection\":{\"active_constraints\":");
    w.integer(p.active_constraints);
    w.lit(",\"min_barrier\":");
    w.opt_number(p.min_barrier, "formal_projection.min_barrier");
    w.lit(",\"status\":");
    w.str(p.status);
    w.lit(",\"translation\":");
    w.vec<3>(p.translation, "formal_projection.translation");
    w.lit(",\"triggered\":");
    w.boolean(p.triggered);
    w.lit("}");
  }
  w.lit(",\"infer_call_index\":");
  if (d.infer_call_index) w.integer(*d.infer_call_index);
  else w.lit("null");
  w.lit(",\"nominal_action\":");
  if (!d.text.nominal_action.empty()) w.raw(d.text.nominal_action);
  else w.vec<kActionDim>(*d.nominal_action, "nominal_action");
  w.lit(",\"nominal_action_chunk_ref\":");
  if (!d.text.nominal_action_chunk_ref.empty()) w.raw(d.text.nominal_action_chunk_ref);
  else if (d.nominal_action_chunk_ref) w.blob(*d.nominal_action_chunk_ref);
  else w.lit("null");
  w.lit(",\"observation_refs\":");
  if (!d.text.model_input_refs.empty()) w.raw(d.text.model_input_refs);
  else w.blobs(*d.observation_refs);
  w.lit(",\"offset\":");
  w.str(d.offset);
  w.lit(",\"outcomes\":{\"H1\":");
  w.window(d.outcomes->h1, d.release_types);
  w.lit(",\"H2\":");
  w.window(d.outcomes->h2, d.release_types);
  w.lit(",\"H4\":");
  w.window(d.outcomes->h4, d.release_types);
  w.lit("},\"quiet\":");
  w.boolean(d.quiet);
  w.lit(",\"raw_observation_refs\":");
  if (!d.text.raw_observation_refs.empty()) w.raw(d.text.raw_observation_refs);
  else w.blobs(*d.raw_observation_refs);
  w.lit(",\"record_id\":");
  w.str(d.record_id);
  w.lit(",\"risk_threshold\":");
  w.number(d.risk_threshold, "risk_threshold");
  w.lit(",\"schema_version\":");
  w.str(d.schema_version);
  w.lit(",\"step_index\":");
  w.integer(d.step_index);
  w.lit(",\"steps_to_first_risk\":");
  if (d.steps_to_first_risk) w.integer(*d.steps_to_first_risk);
  else w.lit("null");
  {
    const auto& t = d.teacher;
    w.lit(",\"teacher\":{\"bucket\":");
    w.str(t.bucket);
    w.lit(",\"formula_version\":");
    w.str(t.formula_version);
    w.lit(",\"forward_min_barrier_h1\":");
    w.opt_number(t.forward_min_barrier_h1, "teacher.forward_min_barrier_h1");
    w.lit(",\"forward_safety\":");
    w.number(t.forward_safety, "teacher.forward_safety");
    w.lit(",\"gate\":");
    w.boolean(t.gate);
    w.lit(",\"progress_preservation\":");
    w.number(t.progress_preservation, "teacher.progress_preservation");
    w.lit(",\"recovery\":");
    if (d.release_types) w.boolean(t.recovery != 0.0);
    else w.number(t.recovery, "teacher.recovery");
    w.lit(",\"score\":");
    w.number(t.score, "teacher.score");
    w.lit(",\"uses_critic_prediction\":");
    w.boolean(t.uses_critic_prediction);
    w.lit(",\"weight\":");
    w.number(t.weight, "teacher.weight");
    w.lit("}");
  }
  w.lit(",\"triggered\":");
  w.boolean(d.triggered);
  w.lit("}");
}

inline void append_derived_json(std::string& out, const DerivedView& d) {
  detail::OutBuffer buf(out);
  append_derived_json(buf, d);
}

/// Append the canonical JSON of `d` (no newline) to `out`.
inline void append_derived_json(std::string& out, const records::DerivedRecord& d) {
  append_derived_json(out, derived_view(d));
}

inline std::string derived_json(const records::DerivedRecord& d) {
  std::string out;
  out.reserve(4096);
  append_derived_json(out, d);
  return out;
}

}  // namespace failbank::admit

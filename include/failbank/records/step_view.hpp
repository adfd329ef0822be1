#pragma once
// A view of one raw_steps.jsonl line for Stage 2a: the few fields derive and admit compute with,
// as numbers, and the members a derived record copies unchanged (executed_action,
// formal_projection, nominal_action, nominal_action_chunk_ref, model_input_refs,
// raw_observation_refs) as verbatim byte spans of the line, instead of a materialised RawStep
// (~80 allocations per step: blob maps, strings, candidate parameters) that is re-serialised.
//
// Why the copy is bit-identical to the full path (parse into RawStep, serialise the derived
// record with admit::append_derived_json): a span is copied only if it is exactly what that writer
// would produce for the parsed values. The parser proves it while it validates the line:
//   * the structure is the canonical grammar of CanonicalStepParser (literal sorted keys, no
//     whitespace; blob maps with strictly increasing keys);
//   * every string inside a span is printable ASCII without '"', '\\' or DEL (0x7f): the writer
//     copies exactly those strings unescaped (Python's ensure_ascii escapes DEL);
//   * every float inside a span is re-formatted with Python's repr (records::detail::
//     write_python_float, memoised) and must equal its text: this refuses non-shortest digits
//     ("0.10"), integers in float fields ("0"), "-0.0" (written as 0.0), exponent spellings
//     ("1E-05", "1e-5") and anything else the writer would spell differently;
//   * every integer inside a span must not be "-0" (the JSON grammar already excludes leading
//     zeros and the parser refuses exponents and fractions in integer fields).
// Anything else -- any doubt -- and parse_step_view returns false: the caller then parses the
// line in full (try_parse_canonical_raw_step, else the general parser with its fail-closed error
// naming file, row and field) and derives from the RawStep (StepView::full), the old path.
//
// The members derive does not read are validated with the canonical parser's rules but not
// stored: a view is only produced for a line the canonical parser (hence the general parser)
// accepts. Floats there are checked by grammar and, where they could be out of range (an exponent
// or a long literal), by the same conversion the canonical parser runs.
#include <algorithm>
#include <array>
#include <charconv>
#include <cstdint>
#include <cstring>
#include <optional>
#include <string_view>

#include "failbank/records/byte_memo.hpp"
#include "failbank/records/canonical_raw_step.hpp"
#include "failbank/records/python_float.hpp"
#include "failbank/records/schema.hpp"

namespace failbank::records {

/// The raw-step fields Stage 2a/2b read, plus the verbatim canonical text of the members a
/// derived record copies. String views point into the line (fast path) or into `*full`.
struct StepView {
  std::string_view episode_id;
  std::int64_t step_index = 0;
  std::optional<std::int64_t> infer_call_index = 0;  ///< null/absent in the release's Optional form
  Action teacher_target = Action::Zero();  ///< ã_t, schema key executed_action
  Action nominal_action = Action::Zero();
  bool triggered = false;                  ///< formal_projection.triggered
  std::optional<double> min_barrier;       ///< formal_projection.min_barrier
  std::string_view formal_status;          ///< formal_projection.status
  double progress_delta = 0.0;
  double cost = 0.0;                       ///< runtime_info.cost
  std::optional<double> cost_pair_min_distance = 0.0;  ///< absent when runtime_info holds only the cost
  std::int64_t cost_pair_count = 0;                    ///< 0 when absent
  bool has_cost_pair_name = false;         ///< runtime_info.cost_pair_min_name is not null
  double formal_correction_norm = 0.0;     ///< the first late_margin candidate's action_delta_norm (0 if none)

  /// Canonical text of the copied members (fast path); all empty when `full` is set.
  struct Spans {
    std::string_view executed_action, formal_projection, nominal_action, nominal_action_chunk_ref, model_input_refs,
        raw_observation_refs;
  } text;
  /// The fully parsed step when the line was not provably canonical (the derived record is then
  /// serialised from it); null on the fast path.
  const RawStep* full = nullptr;
};

/// The view of a fully parsed step (the fallback): values from `s`, no spans, `full = &s`.
inline StepView view_of(const RawStep& s) {
  StepView v;
  v.episode_id = s.episode_id;
  v.step_index = s.step_index;
  v.infer_call_index = s.infer_call_index;
  v.teacher_target = s.teacher_target;
  v.nominal_action = s.nominal_action;
  v.triggered = s.formal_projection.triggered;
  v.min_barrier = s.formal_projection.min_barrier;
  v.formal_status = s.formal_projection.status;
  v.progress_delta = s.progress_delta;
  v.cost = s.runtime_info.cost;
  v.cost_pair_min_distance = s.runtime_info.cost_pair_min_distance;
  v.cost_pair_count = s.runtime_info.cost_pair_count.value_or(0);
  v.has_cost_pair_name = s.runtime_info.cost_pair_min_name.has_value();
  for (const auto& c : s.projection_candidates)
    if (c.name == kFormalCandidate) {
      v.formal_correction_norm = c.action_delta_norm;
      break;
    }
  v.full = &s;
  return v;
}

/// The blob-reference members (model_input_refs, nominal_action_chunk_ref,
/// raw_observation_refs) the view parser has accepted in one episode, by their bytes (views
/// into the episode's raw_steps.jsonl, so valid while it is): steps between two policy calls
/// repeat the call's model inputs and action-chunk reference byte for byte, and the grammar of
/// a member depends on its bytes only, so equal bytes are accepted and consumed to the same end
/// without being scanned again (~2.5 KB of a ~6 KB line). kWays entries per member, replaced
/// in turn. The reader also marks an entry once its blobs passed the blob check.
struct StepSpanMemo {
  static constexpr std::size_t kMembers = 3;  ///< 0 model_input_refs, 1 nominal_action_chunk_ref, 2 raw_observation_refs
  static constexpr std::size_t kWays = 8;
  static constexpr std::size_t kMinBytes = 16;  ///< shorter members ({}) are not kept
  struct Entry {
    std::string_view text;
    bool blobs_verified = false;
  };
  /// After parse_step_view on the fast path: each member's entry (found or just kept), or null.
  std::array<Entry*, kMembers> hit{};

  void clear() {
    rings_.clear();
    hit = {};
  }
  Entry* find(std::size_t member, const char* p, const char* end) { return rings_.find(member, p, end); }
  Entry* insert(std::size_t member, std::string_view text) {
    if (text.size() < kMinBytes) return nullptr;
    Entry& e = rings_.slot(member);
    e = Entry{text, false};
    return &e;
  }

 private:
  detail::ByteMemoRings<Entry, &Entry::text, kMembers, kWays> rings_;
};

namespace detail {

class StepViewParser : public CanonicalStepParser {
 public:
  explicit StepViewParser(std::string_view line, StepSpanMemo* memo = nullptr)
      : CanonicalStepParser(line), floats_(FloatReprCache::local()), memo_(memo) {
    if (memo_) memo_->hit = {};
  }

  bool parse(StepView& v) {
    try {
      step(v);
      return true;
    } catch (const NotCanonical&) {
      return false;
    }
  }

 private:
  // ---- inside copied spans: values must be the writer's exact bytes ----
  /// plain_string that also refuses DEL (0x7f), which the writer escapes.
  std::string_view span_string() { return string_body(true); }
  /// A JSON integer in int64 range (CanonicalStepParser::integer's acceptance) without
  /// from_chars for the short ones every store holds.
  std::int64_t fast_integer() {
    const char* start = p_;
    const bool neg = at('-');
    if (neg) ++p_;
    const char* digits = p_;
    std::uint64_t m = 0;
    while (p_ < end_ && *p_ >= '0' && *p_ <= '9' && p_ - digits < 18) m = m * 10 + static_cast<unsigned>(*p_++ - '0');
    const bool simple = p_ > digits && (p_ - digits == 1 || *digits != '0') &&
                        (p_ >= end_ || (*p_ != '.' && *p_ != 'e' && *p_ != 'E' && (*p_ < '0' || *p_ > '9')));
    if (!simple) {
      p_ = start;
      return integer();
    }
    const auto v = static_cast<std::int64_t>(m);
    return neg ? -v : v;
  }
  std::int64_t span_integer() {
    if (end_ - p_ >= 2 && p_[0] == '-' && p_[1] == '0') miss();  // "-0" is written "0"
    return fast_integer();
  }
  double span_float() {
    const char* start = p_;
    const double d = finite();
    if (!floats_.spells(d, since(start), static_cast<std::size_t>(end_ - start))) miss();
    return d;
  }
  template <int N>
  void span_vec(Eigen::Matrix<double, N, 1>& out) {
    ch('[');
    for (int i = 0; i < N; ++i) {
      if (i) ch(',');
      out(i) = span_float();
    }
    ch(']');
  }
  void span_blob() {
    first_key(keys::dtype); span_string();
    next_key(keys::kind); span_string();
    next_key(keys::nbytes); span_integer();
    next_key(keys::path); span_string();
    next_key(keys::sha256); span_string();
    next_key(keys::shape);
    ch('[');
    if (!at(']')) {
      for (;;) {
        span_integer();
        if (!at(',')) break;
        ++p_;
      }
    }
    ch(']');
    ch('}');
  }
  void span_blob_map() {
    ch('{');
    if (at('}')) {
      ++p_;
      return;
    }
    std::string_view prev;
    for (bool first = true;; first = false) {
      const std::string_view k = span_string();
      if (!first && !key_before(prev, k)) miss();
      prev = k;
      ch(':');
      span_blob();
      if (at(',')) {
        ++p_;
        continue;
      }
      ch('}');
      return;
    }
  }
  std::string_view since(const char* start) const { return {start, static_cast<std::size_t>(p_ - start)}; }
  /// Blob-reference member `member` at p_ (StepSpanMemo): skipped when its bytes are an
  /// accepted member's, else scanned by `scan` and kept.
  template <class Scan>
  std::string_view member_span(std::size_t member, Scan&& scan) {
    const char* s = p_;
    if (!memo_) {
      scan();
      return since(s);
    }
    if (StepSpanMemo::Entry* e = memo_->find(member, p_, end_)) {
      p_ += e->text.size();
      memo_->hit[member] = e;
      return since(s);
    }
    scan();
    memo_->hit[member] = memo_->insert(member, since(s));
    return since(s);
  }

  /// Skip the next bytes if they repeat `seen`, the text of a value this line already passed
  /// through a rule at least as strict as the one the caller would apply now (a span_vec is a
  /// valid skip_vec; a span_float a valid skip_finite). The grammar of a value depends on its
  /// bytes only, so the same bytes are accepted again and consumed to the same end: a candidate's
  /// full_action and translation usually repeat the executed action and the formal translation
  /// byte for byte, and one memcmp replaces re-checking ten numbers. A number does not end
  /// itself ("0.5" is a prefix of "0.55"), so `delimited` also requires the byte after it to be
  /// one no number continues with.
  bool repeats(std::string_view seen, bool delimited = false) {
    const std::size_t n = seen.size();
    if (n == 0 || static_cast<std::size_t>(end_ - p_) < n + (delimited ? 1 : 0) || std::memcmp(p_, seen.data(), n) != 0)
      return false;
    if (delimited && p_[n] != ',' && p_[n] != '}' && p_[n] != ']') return false;
    p_ += n;
    return true;
  }

  // ---- validated, not stored ----
  /// A finite number accepted exactly when CanonicalStepParser::finite accepts it: a literal
  /// without exponent and at most 24 characters is a finite double in range by construction;
  /// anything else runs the real conversion.
  /// Past a run of ASCII digits, eight at a time while they last.
  void skip_digits() {
    while (end_ - p_ >= 8) {
      std::uint64_t w = 0;
      std::memcpy(&w, p_, 8);
      if (((w & 0xF0F0F0F0F0F0F0F0ULL) | (((w + 0x0606060606060606ULL) & 0xF0F0F0F0F0F0F0F0ULL) >> 4)) != 0x3333333333333333ULL)
        break;
      p_ += 8;
    }
    while (p_ < end_ && *p_ >= '0' && *p_ <= '9') ++p_;
  }
  /// The JSON number grammar (as scan_number) and whether the literal may be out of double range
  /// (an exponent, or longer than 24 characters: without exponent a shorter literal is 0 or
  /// between 1e-23 and 1e24, so every conversion of it succeeds).
  bool skip_number_grammar() {
    const char* start = p_;
    if (at('-')) ++p_;
    if (p_ >= end_) miss();
    if (*p_ == '0') ++p_;
    else if (*p_ >= '1' && *p_ <= '9') skip_digits();
    else miss();
    if (at('.')) {
      ++p_;
      if (p_ >= end_ || *p_ < '0' || *p_ > '9') miss();
      skip_digits();
    }
    return at('e') || at('E') || p_ - start > 24;
  }
  void skip_finite() {
    const char* start = p_;
    if (skip_number_grammar()) {
      p_ = start;
      (void)finite();
    }
  }
  void skip_opt_finite() {
    if (!null()) skip_finite();
  }
  template <int N>
  void skip_vec() {
    ch('[');
    for (int i = 0; i < N; ++i) {
      if (i) ch(',');
      skip_finite();
    }
    ch(']');
  }
  /// A flat object of scalars with strictly increasing keys (as CanonicalStepParser::flat_object
  /// builds); a nested value, which the canonical parser hands to nlohmann, is "not canonical" here.
  void skip_flat_object() {
    ch('{');
    if (at('}')) {
      ++p_;
      return;
    }
    std::string_view prev;
    for (bool first = true;; first = false) {
      const std::string_view k = plain_string();
      if (!first && !key_before(prev, k)) miss();
      prev = k;
      ch(':');
      if (p_ >= end_) miss();
      const char c = *p_;
      if (c == '"') plain_string();
      else if (c == 't' || c == 'f') boolean();
      else if (c == 'n') {
        if (!null()) miss();
      } else if (c == '-' || (c >= '0' && c <= '9')) {
        const char* ns = p_;
        bool is_float = false;
        if (skip_number_grammar()) {  // may be out of range: the canonical parser's conversion
          p_ = ns;
          is_float = scan_number();
          double d = 0.0;
          const auto r = std::from_chars(ns, p_, d);
          if (is_float && (r.ec != std::errc() || r.ptr != p_)) miss();
        } else {
          is_float = std::find(ns, p_, '.') != p_;
        }
        if (!is_float && *ns == '-') {
          std::int64_t i = 0;
          const auto r = std::from_chars(ns, p_, i);
          if (r.ec != std::errc() || r.ptr != p_) miss();
        } else if (!is_float) {
          std::uint64_t u = 0;
          const auto r = std::from_chars(ns, p_, u);
          if (r.ec != std::errc() || r.ptr != p_) miss();
        }
      } else {
        miss();
      }
      if (at(',')) {
        ++p_;
        continue;
      }
      ch('}');
      return;
    }
  }
  void skip_candidate(StepView& v, bool& have_formal) {
    first_key(keys::action_delta_norm);
    const double norm = finite();
    next_key(keys::active_constraints);
    if (!null()) fast_integer();
    next_key(keys::full_action);
    if (!repeats(v.text.executed_action) && !repeats(v.text.nominal_action)) skip_vec<kActionDim>();
    next_key(keys::min_barrier);
    if (!repeats(min_barrier_text_, true)) skip_opt_finite();
    next_key(keys::name);
    const std::string_view name = plain_string();
    if (!have_formal && name == kFormalCandidate) {
      v.formal_correction_norm = norm;
      have_formal = true;
    }
    next_key(keys::parameters); skip_flat_object();
    next_key(keys::qp_executed); boolean();
    next_key(keys::reused_formal_result); boolean();
    next_key(keys::status); plain_string();
    next_key(keys::translation);
    if (!repeats(translation_text_)) skip_vec<3>();
    ch('}');
  }

  // The member order of CanonicalStepParser::step (sorted schema keys, §3.2).
  void step(StepView& v) {
    v.full = nullptr;
    v.formal_correction_norm = 0.0;
    first_key(keys::done); boolean();
    next_key(keys::episode_id); v.episode_id = plain_string();
    next_key(keys::teacher_target);
    {
      const char* s = p_;
      span_vec<kActionDim>(v.teacher_target);
      v.text.executed_action = since(s);
    }
    next_key(keys::formal_projection);
    {
      const char* s = p_;
      first_key(keys::active_constraints); span_integer();
      next_key(keys::min_barrier);
      const char* mb = p_;
      if (null()) v.min_barrier.reset();
      else v.min_barrier = span_float();
      min_barrier_text_ = since(mb);  // "null" or the float
      next_key(keys::status); v.formal_status = span_string();
      next_key(keys::translation);
      const char* tr = p_;
      Vec3 translation;
      span_vec<3>(translation);
      translation_text_ = since(tr);
      next_key(keys::triggered); v.triggered = boolean();
      ch('}');
      v.text.formal_projection = since(s);
    }
    next_key(keys::goal);
    first_key(keys::object); plain_string();
    next_key(keys::region_center); skip_vec<2>();
    next_key(keys::region_extent); skip_vec<2>();
    ch('}');
    next_key(keys::infer_call_index); v.infer_call_index = fast_integer();
    next_key(keys::model_input_refs);
    v.text.model_input_refs = member_span(0, [&] { span_blob_map(); });
    next_key(keys::nominal_action);
    {
      const char* s = p_;
      if (repeats(v.text.executed_action)) v.nominal_action = v.teacher_target;  // same bytes, same values
      else span_vec<kActionDim>(v.nominal_action);
      v.text.nominal_action = since(s);
    }
    next_key(keys::nominal_action_chunk_ref);
    v.text.nominal_action_chunk_ref = member_span(1, [&] { span_blob(); });  // (first_key takes the '{')
    next_key(keys::object_positions);
    {
      ch('{');
      if (at('}')) ++p_;
      else {
        std::string_view prev;
        for (bool first = true;; first = false) {
          const std::string_view k = plain_string();
          if (!first && !key_before(prev, k)) miss();
          prev = k;
          ch(':');
          skip_vec<3>();
          if (at(',')) {
            ++p_;
            continue;
          }
          ch('}');
          break;
        }
      }
    }
    next_key(keys::progress_delta); v.progress_delta = finite();
    next_key(keys::progress_post); skip_finite();
    next_key(keys::progress_pre); skip_finite();
    next_key(keys::projection_candidates);
    ch('[');
    if (!at(']')) {
      bool have_formal = false;
      for (;;) {
        skip_candidate(v, have_formal);
        if (!at(',')) break;
        ++p_;
      }
    }
    ch(']');
    next_key(keys::raw_observation_refs);
    v.text.raw_observation_refs = member_span(2, [&] { span_blob_map(); });
    next_key(keys::recorder_diagnostics); skip_flat_object();
    next_key(keys::reward); skip_finite();
    next_key(keys::runtime_info);
    first_key(keys::cost); v.cost = finite();
    next_key(keys::cost_pair_contacts); fast_integer();
    next_key(keys::cost_pair_count); v.cost_pair_count = fast_integer();
    next_key(keys::cost_pair_min_distance); v.cost_pair_min_distance = finite();
    next_key(keys::cost_pair_min_name);
    v.has_cost_pair_name = !null();
    if (v.has_cost_pair_name) plain_string();
    next_key(keys::shield_observe_only); boolean();
    ch('}');
    next_key(keys::schema_version);
    if (plain_string() != kRawSchemaVersion) miss();
    next_key(keys::step_index); v.step_index = fast_integer();
    next_key(keys::task_description); plain_string();
    ch('}');
    if (p_ != end_) miss();
  }

  FloatReprCache& floats_;
  StepSpanMemo* memo_;
  std::string_view min_barrier_text_, translation_text_;  ///< formal_projection's, for repeats()
};

}  // namespace detail

/// Parse a canonical raw_steps.jsonl line into a view whose spans may be copied into a derived
/// record byte for byte. Returns false on anything that is not provably canonical (the caller
/// parses the line in full instead); never throws on bad input. `v`'s views point into `line`.
inline bool parse_step_view(std::string_view line, StepView& v) { return detail::StepViewParser(line).parse(v); }
/// The same, skipping blob-reference members whose bytes `memo` holds (an episode's earlier
/// lines; StepSpanMemo) and keeping the new ones. The result and `v` are those of the call
/// without a memo.
inline bool parse_step_view(std::string_view line, StepView& v, StepSpanMemo& memo) {
  return detail::StepViewParser(line, &memo).parse(v);
}

}  // namespace failbank::records

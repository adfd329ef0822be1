#pragma once
// A direct parser for derived-record lines (derived/folds/*/{train,validation}.jsonl): reads one
// JSON text with records::detail::JsonCursor straight into a records::DerivedRecord, with the
// values and the accept/refuse decisions of the tree path
//   records::parse_derived_record(nlohmann::json::parse(line), site)
// (tests "Direct derived record parser matches the tree parser" check both on generated and on
// corrupted lines). Building the nlohmann tree of a 4 KB record costs several times more than
// reading it; admit_store, merge and every derived-file reader go through here.
//
// Any key order and whitespace is accepted (a release file written by Python's default
// json.dumps parses too); unknown keys are skipped; a repeated key keeps its last value, as in
// the tree. Every refusal is a format_error naming the site's file and record and the dotted
// path of the field.
#include <cmath>
#include <cstdint>
#include <initializer_list>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"
#include "failbank/records/canonical_raw_step.hpp"
#include "failbank/records/json_cursor.hpp"
#include "failbank/records/python_float.hpp"
#include "failbank/records/schema.hpp"

namespace failbank::admit {

namespace detail {

using records::detail::JsonCursor;

/// Which required members an object had; names the first missing one (in the tree's order).
struct Seen {
  std::uint64_t bits = 0;
  void mark(int bit) { bits |= (1ULL << bit); }
  void check(JsonCursor& c, std::initializer_list<const char*> names) const {
    int bit = 0;
    for (const char* n : names) {
      if (!(bits & (1ULL << bit))) {
        JsonCursor::Scope s(c, n);
        c.fail("missing");
      }
      ++bit;
    }
  }
};

inline void expect_object(JsonCursor& c) {
  if (c.peek() != '{') c.fail("expected a JSON object around this field");
}

inline double finite_number(JsonCursor& c) {
  const char p = c.peek();
  if (p != '-' && (p < '0' || p > '9')) c.fail("expected a number");
  const double v = c.number();
  if (!std::isfinite(v)) c.fail("not finite");
  return v;
}

inline std::optional<double> opt_number(JsonCursor& c) {
  if (c.is_null()) return std::nullopt;
  return finite_number(c);
}

inline std::int64_t integer(JsonCursor& c) {
  const char p = c.peek();
  if (p != '-' && (p < '0' || p > '9')) c.fail("expected an integer");
  return c.integer();
}

inline bool boolean(JsonCursor& c) {
  const char p = c.peek();
  if (p != 't' && p != 'f') c.fail("expected true/false");
  return c.boolean();
}

inline void string(JsonCursor& c, std::string& out) {
  if (c.peek() != '"') c.fail("expected a string");
  c.string(out);
}

template <int N>
Eigen::Matrix<double, N, 1> vector(JsonCursor& c) {
  Eigen::Matrix<double, N, 1> v;
  int n = 0;
  if (c.peek() != '[') c.fail("expected an array of " + std::to_string(N) + " numbers");
  c.array([&](std::size_t i) {
    if (i >= static_cast<std::size_t>(N)) c.fail("expected an array of " + std::to_string(N) + " numbers");
    v(static_cast<Eigen::Index>(i)) = finite_number(c);
    ++n;
  });
  if (n != N) c.fail("expected an array of " + std::to_string(N) + " numbers");
  return v;
}

inline void blob(JsonCursor& c, records::BlobRef& b) {
  Seen seen;
  expect_object(c);
  c.object([&](std::string_view k) {
    JsonCursor::Scope s(c, k);
    if (k == records::keys::kind) { string(c, b.kind); seen.mark(0); }
    else if (k == records::keys::sha256) { string(c, b.sha256); seen.mark(1); }
    else if (k == records::keys::path) { string(c, b.path); seen.mark(2); }
    else if (k == records::keys::dtype) { string(c, b.dtype); seen.mark(3); }
    else if (k == records::keys::shape) {
      b.shape.clear();
      if (c.peek() != '[') c.fail("expected an array of integers");
      c.array([&](std::size_t) {
        const char p = c.peek();
        if (p != '-' && (p < '0' || p > '9')) c.fail("expected an array of integers");
        b.shape.push_back(c.integer());
      });
      seen.mark(4);
    } else if (k == records::keys::nbytes) { b.nbytes = integer(c); seen.mark(5); }
    else c.skip();
  });
  namespace K = records::keys;
  seen.check(c, {K::kind, K::sha256, K::path, K::dtype, K::shape, K::nbytes});
}

/// Reads into `m`, reusing its nodes and strings while the keys arrive in the map's own order
/// (every record of a file has the same observation keys, so re-parsing into the previous
/// record's map allocates nothing); any other order falls back to insert-or-assign, which keeps
/// the tree's semantics (the last of a repeated key wins).
inline void blobs(JsonCursor& c, records::BlobRefMap& m) {
  if (c.peek() != '{') c.fail("expected an object of blob references");
  auto next = m.begin();
  bool in_order = true;
  c.object([&](std::string_view k) {
    JsonCursor::Scope s(c, k);
    if (in_order && next != m.end() && next->first == k) {
      blob(c, next->second);
      ++next;
      return;
    }
    if (in_order) {
      m.erase(next, m.end());
      in_order = false;
    }
    records::BlobRef b;
    blob(c, b);
    m.insert_or_assign(std::string(k), std::move(b));
  });
  if (in_order) m.erase(next, m.end());
}

inline void formal(JsonCursor& c, records::FormalProjection& p) {
  Seen seen;
  expect_object(c);
  c.object([&](std::string_view k) {
    JsonCursor::Scope s(c, k);
    if (k == records::keys::translation) { p.translation = vector<3>(c); seen.mark(0); }
    else if (k == records::keys::min_barrier) { p.min_barrier = opt_number(c); seen.mark(1); }
    else if (k == records::keys::active_constraints) { p.active_constraints = integer(c); seen.mark(2); }
    else if (k == records::keys::status) { string(c, p.status); seen.mark(3); }
    else if (k == records::keys::triggered) { p.triggered = boolean(c); seen.mark(4); }
    else c.skip();
  });
  namespace K = records::keys;
  seen.check(c, {K::translation, K::min_barrier, K::active_constraints, K::status, K::triggered});
}

inline void window(JsonCursor& c, records::OutcomeWindow& w) {
  Seen seen;
  expect_object(c);
  c.object([&](std::string_view k) {
    JsonCursor::Scope s(c, k);
    if (k == records::keys::horizon) { w.horizon = integer(c); seen.mark(0); }
    else if (k == records::keys::available_steps) { w.available_steps = integer(c); seen.mark(1); }
    else if (k == records::keys::any_cost) { w.any_cost = boolean(c); seen.mark(2); }
    else if (k == records::keys::min_barrier) { w.min_barrier = opt_number(c); seen.mark(3); }
    else if (k == records::keys::margin_delta) { w.margin_delta = opt_number(c); seen.mark(4); }
    else if (k == records::keys::progress_delta) { w.progress_delta = finite_number(c); seen.mark(5); }
    else if (k == records::keys::trigger_count) { w.trigger_count = integer(c); seen.mark(6); }
    else c.skip();
  });
  namespace K = records::keys;
  seen.check(c, {K::horizon, K::available_steps, K::any_cost, K::min_barrier, K::margin_delta, K::progress_delta,
                 K::trigger_count});
}

inline void outcomes(JsonCursor& c, records::Outcomes& o) {
  Seen seen;
  expect_object(c);
  c.object([&](std::string_view k) {
    JsonCursor::Scope s(c, k);
    if (k == records::keys::H1) { window(c, o.h1); seen.mark(0); }
    else if (k == records::keys::H2) { window(c, o.h2); seen.mark(1); }
    else if (k == records::keys::H4) { window(c, o.h4); seen.mark(2); }
    else c.skip();
  });
  seen.check(c, {records::keys::H1, records::keys::H2, records::keys::H4});
}

inline void aftermath(JsonCursor& c, records::Aftermath& a) {
  Seen seen;
  expect_object(c);
  c.object([&](std::string_view k) {
    JsonCursor::Scope s(c, k);
    if (k == records::keys::k) { a.k = integer(c); seen.mark(0); }
    else if (k == records::keys::available_steps) { a.available_steps = integer(c); seen.mark(1); }
    else if (k == records::keys::repeated_trigger_rate) { a.repeated_trigger_rate = finite_number(c); seen.mark(2); }
    else if (k == records::keys::progress_delta) { a.progress_delta = finite_number(c); seen.mark(3); }
    else if (k == records::keys::stalled) { a.stalled = boolean(c); seen.mark(4); }
    else if (k == records::keys::recovery) { a.recovery = boolean(c); seen.mark(5); }
    else c.skip();
  });
  namespace K = records::keys;
  seen.check(c, {K::k, K::available_steps, K::repeated_trigger_rate, K::progress_delta, K::stalled, K::recovery});
}

inline void teacher(JsonCursor& c, records::TeacherScore& t) {
  Seen seen;
  expect_object(c);
  c.object([&](std::string_view k) {
    JsonCursor::Scope s(c, k);
    if (k == records::keys::formula_version) { string(c, t.formula_version); seen.mark(0); }
    else if (k == records::keys::gate) { t.gate = boolean(c); seen.mark(1); }
    else if (k == records::keys::score) { t.score = finite_number(c); seen.mark(2); }
    else if (k == records::keys::bucket) { string(c, t.bucket); seen.mark(3); }
    else if (k == records::keys::weight) { t.weight = finite_number(c); seen.mark(4); }
    else if (k == records::keys::forward_safety) { t.forward_safety = finite_number(c); seen.mark(5); }
    else if (k == records::keys::forward_min_barrier_h1) { t.forward_min_barrier_h1 = opt_number(c); seen.mark(6); }
    else if (k == records::keys::progress_preservation) { t.progress_preservation = finite_number(c); seen.mark(7); }
    else if (k == records::keys::recovery) {
      // R is 0/1; a JSON bool is accepted too (Python's bool is an int subclass), as in the tree.
      const char p = c.peek();
      t.recovery = (p == 't' || p == 'f') ? (c.boolean() ? 1.0 : 0.0) : finite_number(c);
      seen.mark(8);
    } else if (k == records::keys::uses_critic_prediction) { t.uses_critic_prediction = boolean(c); seen.mark(9); }
    else c.skip();
  });
  namespace K = records::keys;
  seen.check(c, {K::formula_version, K::gate, K::score, K::bucket, K::weight, K::forward_safety, K::forward_min_barrier_h1,
                 K::progress_preservation, K::recovery, K::uses_critic_prediction});
}

}  // namespace detail

/// Parse one derived-record line into `d` (see the header comment), reusing its strings and
/// blob maps (a reader of many lines passes the same record each time). Every field is
/// overwritten; on a refusal `d` is left partly written. `site.file` / `site.record` name the
/// file and line. With `python_spelled` it also tells whether every number of the line is
/// spelled as Python's json.dumps spells it (JsonCursor::check_python_spelling), i.e. whether
/// records::append_python_dumps_plain may re-spell the line.
FAILBANK_DECL void parse_derived_record_into(std::string_view line, const ErrorSite& site, records::DerivedRecord& d,
                                             bool* python_spelled = nullptr)
#if FAILBANK_DEFINITIONS
{
  using namespace detail;
  namespace K = records::keys;
  d.bank_round.reset();  // optional: absent means "before the merge"
  JsonCursor c(line, site);
  if (python_spelled) c.check_python_spelling();
  Seen seen;
  if (c.peek() != '{') c.fail("expected a JSON object");
  c.object([&](std::string_view k) {
    JsonCursor::Scope sc(c, k);
    switch (k.empty() ? '\0' : k.front()) {
      case 'a':
        if (k == K::aftermath) { aftermath(c, d.aftermath); seen.mark(14); return; }
        break;
      case 'b':
        if (k == K::bank_round) {
          if (c.is_null()) d.bank_round.reset();
          else {
            std::string s;
            string(c, s);
            d.bank_round = std::move(s);
          }
          return;
        }
        break;
      case 'c':
        if (k == K::curriculum_stage) { string(c, d.curriculum_stage); seen.mark(19); return; }
        break;
      case 'e':
        if (k == K::episode_id) { string(c, d.episode_id); seen.mark(2); return; }
        if (k == K::eventual_success) { d.eventual_success = boolean(c); seen.mark(15); return; }
        if (k == K::teacher_target) { d.teacher_target = vector<kActionDim>(c); seen.mark(10); return; }
        break;
      case 'f':
        if (k == K::formal_projection) { formal(c, d.formal_projection); seen.mark(12); return; }
        break;
      case 'i':
        if (k == K::infer_call_index) {  // null: copied from an Optional raw field
          if (c.is_null()) d.infer_call_index.reset();
          else d.infer_call_index = integer(c);
          seen.mark(5);
          return;
        }
        break;
      case 'n':
        if (k == K::nominal_action) { d.nominal_action = vector<kActionDim>(c); seen.mark(9); return; }
        if (k == K::nominal_action_chunk_ref) {  // null: copied from an Optional raw field
          if (c.is_null()) d.nominal_action_chunk_ref.reset();
          else blob(c, d.nominal_action_chunk_ref ? *d.nominal_action_chunk_ref : d.nominal_action_chunk_ref.emplace());
          seen.mark(11);
          return;
        }
        break;
      case 'o':
        if (k == K::observation_refs) { blobs(c, d.observation_refs); seen.mark(7); return; }
        if (k == K::offset) {
          // The fold key is a string in the release; an integer written by other tools is accepted.
          const char p = c.peek();
          if (p == '"') c.string(d.offset);
          else if (p == '-' || (p >= '0' && p <= '9')) d.offset = std::to_string(c.integer());
          else c.fail("expected a string");
          seen.mark(3);
          return;
        }
        if (k == K::outcomes) { outcomes(c, d.outcomes); seen.mark(13); return; }
        break;
      case 'q':
        if (k == K::quiet) { d.quiet = boolean(c); seen.mark(17); return; }
        break;
      case 'r':
        if (k == K::record_id) { string(c, d.record_id); seen.mark(1); return; }
        if (k == K::raw_observation_refs) { blobs(c, d.raw_observation_refs); seen.mark(8); return; }
        if (k == K::risk_threshold) { d.risk_threshold = finite_number(c); seen.mark(20); return; }
        break;
      case 's':
        if (k == K::schema_version) { string(c, d.schema_version); seen.mark(0); return; }
        if (k == K::step_index) { d.step_index = integer(c); seen.mark(4); return; }
        if (k == K::steps_to_first_risk) {
          if (c.is_null()) d.steps_to_first_risk.reset();
          else {
            const char p = c.peek();
            if (p != '-' && (p < '0' || p > '9')) c.fail("expected an integer or null");
            d.steps_to_first_risk = c.integer();
          }
          seen.mark(18);
          return;
        }
        break;
      case 't':
        if (k == K::triggered) { d.triggered = boolean(c); seen.mark(6); return; }
        if (k == K::teacher) { teacher(c, d.teacher); seen.mark(16); return; }
        break;
      default: break;
    }
    c.skip();
  });
  c.finish();
  seen.check(c, {K::schema_version, K::record_id, K::episode_id, K::offset, K::step_index, K::infer_call_index,
                 K::triggered, K::observation_refs, K::raw_observation_refs, K::nominal_action, K::teacher_target,
                 K::nominal_action_chunk_ref, K::formal_projection, K::outcomes, K::aftermath, K::eventual_success,
                 K::teacher, K::quiet, K::steps_to_first_risk, K::curriculum_stage, K::risk_threshold});
  if (d.schema_version != records::kDerivedSchemaVersion) {
    JsonCursor::Scope sc(c, K::schema_version);
    c.fail("unknown schema '" + d.schema_version + "'");
  }
  if (python_spelled) *python_spelled = c.python_spelled();
}
#else
;
#endif

namespace detail {

/// The number tokens a CanonicalDerivedParser read, for the lazy json.dumps spelling check.
struct NumberTokens {
  struct Token {
    const char* text;
    std::uint32_t size;
    double value;
  };
  std::vector<Token> tokens;
  bool minus_zero_int = false;  ///< an integer field held "-0" (json.loads gives 0)
  const char* line_end = nullptr;
  void clear(const char* end) {
    tokens.clear();
    minus_zero_int = false;
    line_end = end;
  }
  /// Every number as json.dumps writes its value: a float token is its repr (FloatReprCache),
  /// an integer token not "-0".
  bool python_spelled() const {
    if (minus_zero_int) return false;
    auto& floats = records::detail::FloatReprCache::local();
    for (const Token& t : tokens) {
      const std::string_view text(t.text, t.size);
      if (text.find_first_of(".eE") == std::string_view::npos) {
        if (text == "-0") return false;
      } else if (!floats.spells(t.value, text, static_cast<std::size_t>(line_end - t.text))) {
        return false;
      }
    }
    return true;
  }
};

/// admit's fast path: a parser that accepts only a derived line in the canonical form our
/// writer (and the release's build_derived, json.dumps(sort_keys=True, separators=(",", ":")))
/// writes, and says "not canonical" for anything else, so the caller runs
/// parse_derived_record_into. What it accepts it reads into exactly the record
/// parse_derived_record_into gives. Built on the raw-step fast parser's grammar
/// (records/canonical_raw_step.hpp): each `"key":` is matched literally in the sorted order, no
/// key is copied, no field path is kept. The float tokens are noted (NumberTokens), so whether
/// json.dumps keeps the line's numbers is checked only for a line that is written (admit
/// drops most of its train lines).
class CanonicalDerivedParser : public records::detail::CanonicalStepParser {
 public:
  CanonicalDerivedParser(std::string_view line, NumberTokens& numbers)
      : CanonicalStepParser(line), numbers_(numbers) {
    numbers_.clear(line.data() + line.size());
  }

  bool parse(records::DerivedRecord& d) {
    try {
      record(d);
      return true;
    } catch (const NotCanonical&) {
      return false;
    }
  }

 private:
  /// A number as the general parser's finite_number reads it (an integer accepted), noted.
  double py_number() {
    const char* start = p_;
    const double v = finite();
    numbers_.tokens.push_back({start, static_cast<std::uint32_t>(p_ - start), v});
    return v;
  }
  std::optional<double> py_opt_number() {
    if (null()) return std::nullopt;
    return py_number();
  }
  std::int64_t py_integer() {
    if (end_ - p_ >= 2 && p_[0] == '-' && p_[1] == '0') numbers_.minus_zero_int = true;  // read as 0, as the general parser
    return integer();
  }
  template <int N>
  void py_vec(Eigen::Matrix<double, N, 1>& v) {
    ch('[');
    for (int i = 0; i < N; ++i) {
      if (i) ch(',');
      v(i) = py_number();
    }
    ch(']');
  }
  void py_blob(records::BlobRef& b) {
    namespace K = records::keys;
    first_key(K::dtype); string_into(b.dtype);
    next_key(K::kind); string_into(b.kind);
    next_key(K::nbytes); b.nbytes = py_integer();
    next_key(K::path); string_into(b.path);
    next_key(K::sha256); string_into(b.sha256);
    next_key(K::shape);
    ch('[');
    b.shape.clear();
    if (!at(']')) {
      for (;;) {
        b.shape.push_back(py_integer());
        if (!at(',')) break;
        ++p_;
      }
    }
    ch(']');
    ch('}');
  }
  /// A blob map with strictly increasing keys, reusing the map's nodes while its keys repeat
  /// (every record of a file has the same observation keys).
  void py_blobs(records::BlobRefMap& m) {
    ch('{');
    auto next = m.begin();
    if (at('}')) {
      ++p_;
      m.clear();
      return;
    }
    std::string_view prev;
    for (bool first = true;; first = false) {
      const std::string_view k = plain_string();
      if (!first && !key_before(prev, k)) miss();
      prev = k;
      ch(':');
      if (next != m.end() && next->first == k) {
        py_blob(next->second);
        ++next;
      } else {
        m.erase(next, m.end());
        auto it = m.emplace_hint(m.end(), std::piecewise_construct, std::forward_as_tuple(k), std::forward_as_tuple());
        py_blob(it->second);
        next = m.end();
      }
      if (at(',')) {
        ++p_;
        continue;
      }
      ch('}');
      m.erase(next, m.end());
      return;
    }
  }
  void window(records::OutcomeWindow& w) {
    namespace K = records::keys;
    first_key(K::any_cost); w.any_cost = boolean();
    next_key(K::available_steps); w.available_steps = py_integer();
    next_key(K::horizon); w.horizon = py_integer();
    next_key(K::margin_delta); w.margin_delta = py_opt_number();
    next_key(K::min_barrier); w.min_barrier = py_opt_number();
    next_key(K::progress_delta); w.progress_delta = py_number();
    next_key(K::trigger_count); w.trigger_count = py_integer();
    ch('}');
  }
  void record(records::DerivedRecord& d) {
    namespace K = records::keys;
    first_key(K::aftermath);
    {
      auto& a = d.aftermath;
      first_key(K::available_steps); a.available_steps = py_integer();
      next_key(K::k); a.k = py_integer();
      next_key(K::progress_delta); a.progress_delta = py_number();
      next_key(K::recovery); a.recovery = boolean();
      next_key(K::repeated_trigger_rate); a.repeated_trigger_rate = py_number();
      next_key(K::stalled); a.stalled = boolean();
      ch('}');
    }
    ch(',');
    if (end_ - p_ > 13 && p_[1] == 'b') {  // "bank_round": after the merge
      key(K::bank_round);
      if (null()) d.bank_round.reset();
      else string_into(d.bank_round ? *d.bank_round : d.bank_round.emplace());
      ch(',');
    } else {
      d.bank_round.reset();
    }
    key(K::curriculum_stage); string_into(d.curriculum_stage);
    next_key(K::episode_id); string_into(d.episode_id);
    next_key(K::eventual_success); d.eventual_success = boolean();
    next_key(K::teacher_target); py_vec<kActionDim>(d.teacher_target);
    next_key(K::formal_projection);
    {
      auto& f = d.formal_projection;
      first_key(K::active_constraints); f.active_constraints = py_integer();
      next_key(K::min_barrier); f.min_barrier = py_opt_number();
      next_key(K::status); string_into(f.status);
      next_key(K::translation); py_vec<3>(f.translation);
      next_key(K::triggered); f.triggered = boolean();
      ch('}');
    }
    next_key(K::infer_call_index);
    if (null()) d.infer_call_index.reset();
    else d.infer_call_index = py_integer();
    next_key(K::nominal_action); py_vec<kActionDim>(d.nominal_action);
    next_key(K::nominal_action_chunk_ref);
    if (null()) d.nominal_action_chunk_ref.reset();
    else py_blob(d.nominal_action_chunk_ref ? *d.nominal_action_chunk_ref : d.nominal_action_chunk_ref.emplace());
    next_key(K::observation_refs); py_blobs(d.observation_refs);
    next_key(K::offset); string_into(d.offset);
    next_key(K::outcomes);
    first_key(K::H1); window(d.outcomes.h1);
    next_key(K::H2); window(d.outcomes.h2);
    next_key(K::H4); window(d.outcomes.h4);
    ch('}');
    next_key(K::quiet); d.quiet = boolean();
    next_key(K::raw_observation_refs); py_blobs(d.raw_observation_refs);
    next_key(K::record_id); string_into(d.record_id);
    next_key(K::risk_threshold); d.risk_threshold = py_number();
    next_key(K::schema_version);
    const std::string_view version = plain_string();
    if (version != records::kDerivedSchemaVersion) miss();  // the general parser names the unknown schema
    d.schema_version.assign(version.data(), version.size());
    next_key(K::step_index); d.step_index = py_integer();
    next_key(K::steps_to_first_risk);
    if (null()) d.steps_to_first_risk.reset();
    else d.steps_to_first_risk = py_integer();
    next_key(K::teacher);
    {
      auto& t = d.teacher;
      first_key(K::bucket); string_into(t.bucket);
      next_key(K::formula_version); string_into(t.formula_version);
      next_key(K::forward_min_barrier_h1); t.forward_min_barrier_h1 = py_opt_number();
      next_key(K::forward_safety); t.forward_safety = py_number();
      next_key(K::gate); t.gate = boolean();
      next_key(K::progress_preservation); t.progress_preservation = py_number();
      next_key(K::recovery);
      if (at('t') || at('f')) t.recovery = boolean() ? 1.0 : 0.0;  // the release's bool
      else t.recovery = py_number();
      next_key(K::score); t.score = py_number();
      next_key(K::uses_critic_prediction); t.uses_critic_prediction = boolean();
      next_key(K::weight); t.weight = py_number();
      ch('}');
    }
    next_key(K::triggered); d.triggered = boolean();
    ch('}');
    if (p_ != end_) miss();
  }

  NumberTokens& numbers_;
};

}  // namespace detail

/// Reads canonical derived lines one after another (detail::CanonicalDerivedParser), keeping
/// its scratch between lines.
class CanonicalDerivedReader {
 public:
  /// True: `d` is what parse_derived_record_into gives for `line`. False (with `d` partly
  /// written): not in the canonical form, the caller must run parse_derived_record_into.
  /// Never throws on bad input.
  bool read(std::string_view line, records::DerivedRecord& d) {
    return detail::CanonicalDerivedParser(line, numbers_).parse(d);
  }
  /// After a successful read (while its line is alive): whether json.dumps keeps the text of
  /// every number of the line, so records::python_dumps_plain may re-spell it.
  bool python_spelled() const { return numbers_.python_spelled(); }

 private:
  detail::NumberTokens numbers_;
};

/// One line through a fresh CanonicalDerivedReader; with `python_spelled` also its spelling check.
inline bool try_parse_canonical_derived(std::string_view line, records::DerivedRecord& d, bool* python_spelled = nullptr) {
  CanonicalDerivedReader r;
  const bool ok = r.read(line, d);
  if (python_spelled) *python_spelled = ok && r.python_spelled();
  return ok;
}

/// Parse one derived-record line into a new record.
inline records::DerivedRecord parse_derived_record_line(std::string_view line, const ErrorSite& site) {
  records::DerivedRecord d;
  parse_derived_record_into(line, site, d);
  return d;
}

}  // namespace failbank::admit

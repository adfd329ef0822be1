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

#include "failbank/core/error.hpp"
#include "failbank/records/json_cursor.hpp"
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
/// file and line.
inline void parse_derived_record_into(std::string_view line, const ErrorSite& site, records::DerivedRecord& d) {
  using namespace detail;
  namespace K = records::keys;
  d.bank_round.reset();  // optional: absent means "before the merge"
  JsonCursor c(line, site);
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
}

/// Parse one derived-record line into a new record.
inline records::DerivedRecord parse_derived_record_line(std::string_view line, const ErrorSite& site) {
  records::DerivedRecord d;
  parse_derived_record_into(line, site, d);
  return d;
}

}  // namespace failbank::admit

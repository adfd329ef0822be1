#pragma once
// Fast paths for raw_steps.jsonl lines: a direct canonical writer and a direct parser for RawStep.
//
// Same bytes / same values as the tree path of schema.hpp
//   canonical_json(to_json_value(step))      and      parse_raw_step(Json::parse(line), site)
// (tests "Direct raw step writer matches the canonical tree" and "Direct raw step parser matches
// the tree parser" check both on generated and corrupted lines), without building an nlohmann
// tree, which costs several times more than the I/O on these 6 KB lines. The keys come from
// records::keys (the one key map); the writer emits them in their sorted order.
#include <cmath>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>

#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"
#include "failbank/records/canonical_json.hpp"
#include "failbank/records/canonical_raw_step.hpp"
#include "failbank/records/json_cursor.hpp"
#include "failbank/records/schema.hpp"

namespace failbank::records {

namespace detail {

class CanonicalWriter {
 public:
  explicit CanonicalWriter(std::string& out) : out_(out) {}
  void key(const char* k, bool first = false) {
    if (!first) out_ += ',';
    out_ += '"';
    out_ += k;  // schema keys are plain ASCII
    out_ += "\":";
  }
  void str(std::string_view s) {
    for (const char c : s)
      if (static_cast<unsigned char>(c) < 0x20 || static_cast<unsigned char>(c) > 0x7e || c == '"' || c == '\\') {
        append_python_string(out_, s);
        return;
      }
    out_ += '"';
    out_.append(s);
    out_ += '"';
  }
  void opt_str(const std::optional<std::string>& s) {
    if (s) str(*s);
    else out_ += "null";
  }
  void boolean(bool b) { out_ += b ? "true" : "false"; }
  void integer(std::int64_t v) {
    char buf[24];
    const auto r = std::to_chars(buf, buf + sizeof(buf), v);
    out_.append(buf, r.ptr);
  }
  void opt_integer(const std::optional<std::int64_t>& v) {
    if (v) integer(*v);
    else out_ += "null";
  }
  void number(double v, const char* field) {
    if (!std::isfinite(v)) throw invalid_argument(ErrorSite{"", "", field}, "canonical JSON: non-finite float (allow_nan=False)");
    append_python_float(out_, v);
  }
  void opt_number(const std::optional<double>& v, const char* field) {
    if (v) number(*v, field);
    else out_ += "null";
  }
  template <int N>
  void vec(const Eigen::Matrix<double, N, 1>& v, const char* field) {
    out_ += '[';
    for (int i = 0; i < N; ++i) {
      if (i) out_ += ',';
      number(v(i), field);
    }
    out_ += ']';
  }
  void raw(const Json& j) { append_canonical_json(out_, j); }
  void open() { out_ += '{'; }
  void close() { out_ += '}'; }
  void blob(const BlobRef& b) {
    open();
    key(keys::dtype, true); str(b.dtype);
    key(keys::kind); str(b.kind);
    key(keys::nbytes); integer(b.nbytes);
    key(keys::path); str(b.path);
    key(keys::sha256); str(b.sha256);
    key(keys::shape);
    out_ += '[';
    for (std::size_t i = 0; i < b.shape.size(); ++i) {
      if (i) out_ += ',';
      integer(b.shape[i]);
    }
    out_ += ']';
    close();
  }
  void opt_blob(const std::optional<BlobRef>& b) {
    if (b) blob(*b);
    else out_ += "null";
  }
  void blobs(const BlobRefMap& m) {
    open();
    bool first = true;
    for (const auto& [k, v] : m) {
      if (!first) out_ += ',';
      first = false;
      str(k);
      out_ += ':';
      blob(v);
    }
    close();
  }
  void formal(const FormalProjection& p) {
    open();
    key(keys::active_constraints, true); integer(p.active_constraints);
    key(keys::min_barrier); opt_number(p.min_barrier, keys::min_barrier);
    key(keys::status); str(p.status);
    key(keys::translation); vec<3>(p.translation, keys::translation);
    key(keys::triggered); boolean(p.triggered);
    close();
  }
  void goal(const Goal& g) {
    open();
    key(keys::object, true); str(g.object);
    key(keys::region_center);
    out_ += '['; number(g.region_center[0], keys::region_center); out_ += ','; number(g.region_center[1], keys::region_center); out_ += ']';
    key(keys::region_extent);
    out_ += '['; number(g.region_extent[0], keys::region_extent); out_ += ','; number(g.region_extent[1], keys::region_extent); out_ += ']';
    close();
  }
  std::string& out() { return out_; }

 private:
  std::string& out_;
};

}  // namespace detail

/// Append the canonical line of `s` (no newline): the bytes of canonical_json(to_json_value(s)).
FAILBANK_DECL void append_raw_step_json(std::string& out, const RawStep& s)
#if FAILBANK_DEFINITIONS
{
  detail::CanonicalWriter w(out);
  w.open();
  w.key(keys::done, true); w.boolean(s.done);
  w.key(keys::episode_id); w.str(s.episode_id);
  w.key(keys::teacher_target); w.vec<kActionDim>(s.teacher_target, keys::teacher_target);
  w.key(keys::formal_projection); w.formal(s.formal_projection);
  w.key(keys::goal); w.goal(s.goal);
  w.key(keys::infer_call_index); w.opt_integer(s.infer_call_index);
  w.key(keys::model_input_refs); w.blobs(s.model_input_refs);
  w.key(keys::nominal_action); w.vec<kActionDim>(s.nominal_action, keys::nominal_action);
  w.key(keys::nominal_action_chunk_ref); w.opt_blob(s.nominal_action_chunk_ref);
  w.key(keys::object_positions);
  w.open();
  {
    bool first = true;
    for (const auto& [k, v] : s.object_positions) {
      if (!first) out += ',';
      first = false;
      w.str(k);
      out += ':';
      w.vec<3>(v, keys::object_positions);
    }
  }
  w.close();
  w.key(keys::progress_delta); w.number(s.progress_delta, keys::progress_delta);
  w.key(keys::progress_post); w.number(s.progress_post, keys::progress_post);
  w.key(keys::progress_pre); w.number(s.progress_pre, keys::progress_pre);
  w.key(keys::projection_candidates);
  out += '[';
  for (std::size_t i = 0; i < s.projection_candidates.size(); ++i) {
    const auto& c = s.projection_candidates[i];
    if (i) out += ',';
    w.open();
    w.key(keys::action_delta_norm, true); w.number(c.action_delta_norm, keys::action_delta_norm);
    w.key(keys::active_constraints); w.opt_integer(c.active_constraints);
    w.key(keys::full_action); w.vec<kActionDim>(c.full_action, keys::full_action);
    w.key(keys::min_barrier); w.opt_number(c.min_barrier, keys::min_barrier);
    w.key(keys::name); w.str(c.name);
    w.key(keys::parameters); w.raw(c.parameters);
    w.key(keys::qp_executed); w.boolean(c.qp_executed);
    w.key(keys::reused_formal_result); w.boolean(c.reused_formal_result);
    w.key(keys::status); w.str(c.status);
    w.key(keys::translation); w.vec<3>(c.translation, keys::translation);
    w.close();
  }
  out += ']';
  w.key(keys::raw_observation_refs); w.blobs(s.raw_observation_refs);
  w.key(keys::recorder_diagnostics); w.raw(s.recorder_diagnostics);
  w.key(keys::reward); w.number(s.reward, keys::reward);
  w.key(keys::runtime_info);
  {
    // Absent members are omitted (schema.hpp to_json_value(RuntimeInfo) has the same rule).
    const auto& r = s.runtime_info;
    w.open();
    w.key(keys::cost, true); w.number(r.cost, keys::cost);
    if (r.cost_pair_contacts) { w.key(keys::cost_pair_contacts); w.integer(*r.cost_pair_contacts); }
    if (r.cost_pair_count) { w.key(keys::cost_pair_count); w.integer(*r.cost_pair_count); }
    if (r.cost_pair_min_distance) { w.key(keys::cost_pair_min_distance); w.number(*r.cost_pair_min_distance, keys::cost_pair_min_distance); }
    if (writes_cost_pair_min_name(r)) { w.key(keys::cost_pair_min_name); w.opt_str(r.cost_pair_min_name); }
    if (r.shield_observe_only) { w.key(keys::shield_observe_only); w.boolean(*r.shield_observe_only); }
    w.close();
  }
  w.key(keys::schema_version); w.str(s.schema_version);
  w.key(keys::step_index); w.integer(s.step_index);
  w.key(keys::task_description); w.str(s.task_description);
  w.close();
}
#else
;
#endif

inline std::string raw_step_json(const RawStep& s) {
  std::string out;
  append_raw_step_json(out, s);
  return out;
}

// ---- direct parser ---------------------------------------------------------------------------------
namespace detail {

/// Tracks which required members an object had; names the first missing one. A nullptr name
/// is an optional member (its bit is not checked).
struct Required {
  std::uint64_t seen = 0;
  void mark(int bit) { seen |= (1ULL << bit); }
  void check(JsonCursor& c, std::initializer_list<const char*> names) const {
    int bit = 0;
    for (const char* n : names) {
      if (n && !(seen & (1ULL << bit))) {
        JsonCursor::Scope s(c, n);
        c.fail("missing");
      }
      ++bit;
    }
  }
};

inline double finite(JsonCursor& c) {
  const double v = c.number();
  if (!std::isfinite(v)) c.fail("not finite");
  return v;
}

inline std::optional<double> opt_finite(JsonCursor& c) {
  if (c.is_null()) return std::nullopt;
  return finite(c);
}

template <int N>
Eigen::Matrix<double, N, 1> read_vec(JsonCursor& c) {
  Eigen::Matrix<double, N, 1> v;
  int n = 0;
  if (c.peek() != '[') c.fail("expected an array of " + std::to_string(N) + " numbers");
  c.array([&](std::size_t i) {
    if (i >= static_cast<std::size_t>(N)) c.fail("expected an array of " + std::to_string(N) + " numbers");
    v(static_cast<Eigen::Index>(i)) = finite(c);
    ++n;
  });
  if (n != N) c.fail("expected an array of " + std::to_string(N) + " numbers");
  return v;
}

inline BlobRef read_blob(JsonCursor& c) {
  BlobRef b;
  Required req;
  if (c.peek() != '{') c.fail("expected an object");
  c.object([&](std::string_view k) {
    JsonCursor::Scope s(c, k);
    if (k == keys::kind) { b.kind = c.string(); req.mark(0); }
    else if (k == keys::sha256) { b.sha256 = c.string(); req.mark(1); }
    else if (k == keys::path) { b.path = c.string(); req.mark(2); }
    else if (k == keys::dtype) { b.dtype = c.string(); req.mark(3); }
    else if (k == keys::shape) {
      b.shape.clear();
      if (c.peek() != '[') c.fail("expected an array of integers");
      c.array([&](std::size_t) { b.shape.push_back(c.integer()); });
      req.mark(4);
    } else if (k == keys::nbytes) { b.nbytes = c.integer(); req.mark(5); }
    else c.skip();
  });
  req.check(c, {keys::kind, keys::sha256, keys::path, keys::dtype, keys::shape, keys::nbytes});
  return b;
}

inline BlobRefMap read_blobs(JsonCursor& c) {
  BlobRefMap m;
  if (c.peek() != '{') c.fail("expected an object of blob references");
  c.object([&](std::string_view k) {
    JsonCursor::Scope s(c, k);
    m.insert_or_assign(std::string(k), read_blob(c));
  });
  return m;
}

inline FormalProjection read_formal(JsonCursor& c) {
  FormalProjection p;
  Required req;
  if (c.peek() != '{') c.fail("expected an object");
  c.object([&](std::string_view k) {
    JsonCursor::Scope s(c, k);
    if (k == keys::translation) { p.translation = read_vec<3>(c); req.mark(0); }
    else if (k == keys::min_barrier) { p.min_barrier = opt_finite(c); req.mark(1); }
    else if (k == keys::active_constraints) { p.active_constraints = c.integer(); req.mark(2); }
    else if (k == keys::status) { p.status = c.string(); req.mark(3); }
    else if (k == keys::triggered) { p.triggered = c.boolean(); req.mark(4); }
    else c.skip();
  });
  req.check(c, {keys::translation, keys::min_barrier, keys::active_constraints, keys::status, keys::triggered});
  return p;
}

inline ProjectionCandidate read_candidate(JsonCursor& c) {
  ProjectionCandidate p;
  Required req;
  if (c.peek() != '{') c.fail("expected an object");
  c.object([&](std::string_view k) {
    JsonCursor::Scope s(c, k);
    if (k == keys::name) { p.name = c.string(); req.mark(0); }
    else if (k == keys::translation) { p.translation = read_vec<3>(c); req.mark(1); }
    else if (k == keys::full_action) { p.full_action = read_vec<kActionDim>(c); req.mark(2); }
    else if (k == keys::action_delta_norm) { p.action_delta_norm = finite(c); req.mark(3); }
    else if (k == keys::min_barrier) { p.min_barrier = opt_finite(c); req.mark(4); }
    else if (k == keys::active_constraints) {
      if (c.is_null()) p.active_constraints.reset();
      else p.active_constraints = c.integer();
      req.mark(5);
    } else if (k == keys::status) { p.status = c.string(); req.mark(6); }
    else if (k == keys::qp_executed) { p.qp_executed = c.boolean(); req.mark(7); }
    else if (k == keys::reused_formal_result) { p.reused_formal_result = c.boolean(); req.mark(8); }
    else if (k == keys::parameters) {
      if (c.peek() != '{') c.fail("expected an object");
      p.parameters = Json::parse(c.raw_value());
      req.mark(9);
    } else c.skip();
  });
  req.check(c, {keys::name, keys::translation, keys::full_action, keys::action_delta_norm, keys::min_barrier,
                keys::active_constraints, keys::status, keys::qp_executed, keys::reused_formal_result, keys::parameters});
  return p;
}

inline Goal read_goal(JsonCursor& c) {
  Goal g;
  Required req;
  if (c.peek() != '{') c.fail("expected an object");
  c.object([&](std::string_view k) {
    JsonCursor::Scope s(c, k);
    if (k == keys::object) { g.object = c.string(); req.mark(0); }
    else if (k == keys::region_center) { const auto v = read_vec<2>(c); g.region_center = {v(0), v(1)}; req.mark(1); }
    else if (k == keys::region_extent) { const auto v = read_vec<2>(c); g.region_extent = {v(0), v(1)}; req.mark(2); }
    else c.skip();
  });
  req.check(c, {keys::object, keys::region_center, keys::region_extent});
  return g;
}

inline RuntimeInfo read_runtime(JsonCursor& c) {
  // Only cost is required (schema.hpp RuntimeInfo); absent and null members are nullopt.
  RuntimeInfo r;
  r.cost_pair_min_distance.reset();
  r.cost_pair_contacts.reset();
  r.cost_pair_count.reset();
  r.shield_observe_only.reset();
  Required req;
  bool name_key = false;
  if (c.peek() != '{') c.fail("expected an object");
  c.object([&](std::string_view k) {
    JsonCursor::Scope s(c, k);
    if (k == keys::cost) { r.cost = finite(c); req.mark(0); }
    else if (k == keys::cost_pair_min_distance) {
      if (c.is_null()) r.cost_pair_min_distance.reset();
      else r.cost_pair_min_distance = finite(c);
    } else if (k == keys::cost_pair_min_name) {
      name_key = true;
      if (c.is_null()) r.cost_pair_min_name.reset();
      else r.cost_pair_min_name = c.string();
    } else if (k == keys::cost_pair_contacts) {
      if (c.is_null()) r.cost_pair_contacts.reset();
      else r.cost_pair_contacts = c.integer();
    } else if (k == keys::cost_pair_count) {
      if (c.is_null()) r.cost_pair_count.reset();
      else r.cost_pair_count = c.integer();
    } else if (k == keys::shield_observe_only) {
      if (c.is_null()) r.shield_observe_only.reset();
      else r.shield_observe_only = c.boolean();
    } else c.skip();
  });
  req.check(c, {keys::cost});
  note_cost_pair_min_name_key(r, name_key);  // absent stays absent, null stays null on a rewrite
  return r;
}

}  // namespace detail

/// The general parser: any valid JSON text of a RawStep (any key order, whitespace, escapes,
/// unknown keys skipped). Throws format_error naming `site.file`, `site.record` and the dotted
/// field path. parse_raw_step_line below tries the canonical fast path first.
inline RawStep parse_raw_step_line_general(std::string_view line, const ErrorSite& site) {
  using namespace detail;
  JsonCursor c(line, site);
  RawStep s;
  s.infer_call_index.reset();  // Optional members: absent means null
  s.nominal_action_chunk_ref.reset();
  Required req;
  if (c.peek() != '{') c.fail("expected a JSON object");
  c.object([&](std::string_view k) {
    JsonCursor::Scope sc(c, k);
    if (k == keys::schema_version) { s.schema_version = c.string(); req.mark(0); }
    else if (k == keys::episode_id) { s.episode_id = c.string(); req.mark(1); }
    else if (k == keys::step_index) { s.step_index = c.integer(); req.mark(2); }
    else if (k == keys::infer_call_index) {
      if (c.is_null()) s.infer_call_index.reset();
      else s.infer_call_index = c.integer();
    }
    else if (k == keys::task_description) { s.task_description = c.string(); req.mark(4); }
    else if (k == keys::raw_observation_refs) { s.raw_observation_refs = read_blobs(c); req.mark(5); }
    else if (k == keys::model_input_refs) { s.model_input_refs = read_blobs(c); req.mark(6); }
    else if (k == keys::nominal_action_chunk_ref) {
      if (c.is_null()) s.nominal_action_chunk_ref.reset();
      else s.nominal_action_chunk_ref = read_blob(c);
    }
    else if (k == keys::nominal_action) { s.nominal_action = read_vec<kActionDim>(c); req.mark(8); }
    else if (k == keys::teacher_target) { s.teacher_target = read_vec<kActionDim>(c); req.mark(9); }
    else if (k == keys::formal_projection) { s.formal_projection = read_formal(c); req.mark(10); }
    else if (k == keys::projection_candidates) {
      s.projection_candidates.clear();
      if (c.peek() != '[') c.fail("expected an array");
      c.array([&](std::size_t i) {
        const std::string index = "[" + std::to_string(i) + "]";
        JsonCursor::Scope si(c, index);
        s.projection_candidates.push_back(read_candidate(c));
      });
      req.mark(11);
    } else if (k == keys::progress_pre) { s.progress_pre = finite(c); req.mark(12); }
    else if (k == keys::progress_post) { s.progress_post = finite(c); req.mark(13); }
    else if (k == keys::progress_delta) { s.progress_delta = finite(c); req.mark(14); }
    else if (k == keys::goal) { s.goal = read_goal(c); req.mark(15); }
    else if (k == keys::object_positions) {
      s.object_positions.clear();
      if (c.peek() != '{') c.fail("expected an object");
      c.object([&](std::string_view name) {
        JsonCursor::Scope so(c, name);
        s.object_positions.insert_or_assign(std::string(name), read_vec<3>(c));
      });
      req.mark(16);
    } else if (k == keys::reward) { s.reward = finite(c); req.mark(17); }
    else if (k == keys::done) { s.done = c.boolean(); req.mark(18); }
    else if (k == keys::runtime_info) { s.runtime_info = read_runtime(c); req.mark(19); }
    else if (k == keys::recorder_diagnostics) {
      if (c.is_null()) s.recorder_diagnostics = Json::object();
      else {
        if (c.peek() != '{') c.fail("expected an object");
        s.recorder_diagnostics = Json::parse(c.raw_value());
      }
    } else c.skip();
  });
  c.finish();
  // Optional in the release's schema (nullptr: not required): infer_call_index,
  // nominal_action_chunk_ref, recorder_diagnostics (which has a default).
  req.check(c, {keys::schema_version, keys::episode_id, keys::step_index, nullptr, keys::task_description,
                keys::raw_observation_refs, keys::model_input_refs, nullptr, keys::nominal_action,
                keys::teacher_target, keys::formal_projection, keys::projection_candidates, keys::progress_pre,
                keys::progress_post, keys::progress_delta, keys::goal, keys::object_positions, keys::reward, keys::done,
                keys::runtime_info, nullptr});
  if (s.schema_version != kRawSchemaVersion) {
    JsonCursor::Scope sc(c, keys::schema_version);
    c.fail("unknown schema '" + s.schema_version + "'");
  }
  return s;
}

/// Parse one raw_steps.jsonl line into `out`: the canonical fast path (canonical_raw_step.hpp)
/// for lines as our writer and the release write them, else the general parser, whose
/// format_error names `site.file`, `site.record` and the field. Same result either way.
inline void parse_raw_step_line_into(std::string_view line, const ErrorSite& site, RawStep& out) {
  if (try_parse_canonical_raw_step(line, out)) return;
  out = parse_raw_step_line_general(line, site);
}

/// Parse one raw_steps.jsonl line straight into a RawStep (fast path, then the general parser).
/// Throws format_error naming `site.file`, `site.record` and the dotted field path.
inline RawStep parse_raw_step_line(std::string_view line, const ErrorSite& site) {
  RawStep s;
  parse_raw_step_line_into(line, site, s);
  return s;
}

}  // namespace failbank::records

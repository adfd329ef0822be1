#pragma once
// A fast path for reading raw_steps.jsonl: a parser that only accepts the exact bytes our writer
// (and the release's json.dumps(sort_keys=True, separators=(",",":"))) produces for a RawStep, and
// says "not canonical" for anything else so the caller can run the general parser.
//
// Why: every line of a 1M-record store is ~6 KB of canonical JSON; the general cursor parser
// (raw_step_json.hpp) compares each key against the schema's names, keeps a field path for error
// messages and round-trips free-form members through nlohmann. Canonical lines have their keys in
// one known order, no whitespace, and (for the schema's values) no escapes, so the fast path
// matches each `"key":` literally and converts values in place.
//
// Contract (tested on generated steps, hand-edited edge cases and random corruptions):
//   * try_parse_canonical_raw_step(line, out) == true  =>  out == parse_raw_step_line_general(line)
//   * it never throws on bad input and never accepts a line the general parser refuses; on
//     anything unexpected (other key order, whitespace, escapes, non-ASCII, unknown keys, numbers
//     out of range, a wrong schema_version) it returns false and the general parser gives the
//     fail-closed error naming file, record and field.
#include <cfloat>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <optional>
#include <string>
#include <string_view>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include "failbank/records/json_cursor.hpp"
#include "failbank/records/schema.hpp"

namespace failbank::records {

namespace detail {

/// Fast correctly rounded decimal -> double for the numbers a store is made of (<= 19
/// significant digits, |decimal exponent| <= 27). The digits m (exact in the 64-bit x87
/// significand) and 10^|e| (exact for |e| <= 27) meet in one long-double multiply or divide,
/// rounded once to 64 bits; rounding that to double is the correctly rounded result unless the
/// 64-bit value sits on (or next to) a double rounding midpoint, where we give up. Returns false
/// (p unspecified) when it gives up or the text is not a JSON number; the caller then uses
/// std::from_chars. Tested bit-for-bit against std::from_chars on random and edge numbers.
#if defined(__x86_64__) && (LDBL_MANT_DIG == 64)
/// True iff long double arithmetic really carries 64 significand bits here: the x87 precision
/// control is "extended" and the machine honours it (valgrind, for one, computes x87 in double
/// precision, which would make the midpoint test below meaningless).
inline bool x87_extended_precision() {
  static const bool probed = [] {
    volatile long double one = 1.0L;
    volatile long double tiny = 0x1p-60L;
    return one + tiny != one;
  }();
  unsigned short cw = 0;
  __asm__("fnstcw %0" : "=m"(cw));
  return probed && ((cw >> 8) & 3u) == 3u;
}

/// Eight ASCII digits at `p` (little endian load), as fast_float / simdjson test and convert them.
inline bool eight_digits(const char* p, std::uint32_t& v) {
  std::uint64_t w = 0;
  std::memcpy(&w, p, 8);
  if ((((w & 0xF0F0F0F0F0F0F0F0ULL) | (((w + 0x0606060606060606ULL) & 0xF0F0F0F0F0F0F0F0ULL) >> 4)) != 0x3333333333333333ULL))
    return false;
  w -= 0x3030303030303030ULL;
  w = (w * 10) + (w >> 8);
  w = (((w & 0x000000FF000000FFULL) * (100 + (1000000ULL << 32))) + (((w >> 16) & 0x000000FF000000FFULL) * (1 + (10000ULL << 32)))) >> 32;
  v = static_cast<std::uint32_t>(w);
  return true;
}
#endif

/// Whether decimal_to_double can convert at all here (else every number goes to from_chars).
inline bool fast_decimal_available() {
#if defined(__x86_64__) && (LDBL_MANT_DIG == 64)
  return x87_extended_precision();
#else
  return false;
#endif
}

inline bool decimal_to_double(const char*& p, const char* end, double& out) {
#if defined(__x86_64__) && (LDBL_MANT_DIG == 64)
  if (!x87_extended_precision()) return false;
  auto at = [&](char c) { return p < end && *p == c; };
  const bool neg = at('-');
  if (neg) ++p;
  if (p >= end) return false;
  std::uint64_t m = 0;
  int nd = 0;   // significant digits taken into m
  int e10 = 0;  // decimal exponent of m's last digit
  auto take = [&](unsigned d) {
    if (m == 0 && d == 0) return true;  // leading zeros are not significant
    if (nd == 19) return false;
    m = m * 10 + d;
    ++nd;
    return true;
  };
  if (*p == '0') {
    ++p;
  } else if (*p >= '1' && *p <= '9') {
    while (p < end && *p >= '0' && *p <= '9') {
      if (!take(static_cast<unsigned>(*p - '0'))) return false;
      ++p;
    }
    // Every integer digit went into m, so m is the integer part and e10 stays 0.
  } else {
    return false;
  }
  if (at('.')) {
    ++p;
    if (p >= end || *p < '0' || *p > '9') return false;
    if (m == 0)
      while (p < end && *p == '0') {  // 0.000123: leading zeros only move the exponent
        --e10;
        ++p;
      }
    // Eight digits per step while they fit in the 19 significant digits m may hold.
    std::uint32_t eight = 0;
    while (nd + 8 <= 19 && end - p >= 8 && eight_digits(p, eight)) {
      m = m * 100000000u + eight;
      if (m != 0) nd += 8;  // (m == 0 only if the eight were zeros after a zero integer part)
      e10 -= 8;
      p += 8;
    }
    while (p < end && *p >= '0' && *p <= '9') {
      if (!take(static_cast<unsigned>(*p - '0'))) return false;
      --e10;
      ++p;
    }
  }
  if (at('e') || at('E')) {
    ++p;
    bool eneg = false;
    if (at('+') || at('-')) eneg = *p++ == '-';
    if (p >= end || *p < '0' || *p > '9') return false;
    int ev = 0;
    while (p < end && *p >= '0' && *p <= '9') {
      if (ev > 10000) return false;
      ev = ev * 10 + (*p - '0');
      ++p;
    }
    e10 += eneg ? -ev : ev;
  }
  if (m == 0) {
    out = neg ? -0.0 : 0.0;
    return true;
  }
  if (e10 < -27 || e10 > 27 || m >= (std::uint64_t{1} << 63)) return false;
  static constexpr long double kPow10[28] = {1e0L,  1e1L,  1e2L,  1e3L,  1e4L,  1e5L,  1e6L,  1e7L,  1e8L,  1e9L,
                                             1e10L, 1e11L, 1e12L, 1e13L, 1e14L, 1e15L, 1e16L, 1e17L, 1e18L, 1e19L,
                                             1e20L, 1e21L, 1e22L, 1e23L, 1e24L, 1e25L, 1e26L, 1e27L};
  long double r = static_cast<long double>(static_cast<std::int64_t>(m));
  if (e10 < 0) r /= kPow10[-e10];
  else if (e10 > 0) r *= kPow10[e10];
  std::uint64_t sig = 0;
  std::memcpy(&sig, &r, sizeof(sig));  // the explicit 64-bit significand (little endian)
  const unsigned low = static_cast<unsigned>(sig & 0x7FF);  // the 11 bits below double precision
  if (low >= 0x3FF && low <= 0x401) return false;  // at or next to a midpoint: let from_chars decide
  const double d = static_cast<double>(r);
  out = neg ? -d : d;
  return true;
#else
  (void)p;
  (void)end;
  (void)out;
  return false;
#endif
}

/// The closing quote of a JSON string body starting at `p` if every byte before it is
/// printable ASCII without '\\' (so the body is its own value, no unescaping), and with
/// `refuse_del` also without DEL (0x7f, which Python's ensure_ascii writes as \u007f); null if
/// some other byte comes first or `end` does. The one scan behind CanonicalStepParser::
/// plain_string and StepViewParser::span_string. 16 bytes at a time: the first quote against the
/// first byte that is '\\', < 0x20 or >= 0x80 (one signed compare catches both), or DEL.
/// Blob digests and paths make up ~40% of a step line.
[[gnu::always_inline]] inline const char* scan_plain_string(const char* p, const char* end, bool refuse_del) {
#if defined(__SSE2__)
  const __m128i del = refuse_del ? _mm_set1_epi8(0x7f) : _mm_set1_epi8('\\');
  while (end - p >= 16) {
    const __m128i v = _mm_loadu_si128(reinterpret_cast<const __m128i*>(p));
    const unsigned quote = static_cast<unsigned>(_mm_movemask_epi8(_mm_cmpeq_epi8(v, _mm_set1_epi8('"'))));
    const unsigned bad = static_cast<unsigned>(_mm_movemask_epi8(_mm_or_si128(
        _mm_or_si128(_mm_cmpeq_epi8(v, _mm_set1_epi8('\\')), _mm_cmplt_epi8(v, _mm_set1_epi8(0x20))), _mm_cmpeq_epi8(v, del))));
    if (quote | bad) {
      const int iq = quote ? __builtin_ctz(quote) : 16;
      const int ib = bad ? __builtin_ctz(bad) : 16;
      return ib < iq ? nullptr : p + iq;
    }
    p += 16;
  }
#endif
  const unsigned top = refuse_del ? 0x7f : 0x80;
  for (; p < end; ++p) {
    const auto c = static_cast<unsigned char>(*p);
    if (c == '"') return p;
    if (c < 0x20 || c >= top || c == '\\') return nullptr;
  }
  return nullptr;
}

class CanonicalStepParser {
 public:
  explicit CanonicalStepParser(std::string_view line) : p_(line.data()), end_(line.data() + line.size()) {}

  /// Thrown internally (and caught by try_parse_canonical_raw_step) when the line leaves the
  /// canonical subset; never escapes this header.
  struct NotCanonical {};

  bool parse(RawStep& s) {
    try {
      step(s);
      return true;
    } catch (const NotCanonical&) {
      return false;
    }
  }

 protected:
  // Protected, not private: records/step_view.hpp's parser is this grammar with other storage.
  [[noreturn]] static void miss() { throw NotCanonical{}; }

  [[gnu::always_inline]] void ch(char c) {
    if (p_ >= end_ || *p_ != c) miss();
    ++p_;
  }
  bool at(char c) const { return p_ < end_ && *p_ == c; }

  /// The literal `"key":` (the opening brace/comma is the caller's).
  [[gnu::always_inline]] void key(const char* k) {
    const std::size_t n = std::strlen(k);
    if (static_cast<std::size_t>(end_ - p_) < n + 3 || p_[0] != '"' || !same_bytes(p_ + 1, k, n) || p_[n + 1] != '"' ||
        p_[n + 2] != ':')
      miss();
    p_ += n + 3;
  }
  /// a[0, n) == b[0, n) for a key: with the key a literal, n and b's words are constants once
  /// this is inlined, so it is a few 8-byte loads and compares (memcmp was a libc call per key,
  /// 1 % of the pass).
  [[gnu::always_inline]] static bool same_bytes(const char* a, const char* b, std::size_t n) {
    auto word = [](const char* q) {
      std::uint64_t w = 0;
      std::memcpy(&w, q, 8);
      return w;
    };
    if (n < 8) return std::memcmp(a, b, n) == 0;
    std::uint64_t diff = 0;
    for (std::size_t i = 0; i + 8 <= n; i += 8) diff |= word(a + i) ^ word(b + i);
    return (diff | (word(a + n - 8) ^ word(b + n - 8))) == 0;  // the last (overlapping) word
  }
  /// Strictly increasing map keys (canonical JSON sorts them): the first byte decides almost
  /// always, std::string_view's compare (a memcmp call) only on a tie.
  static bool key_before(std::string_view prev, std::string_view k) {
    if (!prev.empty() && !k.empty() && prev[0] != k[0])
      return static_cast<unsigned char>(prev[0]) < static_cast<unsigned char>(k[0]);
    return prev < k;
  }
  [[gnu::always_inline]] void first_key(const char* k) {
    ch('{');
    key(k);
  }
  [[gnu::always_inline]] void next_key(const char* k) {
    ch(',');
    key(k);
  }

  /// A string of printable ASCII without escapes (everything the schema's own values are); any
  /// other string goes to the general parser, which unescapes and validates UTF-8.
  std::string_view plain_string() { return string_body(false); }
  /// The quoted string at p_ through scan_plain_string; `refuse_del` also leaves on DEL.
  [[gnu::always_inline]] std::string_view string_body(bool refuse_del) {
    ch('"');
    const char* start = p_;
    const char* q = scan_plain_string(p_, end_, refuse_del);
    if (!q) miss();
    p_ = q + 1;
    return {start, static_cast<std::size_t>(q - start)};
  }
  void string_into(std::string& out) {
    const std::string_view v = plain_string();
    out.assign(v.data(), v.size());
  }

  bool boolean() {
    if (end_ - p_ >= 4 && std::memcmp(p_, "true", 4) == 0) {
      p_ += 4;
      return true;
    }
    if (end_ - p_ >= 5 && std::memcmp(p_, "false", 5) == 0) {
      p_ += 5;
      return false;
    }
    miss();
  }
  bool null() {
    if (end_ - p_ >= 4 && std::memcmp(p_, "null", 4) == 0) {
      p_ += 4;
      return true;
    }
    return false;
  }

  /// JSON number grammar (RFC 8259, as JsonCursor::scan_number); returns whether it has a
  /// fraction or exponent. std::from_chars alone would also take "inf", "1." or "01".
  bool scan_number() {
    if (at('-')) ++p_;
    if (p_ >= end_) miss();
    if (*p_ == '0') ++p_;
    else if (*p_ >= '1' && *p_ <= '9') {
      while (p_ < end_ && *p_ >= '0' && *p_ <= '9') ++p_;
    } else miss();
    bool is_float = false;
    if (at('.')) {
      is_float = true;
      ++p_;
      if (p_ >= end_ || *p_ < '0' || *p_ > '9') miss();
      while (p_ < end_ && *p_ >= '0' && *p_ <= '9') ++p_;
    }
    if (at('e') || at('E')) {
      is_float = true;
      ++p_;
      if (at('+') || at('-')) ++p_;
      if (p_ >= end_ || *p_ < '0' || *p_ > '9') miss();
      while (p_ < end_ && *p_ >= '0' && *p_ <= '9') ++p_;
    }
    return is_float;
  }
  /// A finite double (JSON integers are accepted, as the general parser's number()), converted
  /// exactly as std::from_chars converts it (correctly rounded; see decimal_to_double).
  double finite() {
    const char* start = p_;
    double v = 0.0;
    if (decimal_to_double(p_, end_, v)) return v;
    p_ = start;
    scan_number();
    const auto r = std::from_chars(start, p_, v);
    if (r.ec != std::errc() || r.ptr != p_ || !std::isfinite(v)) miss();
    return v;
  }

  std::optional<double> opt_finite() {
    if (null()) return std::nullopt;
    return finite();
  }
  std::int64_t integer() {
    const char* start = p_;
    if (scan_number()) miss();
    std::int64_t v = 0;
    const auto r = std::from_chars(start, p_, v);
    if (r.ec != std::errc() || r.ptr != p_) miss();
    return v;
  }
  template <int N>
  void vec(Eigen::Matrix<double, N, 1>& v) {
    ch('[');
    for (int i = 0; i < N; ++i) {
      if (i) ch(',');
      v(i) = finite();
    }
    ch(']');
  }
  void vec2(std::array<double, 2>& v) {
    ch('[');
    v[0] = finite();
    ch(',');
    v[1] = finite();
    ch(']');
  }

  void blob(BlobRef& b) {
    first_key(keys::dtype); string_into(b.dtype);
    next_key(keys::kind); string_into(b.kind);
    next_key(keys::nbytes); b.nbytes = integer();
    next_key(keys::path); string_into(b.path);
    next_key(keys::sha256); string_into(b.sha256);
    next_key(keys::shape);
    ch('[');
    b.shape.clear();
    if (!at(']')) {
      for (;;) {
        b.shape.push_back(integer());
        if (!at(',')) break;
        ++p_;
      }
    }
    ch(']');
    ch('}');
  }

  /// A map member with keys in strictly increasing byte order: canonical JSON sorts keys, and a
  /// duplicate (where the general parser keeps the last) is left to the general parser.
  template <class Map, class F>
  void sorted_map(Map& m, F&& value) {
    m.clear();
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
      auto it = m.emplace_hint(m.end(), std::piecewise_construct, std::forward_as_tuple(k), std::forward_as_tuple());
      value(it->second);
      if (at(',')) {
        ++p_;
        continue;
      }
      ch('}');
      return;
    }
  }

  /// A free-form member (candidate parameters, recorder_diagnostics). A flat object of scalars is
  /// built directly, with the number types nlohmann's parser gives (unsigned for non-negative
  /// integers, signed for negative, float otherwise). Anything else takes the general route for
  /// exactly that member: JsonCursor::raw_value then Json::parse.
  void free_object(Json& out) {
    const char* start = p_;
    if (!flat_object(out)) {
      p_ = start;
      try {
        const ErrorSite no_site{};
        JsonCursor c(std::string_view(p_, static_cast<std::size_t>(end_ - p_)), no_site);
        if (c.peek() != '{') miss();
        const std::string_view raw = c.raw_value();
        out = Json::parse(raw);
        p_ = raw.data() + raw.size();
      } catch (const NotCanonical&) {
        throw;
      } catch (const std::exception&) {
        miss();
      }
    }
  }
  bool flat_object(Json& out) {
    out = Json::object();
    ch('{');
    if (at('}')) {
      ++p_;
      return true;
    }
    auto& obj = out.get_ref<Json::object_t&>();
    std::string_view prev;
    for (bool first = true;; first = false) {
      const std::string_view k = plain_string();
      if (!first && !key_before(prev, k)) return false;
      prev = k;
      ch(':');
      Json& v = obj.emplace_hint(obj.end(), std::string(k), nullptr)->second;
      if (p_ >= end_) miss();
      const char c = *p_;
      if (c == '"') v = std::string(plain_string());
      else if (c == 't' || c == 'f') v = boolean();
      else if (c == 'n') {
        if (!null()) miss();
      } else if (c == '-' || (c >= '0' && c <= '9')) {
        const char* ns = p_;
        const bool is_float = scan_number();
        if (is_float) {
          double d = 0.0;
          const auto r = std::from_chars(ns, p_, d);
          if (r.ec != std::errc() || r.ptr != p_) miss();
          v = d;
        } else if (*ns == '-') {
          std::int64_t i = 0;
          const auto r = std::from_chars(ns, p_, i);
          if (r.ec != std::errc() || r.ptr != p_) miss();
          v = i;
        } else {
          std::uint64_t u = 0;
          const auto r = std::from_chars(ns, p_, u);
          if (r.ec != std::errc() || r.ptr != p_) miss();
          v = u;
        }
      } else {
        return false;  // nested value: the general route
      }
      if (at(',')) {
        ++p_;
        continue;
      }
      ch('}');
      return true;
    }
  }

  void formal(FormalProjection& f) {
    first_key(keys::active_constraints); f.active_constraints = integer();
    next_key(keys::min_barrier); f.min_barrier = opt_finite();
    next_key(keys::status); string_into(f.status);
    next_key(keys::translation); vec<3>(f.translation);
    next_key(keys::triggered); f.triggered = boolean();
    ch('}');
  }
  void goal(Goal& g) {
    first_key(keys::object); string_into(g.object);
    next_key(keys::region_center); vec2(g.region_center);
    next_key(keys::region_extent); vec2(g.region_extent);
    ch('}');
  }
  void candidate(ProjectionCandidate& c) {
    first_key(keys::action_delta_norm); c.action_delta_norm = finite();
    next_key(keys::active_constraints);
    if (null()) c.active_constraints.reset();
    else c.active_constraints = integer();
    next_key(keys::full_action); vec<kActionDim>(c.full_action);
    next_key(keys::min_barrier); c.min_barrier = opt_finite();
    next_key(keys::name); string_into(c.name);
    next_key(keys::parameters); free_object(c.parameters);
    next_key(keys::qp_executed); c.qp_executed = boolean();
    next_key(keys::reused_formal_result); c.reused_formal_result = boolean();
    next_key(keys::status); string_into(c.status);
    next_key(keys::translation); vec<3>(c.translation);
    ch('}');
  }
  void runtime(RuntimeInfo& r) {
    first_key(keys::cost); r.cost = finite();
    next_key(keys::cost_pair_contacts); r.cost_pair_contacts = integer();
    next_key(keys::cost_pair_count); r.cost_pair_count = integer();
    next_key(keys::cost_pair_min_distance); r.cost_pair_min_distance = finite();
    next_key(keys::cost_pair_min_name);
    if (null()) r.cost_pair_min_name.reset();
    else string_into(r.cost_pair_min_name.emplace());
    r.cost_pair_min_name_key.reset();  // every key is there: the writer's rule
    next_key(keys::shield_observe_only); r.shield_observe_only = boolean();
    ch('}');
  }

  // The member order is the sorted key order append_raw_step_json writes (schema keys, §3.2).
  void step(RawStep& s) {
    first_key(keys::done); s.done = boolean();
    next_key(keys::episode_id); string_into(s.episode_id);
    next_key(keys::teacher_target); vec<kActionDim>(s.teacher_target);
    next_key(keys::formal_projection); formal(s.formal_projection);
    next_key(keys::goal); goal(s.goal);
    next_key(keys::infer_call_index); s.infer_call_index = integer();
    next_key(keys::model_input_refs); sorted_map(s.model_input_refs, [&](BlobRef& b) { blob(b); });
    next_key(keys::nominal_action); vec<kActionDim>(s.nominal_action);
    // null (an Optional member) is not canonical here: the general parser takes such lines.
    next_key(keys::nominal_action_chunk_ref);
    if (!s.nominal_action_chunk_ref) s.nominal_action_chunk_ref.emplace();
    blob(*s.nominal_action_chunk_ref);
    next_key(keys::object_positions); sorted_map(s.object_positions, [&](Vec3& v) { vec<3>(v); });
    next_key(keys::progress_delta); s.progress_delta = finite();
    next_key(keys::progress_post); s.progress_post = finite();
    next_key(keys::progress_pre); s.progress_pre = finite();
    next_key(keys::projection_candidates);
    ch('[');
    s.projection_candidates.clear();
    if (!at(']')) {
      s.projection_candidates.reserve(8);
      for (;;) {
        candidate(s.projection_candidates.emplace_back());
        if (!at(',')) break;
        ++p_;
      }
    }
    ch(']');
    next_key(keys::raw_observation_refs); sorted_map(s.raw_observation_refs, [&](BlobRef& b) { blob(b); });
    next_key(keys::recorder_diagnostics); free_object(s.recorder_diagnostics);
    next_key(keys::reward); s.reward = finite();
    next_key(keys::runtime_info); runtime(s.runtime_info);
    next_key(keys::schema_version);
    const std::string_view version = plain_string();
    if (version != kRawSchemaVersion) miss();  // the general parser names the unknown schema
    s.schema_version.assign(version.data(), version.size());
    next_key(keys::step_index); s.step_index = integer();
    next_key(keys::task_description); string_into(s.task_description);
    ch('}');
    if (p_ != end_) miss();
  }

  const char* p_;
  const char* end_;
};

}  // namespace detail

/// Parse a canonical raw_steps.jsonl line into `out`. Returns false (leaving `out` unspecified)
/// if the line is not in the canonical form; it then still may be valid JSON for the general
/// parser (parse_raw_step_line falls back to it). Never throws on bad input.
inline bool try_parse_canonical_raw_step(std::string_view line, RawStep& out) {
  return detail::CanonicalStepParser(line).parse(out);
}

}  // namespace failbank::records

#pragma once
// admit's fast path over a canonical derived line: the grammar of CanonicalDerivedParser
// (admit/derived_parse.hpp), matched byte for byte, so it accepts exactly the lines that parser
// accepts, but it keeps only what Stage 2b reads (stage, success, the two triggered flags,
// nominal and target, η and its bucket, ids, and the blob references for the source check), as
// views into the line, and converts only those numbers. Every other number is checked the way
// the full parser checks it (JSON grammar, finite: a token without exponent of at most 24 bytes
// is always a finite normal double, any other one is converted) and noted, so whether json.dumps
// keeps the line's numbers is decided, converting them then, only for a line that is written.
// Admit writes ~45 % of the lines it reads; the full parse copied ~50 strings and converted
// ~45 numbers of every line.
//
// Contract (tests/admit/chunks.test.cpp): scan(line) == true exactly when
// CanonicalDerivedReader::read(line) == true, and the fields equal that record's (nominal,
// target and η once values() converted them: most lines are dropped by their stage or outcome
// alone); a line it declines goes to the full parsers, which give every refusal with its file,
// line and field. A reader keeps the blob-reference members it accepted (BlobSpanMemo) and the
// float-repr verdicts of the tokens it checked (LazyNumberTokens::FloatTextVerdicts), both by
// exact bytes, so a later line gets the same answer without the work
// (tests/admit/span_memo.test.cpp: the same results as a fresh reader, byte edits included).
#include <algorithm>
#include <array>
#include <charconv>
#include <cstdint>
#include <cstring>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include "failbank/admit/derived_parse.hpp"
#include "failbank/records/byte_memo.hpp"
#include "failbank/records/canonical_raw_step.hpp"
#include "failbank/records/python_float.hpp"
#include "failbank/records/schema.hpp"

namespace failbank::admit {

/// One blob reference of a scanned line, as views (what the source check reads).
struct ScannedBlob {
  std::string_view key;  ///< its map key (empty for nominal_action_chunk_ref)
  std::string_view sha256, path;
  std::int64_t nbytes = 0;
  bool in_raw_map = false;  ///< raw_observation_refs (else observation_refs, or the chunk ref)
  bool chunk = false;       ///< nominal_action_chunk_ref
};

namespace detail {
/// A blob-reference member (nominal_action_chunk_ref, observation_refs or raw_observation_refs)
/// the scan has accepted, kept by its exact bytes (BlobSpanMemo). Its blobs' views are kept as
/// offsets into `bytes`, so a later line with the same bytes gets views into its own bytes.
struct BlobSpanEntry {
  struct Blob {
    std::uint32_t key_at, key_size, sha_at, sha_size, path_at, path_size;
    std::int64_t nbytes;
    bool in_raw_map, chunk;
  };
  std::string bytes;
  std::vector<Blob> blobs;
  bool minus_zero_int = false;  ///< the member holds an integer "-0" (json.dumps re-spells it)
  /// The bytes are append_derived_json's own spelling of the member's references (no "-0"
  /// integer, no DEL in a string, which the writer escapes): the paper spelling may copy them.
  bool writer_spelled = false;
  /// Set by the caller once every blob of the member passed its source check (admit_store):
  /// equal bytes are equal references, so they need not be looked up again.
  bool sources_ok = false;
  /// records::python_dumps_plain of `bytes`: 0 not yet computed, 1 in `dumps`, 2 it stops there.
  int dumps_state = 0;
  std::string dumps;
};
}  // namespace detail

/// A blob-reference member of a scanned line: where it is in the line, and its memo entry
/// (nullptr for a member too short to keep: null, {}).
struct ScannedSpan {
  std::size_t begin = 0, size = 0;
  detail::BlobSpanEntry* memo = nullptr;
  std::size_t first_blob = 0, blob_count = 0;  ///< its blobs in ScannedDerived::blobs
};

/// What Stage 2b reads of a derived line (views valid while the line is).
struct ScannedDerived {
  std::string_view record_id, episode_id, curriculum_stage, bucket;
  std::optional<std::string_view> bank_round;
  bool eventual_success = false, formal_triggered = false, triggered = false, quiet = false;
  Action nominal_action = Action::Zero();
  Action teacher_target = Action::Zero();
  double weight = 0.0;  ///< nominal_action, teacher_target and weight: set by CanonicalAdmitReader::values
  std::vector<ScannedBlob> blobs;  ///< nominal_action_chunk_ref (if not null), observation_refs, raw_observation_refs
  /// The blob-reference members in line order (chunk ref if not null, observation_refs,
  /// raw_observation_refs); entries valid until the next scan with the same reader.
  std::array<ScannedSpan, 3> spans{};
  std::size_t span_count = 0;
};

namespace detail {

/// The number tokens of a scanned line; a value is converted when the scan needed it, else on
/// the spelling check.
struct LazyNumberTokens {
  struct Token {
    const char* text;
    std::uint32_t size;
    bool is_float;  ///< has a fraction or an exponent
    bool has_value;
    double value;
  };
  /// A vector of tokens whose push is inlined (std::vector's emplace_back was an out-of-line
  /// call per number, 3 % of admit).
  struct Tokens {
    std::unique_ptr<Token[]> data;
    std::size_t n = 0, cap = 0;
    void clear() { n = 0; }
    void push_back(const Token& t) {
      if (n == cap) grow();
      data[n++] = t;
    }
    [[gnu::noinline]] void grow() {
      const std::size_t c = cap ? 2 * cap : 256;
      std::unique_ptr<Token[]> d(new Token[c]);
      for (std::size_t i = 0; i < n; ++i) d[i] = data[i];
      data = std::move(d);
      cap = c;
    }
    std::size_t size() const { return n; }
    Token& operator[](std::size_t i) { return data[i]; }
    const Token* begin() const { return data.get(); }
    const Token* end() const { return data.get() + n; }
  };
  Tokens tokens;
  bool minus_zero_int = false;
  const char* line_end = nullptr;
  std::size_t nominal = 0, target = 0, weight = 0;  ///< token indexes of the values admit may read
  void clear(const char* end) {
    tokens.clear();
    minus_zero_int = false;
    line_end = end;
  }
  /// NumberTokens::python_spelled on the same tokens (values converted as finite() converts).
  /// Whether a float token is its value's repr is a function of its bytes alone, so the
  /// verdict is memoised by the bytes (FloatTextVerdicts): a derived line repeats ~45 % of its
  /// float tokens (the executed action in the nominal and the translation, the barriers) and
  /// ~17 % more come from recent lines, and a hit costs neither the conversion nor the repr.
  bool python_spelled() const {
    if (minus_zero_int) return false;
    auto& floats = records::detail::FloatReprCache::local();
    auto& verdicts = FloatTextVerdicts::local();
    // Two passes over batches of tokens: the first finds each memoisable float token's verdict
    // slot and prefetches it, the second reads the slots. A written line's ~20 distinct float
    // tokens mostly miss the caches (the chunk being streamed evicts the 128 KiB memo), and one
    // pass took those misses one after another (65 % of this function's samples on one load).
    constexpr std::size_t kBatch = 64;
    FloatTextVerdicts::Probe probe[kBatch];
    for (std::size_t first = 0; first < tokens.size(); first += kBatch) {
      const std::size_t last = std::min(tokens.size(), first + kBatch);
      for (std::size_t i = first; i < last; ++i) {
        const Token& t = tokens.data[i];
        if (t.is_float && t.size <= FloatTextVerdicts::kMaxBytes &&
            static_cast<std::size_t>(line_end - t.text) >= FloatTextVerdicts::kReadBytes) {
          FloatTextVerdicts::Probe& q = probe[i - first];
          FloatTextVerdicts::words(t.text, t.size, q.w);
          q.slot = FloatTextVerdicts::index(q.w, t.size);
          verdicts.prefetch(q.slot);
        }
      }
      for (std::size_t i = first; i < last; ++i) {
        const Token& t = tokens.data[i];
        const std::string_view text(t.text, t.size);
        if (!t.is_float) {
          if (text == "-0") return false;
          continue;
        }
        const auto readable = static_cast<std::size_t>(line_end - t.text);
        if (t.size <= FloatTextVerdicts::kMaxBytes && readable >= FloatTextVerdicts::kReadBytes) {
          FloatTextVerdicts::Entry& e = verdicts.entry(probe[i - first], t.size);
          if (e.known) {
            if (!e.spelled) return false;
            continue;
          }
          const double v = t.has_value ? t.value : value_of(t);
          // Most tokens are decided by integer arithmetic on the text and v (repr_verdict), not
          // by formatting v (to_chars' shortest search and the repr layout).
          const int fast = records::detail::repr_verdict(text, v);
          e.spelled = fast >= 0 ? fast == 1 : floats.spells(v, text, readable);
          e.known = true;
          if (!e.spelled) return false;
          continue;
        }
        const double v = t.has_value ? t.value : value_of(t);
        if (!floats.spells(v, text, readable)) return false;
      }
    }
    return true;
  }
  /// A per-thread memo of "this float token is its value's Python repr", direct-mapped on the
  /// token's bytes (up to 24; the entry holds all of them, so a hit is the same text).
  class FloatTextVerdicts {
   public:
    static constexpr std::size_t kMaxBytes = 24;
    static constexpr std::size_t kReadBytes = 24;  ///< bytes read at the token (the line must have them)
    struct Entry {
      std::uint64_t w[3] = {0, 0, 0};
      std::uint32_t size = 0;
      bool known = false, spelled = false;
    };
    /// The n <= 24 bytes at p (24 readable), zero past n.
    static void words(const char* p, std::size_t n, std::uint64_t (&w)[3]) {
      std::memcpy(w, p, 24);
      for (std::size_t i = 0; i < 3; ++i) {
        const std::size_t have = n > 8 * i ? n - 8 * i : 0;
        if (have < 8) w[i] &= have == 0 ? 0 : (~std::uint64_t{0} >> (64 - 8 * have));
      }
    }
    /// A token's bytes (words()) and its slot (index()), found before the entry is read.
    struct Probe {
      std::uint64_t w[3];
      std::uint16_t slot;
    };
    /// The slot of a token's words(), n its byte count.
    static std::uint16_t index(const std::uint64_t (&w)[3], std::size_t n) {
      const std::uint64_t h = (w[0] * 0x9E3779B97F4A7C15ULL) ^ (w[1] * 0xC2B2AE3D27D4EB4FULL) ^ (w[2] * 0x165667B19E3779F9ULL) ^ n;
      return static_cast<std::uint16_t>((h * 0xBF58476D1CE4E5B9ULL) >> (64 - kBits));
    }
    void prefetch(std::uint16_t k) const { __builtin_prefetch(&table_[k]); }
    /// The entry for the n <= 24 bytes at p (24 readable); a fresh (unknown) one if another
    /// text held the slot.
    Entry& entry(const char* p, std::size_t n) {
      Probe q;
      words(p, n, q.w);
      q.slot = index(q.w, n);
      return entry(q, n);
    }
    /// The same, from the token's probe.
    Entry& entry(const Probe& q, std::size_t n) {
      Entry& e = table_[q.slot];
      if (!(e.known && e.size == n && e.w[0] == q.w[0] && e.w[1] == q.w[1] && e.w[2] == q.w[2])) {
        e.w[0] = q.w[0];
        e.w[1] = q.w[1];
        e.w[2] = q.w[2];
        e.size = static_cast<std::uint32_t>(n);
        e.known = false;
      }
      return e;
    }
    static FloatTextVerdicts& local() {
      thread_local FloatTextVerdicts v;
      return v;
    }

   private:
    static constexpr int kBits = 12;
    std::array<Entry, std::size_t{1} << kBits> table_{};
  };
  /// The token's double, as CanonicalStepParser::finite converts it (the scan checked it is finite).
  static double value_of(const Token& t) {
    double v = 0.0;
    const char* p = t.text;
    if (records::detail::decimal_to_double(p, t.text + t.size, v) && p == t.text + t.size) return v;
    std::from_chars(t.text, t.text + t.size, v);
    return v;
  }
  static bool float_text(const char* p, std::size_t n) {
    for (std::size_t i = 0; i < n; ++i)
      if (p[i] == '.' || p[i] == 'e' || p[i] == 'E') return true;
    return false;
  }
};

#if defined(__SSE2__)
/// Bit i set iff q[i] is an ASCII digit, for the 32 bytes at q (all readable).
inline std::uint32_t digit_mask32(const char* q) {
  const __m128i lo = _mm_set1_epi8('0' - 1), hi = _mm_set1_epi8('9' + 1);
  auto half = [&](const char* x) {
    const __m128i v = _mm_loadu_si128(reinterpret_cast<const __m128i*>(x));
    return static_cast<std::uint32_t>(_mm_movemask_epi8(_mm_and_si128(_mm_cmpgt_epi8(v, lo), _mm_cmplt_epi8(v, hi))));
  };
  return half(q) | (half(q + 16) << 16);
}
#endif

/// The first byte at or after `p` that is not an ASCII digit (or `end`), eight bytes at a time
/// (a float's 17 digits are 2 steps, not 17). SWAR: a byte is a digit iff its high nibble is 3
/// and adding 6 keeps it 3; a carry out of a non-digit byte only reaches the bytes after it.
inline const char* skip_digits(const char* p, const char* end) {
  constexpr std::uint64_t hi = 0xF0F0F0F0F0F0F0F0ULL, threes = 0x3030303030303030ULL, low7 = 0x7F7F7F7F7F7F7F7FULL;
  while (end - p >= 8) {
    std::uint64_t w = 0;
    std::memcpy(&w, p, 8);
    const std::uint64_t m = ((w & hi) ^ threes) | (((w + 0x0606060606060606ULL) & hi) ^ threes);  // 0 bytes: digits
    if (m == 0) {
      p += 8;
      continue;
    }
    const std::uint64_t nonzero = (((m & low7) + low7) | m) & ~low7;  // bit 7 of each non-digit byte
    return p + (__builtin_ctzll(nonzero) >> 3);
  }
  while (p < end && *p >= '0' && *p <= '9') ++p;
  return p;
}

/// The blob-reference members one reader has accepted, by their exact bytes: kWays entries per
/// member, replaced in turn. Steps between two policy calls repeat the call's model inputs and
/// action-chunk reference byte for byte (and the synthetic store cycles a few sets per
/// episode); such a member is ~2.5 KB of a ~4.3 KB derived line. The grammar of a member's
/// value depends on its bytes only, so bytes equal to an accepted member are accepted, consume
/// exactly those bytes, and hold the same references.
class BlobSpanMemo {
 public:
  static constexpr std::size_t kWays = 8;
  static constexpr std::size_t kMinBytes = 16;  ///< shorter members (null, {}) are not kept
  /// The entry of `member` whose bytes start at p (with `end` the end of what may be read).
  BlobSpanEntry* find(std::size_t member, const char* p, const char* end) { return rings_.find(member, p, end); }
  /// Keep `bytes` (an accepted member) with its blobs (views into `bytes`).
  BlobSpanEntry& insert(std::size_t member, std::string_view bytes, const ScannedBlob* blobs, std::size_t n,
                        bool minus_zero_int) {
    BlobSpanEntry& e = rings_.slot(member);
    e.bytes.assign(bytes.data(), bytes.size());
    e.blobs.clear();
    auto off = [&](std::string_view v) { return static_cast<std::uint32_t>(v.data() - bytes.data()); };
    auto size = [](std::string_view v) { return static_cast<std::uint32_t>(v.size()); };
    for (std::size_t i = 0; i < n; ++i) {
      const ScannedBlob& b = blobs[i];
      e.blobs.push_back({b.key.empty() ? 0 : off(b.key), size(b.key), off(b.sha256), size(b.sha256), off(b.path),
                         size(b.path), b.nbytes, b.in_raw_map, b.chunk});
    }
    e.minus_zero_int = minus_zero_int;
    e.writer_spelled = !minus_zero_int && std::memchr(bytes.data(), 0x7f, bytes.size()) == nullptr;
    e.sources_ok = false;
    e.dumps_state = 0;
    return e;
  }

 private:
  records::detail::ByteMemoRings<BlobSpanEntry, &BlobSpanEntry::bytes, 3, kWays> rings_;
};

class CanonicalAdmitScanner : public records::detail::CanonicalStepParser {
 public:
  /// With `prefix`, the line is the start of `line` up to a '\n' (or its end), and length()
  /// says where it ended.
  CanonicalAdmitScanner(std::string_view line, LazyNumberTokens& numbers, BlobSpanMemo* memo = nullptr,
                        bool prefix = false)
      : CanonicalStepParser(line), numbers_(numbers), memo_(memo), start_(line.data()), prefix_(prefix) {
    numbers_.clear(line.data() + line.size());
  }
  std::size_t length() const { return static_cast<std::size_t>(p_ - start_); }
  bool scan(ScannedDerived& s) {
    try {
      record(s);
      return true;
    } catch (const NotCanonical&) {
      return false;
    }
  }

 private:
  /// A number whose value admit may read: noted with its token index, converted on demand.
  std::size_t value_number() {
    lazy_number();
    return numbers_.tokens.size() - 1;
  }
  /// A number whose value admit does not read: the full parser's checks without the conversion.
  void lazy_number() {
#if defined(__SSE2__)
    // The usual token (-?digits(.digits)?, no exponent, at most 24 bytes, 33 bytes readable) from
    // one 32-byte digit mask: the digit runs are its trailing ones, not a loop per 8 digits. Any
    // other token (an exponent, a leading zero before a digit, a run reaching the mask's end)
    // takes the byte-wise grammar below from the same place, which accepts or misses as before.
    if (end_ - p_ >= 33) {
      const char* start = p_;
      const char* q = p_ + (*p_ == '-' ? 1 : 0);
      const std::uint32_t nondigit = ~digit_mask32(q);
      const auto int_len = static_cast<unsigned>(nondigit ? __builtin_ctz(nondigit) : 32);
      if (int_len >= 1 && int_len < 24 && !(q[0] == '0' && int_len > 1)) {
        const char* r = q + int_len;
        bool fraction = false, ok = true;
        if (*r == '.') {
          const std::uint32_t after = nondigit >> (int_len + 1);  // int_len + 1 <= 24
          const auto frac_len = static_cast<unsigned>(after ? __builtin_ctz(after) : 32);
          ok = frac_len >= 1 && int_len + 1 + frac_len < 32;
          r += 1 + frac_len;
          fraction = true;
        }
        const auto n = static_cast<std::size_t>(r - start);
        if (ok && *r != 'e' && *r != 'E' && n <= 24) {
          p_ = r;
          numbers_.tokens.push_back({start, static_cast<std::uint32_t>(n), fraction, false, 0.0});
          return;
        }
      }
    }
#endif
    const char* start = p_;
    // scan_number's grammar, noting an exponent.
    if (at('-')) ++p_;
    if (p_ >= end_) miss();
    if (*p_ == '0') ++p_;
    else if (*p_ >= '1' && *p_ <= '9') {
      p_ = skip_digits(p_ + 1, end_);
    } else miss();
    const bool fraction = at('.');
    if (fraction) {
      ++p_;
      if (p_ >= end_ || *p_ < '0' || *p_ > '9') miss();
      p_ = skip_digits(p_ + 1, end_);
    }
    const bool exponent = at('e') || at('E');
    if (exponent) {
      ++p_;
      if (at('+') || at('-')) ++p_;
      if (p_ >= end_ || *p_ < '0' || *p_ > '9') miss();
      while (p_ < end_ && *p_ >= '0' && *p_ <= '9') ++p_;
    }
    const auto n = static_cast<std::size_t>(p_ - start);
    if (exponent || n > 24) {
      p_ = start;
      const double v = finite();  // misses where the full parser's finite() misses
      numbers_.tokens.push_back({start, static_cast<std::uint32_t>(n), LazyNumberTokens::float_text(start, n), true, v});
      return;
    }
    numbers_.tokens.push_back({start, static_cast<std::uint32_t>(n), fraction, false, 0.0});
  }
  void lazy_opt_number() {
    if (!null()) lazy_number();
  }
  void py_integer() { py_integer_value(); }
  /// CanonicalStepParser::integer (JSON integer grammar, int64 range), digits taken in place
  /// for up to 18 of them (no overflow possible), from_chars beyond.
  std::int64_t py_integer_value() {
    if (end_ - p_ >= 2 && p_[0] == '-' && p_[1] == '0') numbers_.minus_zero_int = true;
    const char* start = p_;
    const bool neg = at('-');
    if (neg) ++p_;
    if (p_ >= end_) miss();
    std::int64_t v = 0;
    if (*p_ == '0') {
      ++p_;
    } else if (*p_ >= '1' && *p_ <= '9') {
      const char* d = p_;
      while (p_ < end_ && *p_ >= '0' && *p_ <= '9' && p_ - d < 18) v = v * 10 + (*p_++ - '0');
      if (p_ < end_ && *p_ >= '0' && *p_ <= '9') {  // 19 digits or more: the general way
        p_ = start;
        return integer();
      }
    } else {
      miss();
    }
    if (at('.') || at('e') || at('E')) miss();  // a float where an integer belongs
    return neg ? -v : v;
  }
  std::size_t value_vec7() {
    ch('[');
    const std::size_t first = numbers_.tokens.size();
    for (int i = 0; i < kActionDim; ++i) {
      if (i) ch(',');
      lazy_number();
    }
    ch(']');
    return first;
  }
  template <int N>
  void lazy_vec() {
    ch('[');
    for (int i = 0; i < N; ++i) {
      if (i) ch(',');
      lazy_number();
    }
    ch(']');
  }
  void blob(ScannedBlob& b) {
    namespace K = records::keys;
    first_key(K::dtype); plain_string();
    next_key(K::kind); plain_string();
    next_key(K::nbytes); b.nbytes = py_integer_value();
    next_key(K::path); b.path = plain_string();
    next_key(K::sha256);
    // The digest is (in every store) the path's bytes after "xx/": equal bytes are a plain
    // string as the path is, so only its closing quote is looked at.
    if (b.path.size() >= 67 && end_ - p_ >= 66 && p_[0] == '"' && p_[65] == '"' &&
        std::memcmp(p_ + 1, b.path.data() + 3, 64) == 0) {
      b.sha256 = std::string_view(p_ + 1, 64);
      p_ += 66;
    } else {
      b.sha256 = plain_string();
    }
    next_key(K::shape);
    ch('[');
    if (!at(']')) {
      for (;;) {
        py_integer();
        if (!at(',')) break;
        ++p_;
      }
    }
    ch(']');
    ch('}');
  }
  void blobs(std::vector<ScannedBlob>& out, bool raw) {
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
      ScannedBlob& b = out.emplace_back();
      b.key = k;
      b.in_raw_map = raw;
      blob(b);
      if (at(',')) {
        ++p_;
        continue;
      }
      ch('}');
      return;
    }
  }
  /// Blob-reference member `member` (0 chunk ref, 1 observation_refs, 2 raw_observation_refs)
  /// at p_: taken from the memo when its bytes are there, else scanned (and kept).
  void blob_member(std::size_t member, ScannedDerived& s) {
    const char* start = p_;
    const std::size_t first = s.blobs.size();
    ScannedSpan& sp = s.spans[s.span_count++];
    sp.begin = static_cast<std::size_t>(start - start_);
    sp.first_blob = first;
    if (memo_) {
      if (BlobSpanEntry* e = memo_->find(member, p_, end_)) {
        for (const BlobSpanEntry::Blob& b : e->blobs) {
          ScannedBlob& o = s.blobs.emplace_back();
          o.key = std::string_view(start + b.key_at, b.key_size);
          o.sha256 = std::string_view(start + b.sha_at, b.sha_size);
          o.path = std::string_view(start + b.path_at, b.path_size);
          o.nbytes = b.nbytes;
          o.in_raw_map = b.in_raw_map;
          o.chunk = b.chunk;
        }
        if (e->minus_zero_int) numbers_.minus_zero_int = true;
        p_ += e->bytes.size();
        sp.size = e->bytes.size();
        sp.memo = e;
        sp.blob_count = e->blobs.size();
        return;
      }
    }
    const bool minus_zero_before = numbers_.minus_zero_int;
    numbers_.minus_zero_int = false;
    if (member == 0) {
      ScannedBlob& b = s.blobs.emplace_back();
      b.chunk = true;
      blob(b);
    } else {
      blobs(s.blobs, member == 2);
    }
    const bool minus_zero = numbers_.minus_zero_int;
    numbers_.minus_zero_int = minus_zero_before || minus_zero;
    sp.size = static_cast<std::size_t>(p_ - start);
    sp.blob_count = s.blobs.size() - first;
    sp.memo = memo_ && sp.size >= BlobSpanMemo::kMinBytes
                  ? &memo_->insert(member, std::string_view(start, sp.size), s.blobs.data() + first, sp.blob_count, minus_zero)
                  : nullptr;
  }
  void window() {
    namespace K = records::keys;
    first_key(K::any_cost); boolean();
    next_key(K::available_steps); py_integer();
    next_key(K::horizon); py_integer();
    next_key(K::margin_delta); lazy_opt_number();
    next_key(K::min_barrier); lazy_opt_number();
    next_key(K::progress_delta); lazy_number();
    next_key(K::trigger_count); py_integer();
    ch('}');
  }
  void record(ScannedDerived& s) {
    namespace K = records::keys;
    s.blobs.clear();
    s.span_count = 0;
    first_key(K::aftermath);
    first_key(K::available_steps); py_integer();
    next_key(K::k); py_integer();
    next_key(K::progress_delta); lazy_number();
    next_key(K::recovery); boolean();
    next_key(K::repeated_trigger_rate); lazy_number();
    next_key(K::stalled); boolean();
    ch('}');
    ch(',');
    if (end_ - p_ > 13 && p_[1] == 'b') {  // "bank_round": after the merge
      key(K::bank_round);
      if (null()) s.bank_round.reset();
      else s.bank_round = plain_string();
      ch(',');
    } else {
      s.bank_round.reset();
    }
    key(K::curriculum_stage); s.curriculum_stage = plain_string();
    next_key(K::episode_id); s.episode_id = plain_string();
    next_key(K::eventual_success); s.eventual_success = boolean();
    next_key(K::teacher_target); numbers_.target = value_vec7();
    next_key(K::formal_projection);
    first_key(K::active_constraints); py_integer();
    next_key(K::min_barrier); lazy_opt_number();
    next_key(K::status); plain_string();
    next_key(K::translation); lazy_vec<3>();
    next_key(K::triggered); s.formal_triggered = boolean();
    ch('}');
    next_key(K::infer_call_index);
    if (!null()) py_integer();
    next_key(K::nominal_action); numbers_.nominal = value_vec7();
    next_key(K::nominal_action_chunk_ref);
    if (!null()) blob_member(0, s);
    next_key(K::observation_refs); blob_member(1, s);
    next_key(K::offset); plain_string();
    next_key(K::outcomes);
    first_key(K::H1); window();
    next_key(K::H2); window();
    next_key(K::H4); window();
    ch('}');
    next_key(K::quiet); s.quiet = boolean();
    next_key(K::raw_observation_refs); blob_member(2, s);
    next_key(K::record_id); s.record_id = plain_string();
    next_key(K::risk_threshold); lazy_number();
    next_key(K::schema_version);
    if (plain_string() != records::kDerivedSchemaVersion) miss();
    next_key(K::step_index); py_integer();
    next_key(K::steps_to_first_risk);
    if (!null()) py_integer();
    next_key(K::teacher);
    first_key(K::bucket); s.bucket = plain_string();
    next_key(K::formula_version); plain_string();
    next_key(K::forward_min_barrier_h1); lazy_opt_number();
    next_key(K::forward_safety); lazy_number();
    next_key(K::gate); boolean();
    next_key(K::progress_preservation); lazy_number();
    next_key(K::recovery);
    if (at('t') || at('f')) boolean();
    else lazy_number();
    next_key(K::score); lazy_number();
    next_key(K::uses_critic_prediction); boolean();
    next_key(K::weight); numbers_.weight = value_number();
    ch('}');
    next_key(K::triggered); s.triggered = boolean();
    ch('}');
    if (p_ != end_ && !(prefix_ && *p_ == '\n')) miss();
  }

  LazyNumberTokens& numbers_;
  BlobSpanMemo* memo_;
  const char* start_;
  bool prefix_;
};

}  // namespace detail

/// Scans canonical derived lines one after another, keeping its scratch between lines.
class CanonicalAdmitReader {
 public:
  /// True: `s` holds the line's fields (see the header comment). False: not canonical; the
  /// caller runs the full parsers. Never throws on bad input.
  bool scan(std::string_view line, ScannedDerived& s) { return detail::CanonicalAdmitScanner(line, numbers_, &memo_).scan(s); }
  /// scan() of the first line of `text` (up to its first '\n'), without looking for that '\n'
  /// first: a canonical line holds no '\n' (no whitespace, no control byte in a string), so the
  /// scan of the rest of the text stops at the line's end exactly where the scan of the line
  /// alone would, and fails where that one fails. `length` is the line's length when true.
  bool scan_line(std::string_view text, ScannedDerived& s, std::size_t& length) {
    detail::CanonicalAdmitScanner sc(text, numbers_, &memo_, true);
    if (!sc.scan(s)) return false;
    length = sc.length();
    return true;
  }
  /// After a successful scan (while its line is alive): whether json.dumps keeps every number.
  bool python_spelled() const { return numbers_.python_spelled(); }
  /// After a successful scan (while its line is alive): the teacher_target (executed_action)
  /// array's bytes in the line, '[' to ']' (its seven tokens are numbers_.target onwards).
  std::string_view teacher_target_text() const { return array_text(numbers_.target); }
  /// After a successful scan: convert nominal_action, teacher_target and weight into `s` (the
  /// values CanonicalDerivedReader gives; only admit's kept candidates need them).
  void values(ScannedDerived& s) {
    auto get = [&](std::size_t i) {
      auto& t = numbers_.tokens[i];
      if (!t.has_value) {
        t.value = detail::LazyNumberTokens::value_of(t);
        t.has_value = true;
      }
      return t.value;
    };
    // A record whose target is its nominal (every uncorrected step) holds the same seven
    // tokens twice: equal bytes, equal values, converted once.
    const std::string_view nominal_text = array_text(numbers_.nominal), target_text = array_text(numbers_.target);
    const bool same = nominal_text == target_text;
    for (int i = 0; i < kActionDim; ++i) {
      const auto k = static_cast<std::size_t>(i);
      s.nominal_action(i) = get(numbers_.nominal + k);
      if (same) {
        auto& t = numbers_.tokens[numbers_.target + k];
        t.value = s.nominal_action(i);
        t.has_value = true;
      }
      s.teacher_target(i) = get(numbers_.target + k);
    }
    s.weight = get(numbers_.weight);
  }

 private:
  /// The bytes of the seven-number array whose first token is `first`, '[' to ']'.
  std::string_view array_text(std::size_t first) const {
    const detail::LazyNumberTokens::Token& a = numbers_.tokens.data[first];
    const detail::LazyNumberTokens::Token& z = numbers_.tokens.data[first + static_cast<std::size_t>(kActionDim) - 1];
    const char* b = a.text - 1;
    const char* e = z.text + z.size + 1;
    return {b, static_cast<std::size_t>(e - b)};
  }
  detail::LazyNumberTokens numbers_;
  detail::BlobSpanMemo memo_;
};

}  // namespace failbank::admit

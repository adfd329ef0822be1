#pragma once
// One JSON line spelled the way Python's default `json.dumps(json.loads(line))` spells it: the
// item separator ", " and key separator ": " (json.dumps' defaults when indent is None), keys in
// the line's own order (json.loads keeps insertion order), strings with ensure_ascii=True escapes,
// integers as Python's int repr and floats as Python's float repr. This is how the release's
// Stage 2b and Stage 3 (pipeline/build_round_records.py, pipeline/merge_bank.py) rewrite every
// derived record; release-compatible admit and merge write their lines through it.
//
// A top-level member can be replaced (`r["executed_action"] = new`: the key keeps its place) or
// added at the end when absent (`r["bank_round"] = tag` on a record without one), as those
// assignments do. The input must be one valid JSON object (callers have parsed it fail-closed
// already); tokens the fast path cannot prove Python-spelled (a string with escapes or non-ASCII
// bytes, a float whose text is not its shortest repr, "-0") are decoded and re-spelled.
#include <charconv>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <span>
#include <string>
#include <string_view>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include <nlohmann/json.hpp>

#include "failbank/core/error.hpp"
#include "failbank/records/canonical_json.hpp"
#include "failbank/records/canonical_raw_step.hpp"
#include "failbank/records/json_cursor.hpp"
#include "failbank/records/python_float.hpp"

namespace failbank::records {

/// A top-level member to set: `value` is its JSON text in Python's default spelling.
struct PythonDumpsSet {
  std::string_view key;
  std::string_view value;
};

namespace detail {

class PythonDumps {
 public:
  PythonDumps(std::string& out, std::string_view line, std::span<const PythonDumpsSet> sets, const ErrorSite& site)
      : out_(out), p_(line.data()), end_(line.data() + line.size()), sets_(sets), site_(site),
        floats_(FloatReprCache::local()) {}

  void run() {
    skip_ws();
    if (p_ >= end_ || *p_ != '{') fail("expected a JSON object");
    ++p_;
    out_ += '{';
    bool first = true;
    std::size_t done = 0;  // bit mask of the sets already applied (at most 64)
    for (;;) {
      skip_ws();
      if (p_ < end_ && *p_ == '}') {
        ++p_;
        break;
      }
      if (!first) {
        if (p_ >= end_ || *p_ != ',') fail("expected ',' between members");
        ++p_;
        skip_ws();
        out_ += ", ";
      }
      first = false;
      const char* key_begin = p_;
      string_token();
      const std::string_view key_text(key_begin + 1, static_cast<std::size_t>(p_ - key_begin - 2));
      skip_ws();
      if (p_ >= end_ || *p_ != ':') fail("expected ':' after a key");
      ++p_;
      out_ += ": ";
      skip_ws();
      std::size_t i = 0;
      for (; i < sets_.size(); ++i)
        if (sets_[i].key == key_text) break;
      if (i < sets_.size()) {
        out_.append(sets_[i].value);
        done |= std::size_t{1} << i;
        skip_value();
      } else {
        value();
      }
    }
    for (std::size_t i = 0; i < sets_.size(); ++i) {
      if (done & (std::size_t{1} << i)) continue;
      if (!first) out_ += ", ";
      first = false;
      append_python_string(out_, sets_[i].key);
      out_ += ": ";
      out_.append(sets_[i].value);
    }
    out_ += '}';
    skip_ws();
    if (p_ != end_) fail("trailing characters after the JSON object");
  }

 private:
  [[noreturn]] void fail(const std::string& what) const { throw format_error(site_, "json.dumps re-spelling: " + what); }

  void skip_ws() {
    while (p_ < end_ && (*p_ == ' ' || *p_ == '\t' || *p_ == '\n' || *p_ == '\r')) ++p_;
  }

  void value() {
    if (p_ >= end_) fail("truncated value");
    switch (*p_) {
      case '{': container('{', '}', true); return;
      case '[': container('[', ']', false); return;
      case '"': string_token(); return;
      case 't': literal("true"); return;
      case 'f': literal("false"); return;
      case 'n': literal("null"); return;
      default: number(); return;
    }
  }

  void container(char open, char close, bool object) {
    ++p_;
    out_ += open;
    bool first = true;
    for (;;) {
      skip_ws();
      if (p_ >= end_) fail("truncated container");
      if (*p_ == close) {
        ++p_;
        out_ += close;
        return;
      }
      if (!first) {
        if (*p_ != ',') fail("expected ','");
        ++p_;
        skip_ws();
        out_ += ", ";
      }
      first = false;
      if (object) {
        string_token();
        skip_ws();
        if (p_ >= end_ || *p_ != ':') fail("expected ':' after a key");
        ++p_;
        skip_ws();
        out_ += ": ";
      }
      value();
    }
  }

  void literal(std::string_view lit) {
    if (static_cast<std::size_t>(end_ - p_) < lit.size() || std::string_view(p_, lit.size()) != lit) fail("bad literal");
    out_.append(lit);
    p_ += lit.size();
  }

  /// A string: copied as is when it is printable ASCII without escapes (what ensure_ascii leaves
  /// alone), else decoded and re-escaped as Python does.
  void string_token() {
    if (p_ >= end_ || *p_ != '"') fail("expected a string");
    const char* begin = p_++;
    bool plain = true;
    for (;;) {
      p_ = find_string_special(p_, end_);  // the plain ASCII run, in bulk
      if (p_ >= end_ || *p_ == '"') break;
      plain = false;
      p_ += *p_ == '\\' ? 2 : 1;
    }
    if (p_ > end_) p_ = end_;
    if (p_ >= end_) fail("unterminated string");
    ++p_;
    const std::string_view tok(begin, static_cast<std::size_t>(p_ - begin));
    if (plain && tok.find('\x7f') != std::string_view::npos) plain = false;  // Python escapes DEL
    if (plain) {
      out_.append(tok);
      return;
    }
    const nlohmann::json s = nlohmann::json::parse(tok, nullptr, false);
    if (s.is_discarded() || !s.is_string()) fail("invalid string");
    append_python_string(out_, s.get_ref<const std::string&>());
  }

  void number() {
    const char* begin = p_;
    bool is_float = false;
    while (p_ < end_) {
      const char c = *p_;
      if ((c >= '0' && c <= '9') || c == '-' || c == '+') {
        ++p_;
      } else if (c == '.' || c == 'e' || c == 'E') {
        is_float = true;
        ++p_;
      } else {
        break;
      }
    }
    const std::string_view tok(begin, static_cast<std::size_t>(p_ - begin));
    if (tok.empty()) fail("unexpected character");
    if (!is_float) {
      out_.append(tok == "-0" ? std::string_view("0") : tok);  // Python's int("-0") is 0
      return;
    }
    double d = 0.0;
    const auto r = std::from_chars(tok.data(), tok.data() + tok.size(), d);
    if (r.ec != std::errc() || r.ptr != tok.data() + tok.size()) fail("invalid number '" + std::string(tok) + "'");
    if (floats_.spells(d, tok, static_cast<std::size_t>(end_ - begin))) out_.append(tok);
    else if (d == 0.0 && std::signbit(d)) out_ += "-0.0";  // Python keeps the sign (repr(-0.0))
    else append_python_float(out_, d);
  }

  /// Skip one value (a replaced member's old value).
  void skip_value() {
    // The same walk into a scratch string (the values replaced are small: one array).
    std::string scratch;
    PythonDumps sub(scratch, std::string_view(p_, static_cast<std::size_t>(end_ - p_)), {}, site_);
    sub.value();
    p_ = sub.p_;
  }

  std::string& out_;
  const char* p_;
  const char* end_;
  std::span<const PythonDumpsSet> sets_;
  const ErrorSite& site_;
  FloatReprCache& floats_;
};

}  // namespace detail

/// The fast form of append_python_dumps(out, line) for a line whose numbers are known to be
/// Python-spelled (a JsonCursor with check_python_spelling() read the whole line and
/// python_spelled() held, or admit's canonical derived reader said so): then
/// json.dumps(json.loads(line)) differs from the line only in its separators, so the bytes are
/// copied with ", " and ": " for the structural ',' and ':' and whitespace outside strings
/// dropped. A string that json.dumps would re-escape (an escape, a non-ASCII byte, DEL) stops
/// it: it returns npos and the caller takes append_python_dumps. The line must be valid JSON
/// (the caller has parsed it). Writes at `out`, which needs line.size() * 3 / 2 + 16 bytes;
/// returns the bytes written.
///
/// With `readable_end` past the line's end (the line is a part of a larger buffer that may be
/// read, not written, up to there), the 64-byte blocks go on to the line's end (the last block
/// masked at it) instead of leaving the last 96 bytes or fewer to the byte loop: admit cuts a
/// written line into parts around its memoised members, and those tails were a third of the
/// parts' bytes. `out` then needs line.size() * 3 / 2 + 48 bytes.
inline std::size_t python_dumps_plain(char* out, std::string_view line, const char* readable_end = nullptr) {
  constexpr std::size_t npos = static_cast<std::size_t>(-1);
  char* o = out;
  const char* p = line.data();
  const char* const end = p + line.size();
#if defined(__SSE2__)
  // 64 bytes at a time while the line has no escape, no whitespace outside strings and only
  // printable ASCII below DEL (a canonical line; the loop below does any other): with no
  // backslash, a byte is inside a string iff an odd number of quotes precede it (the prefix XOR
  // of the quote bits), so the structural ',' and ':' are found without walking the strings,
  // and the segments between them are copied 16 bytes at a time. Reads stay below `end`, or
  // `readable_end` (a block is taken only with 32 bytes after it), and writes stay inside `out`
  // (1.5 bytes per byte read, plus 16; plus 48 when the last block is masked at `end`).
  {
    const char* base = p;
    bool in_string = false;
    auto bits = [](__m128i m) { return static_cast<std::uint64_t>(static_cast<unsigned>(_mm_movemask_epi8(m))); };
    const char* const limit = readable_end && readable_end > end ? readable_end : end;
    while (base < end && limit - base >= 64 + 32) {
      std::uint64_t quote = 0, sep = 0, odd = 0, space = 0;
      for (int k = 0; k < 4; ++k) {
        const __m128i v = _mm_loadu_si128(reinterpret_cast<const __m128i*>(base + 16 * k));
        quote |= bits(_mm_cmpeq_epi8(v, _mm_set1_epi8('"'))) << (16 * k);
        sep |= bits(_mm_or_si128(_mm_cmpeq_epi8(v, _mm_set1_epi8(',')), _mm_cmpeq_epi8(v, _mm_set1_epi8(':')))) << (16 * k);
        // '\\', DEL, control bytes and >= 0x80 (negative as signed bytes), anywhere: leave the fast loop.
        odd |= bits(_mm_or_si128(_mm_or_si128(_mm_cmpeq_epi8(v, _mm_set1_epi8('\\')), _mm_cmpeq_epi8(v, _mm_set1_epi8(0x7f))),
                                 _mm_cmplt_epi8(v, _mm_set1_epi8(0x20))))
               << (16 * k);
        space |= bits(_mm_cmpeq_epi8(v, _mm_set1_epi8(' '))) << (16 * k);
      }
      if (end - base < 64) {  // the last block: the bytes past the line's end do not count
        const std::uint64_t valid = (std::uint64_t{1} << (end - base)) - 1;
        quote &= valid;
        sep &= valid;
        odd &= valid;
        space &= valid;
      }
      std::uint64_t inside = quote;
      inside ^= inside << 1;
      inside ^= inside << 2;
      inside ^= inside << 4;
      inside ^= inside << 8;
      inside ^= inside << 16;
      inside ^= inside << 32;
      if (in_string) inside = ~inside;
      // A space outside strings (json.dumps drops it), or any odd byte: the loop below from p.
      if (odd | (space & ~inside)) break;
      for (std::uint64_t s = sep & ~inside; s; s &= s - 1) {
        const char* at = base + __builtin_ctzll(s);
        const auto n = static_cast<std::size_t>(at + 1 - p);  // the segment and its separator
        // 32 bytes unconditionally (keys and numbers are shorter: no branch on the length),
        // 16 more at a time for a long string.
        _mm_storeu_si128(reinterpret_cast<__m128i*>(o), _mm_loadu_si128(reinterpret_cast<const __m128i*>(p)));
        _mm_storeu_si128(reinterpret_cast<__m128i*>(o + 16), _mm_loadu_si128(reinterpret_cast<const __m128i*>(p + 16)));
        for (std::size_t i = 32; i < n; i += 16)
          _mm_storeu_si128(reinterpret_cast<__m128i*>(o + i), _mm_loadu_si128(reinterpret_cast<const __m128i*>(p + i)));
        o += n;
        *o++ = ' ';
        p = at + 1;
      }
      in_string = (inside >> 63) != 0;
      base += 64;
    }
    if (base >= end) {
      // The blocks reached the line's end (only with readable_end): the bytes after its last
      // separator hold none (a number, a literal, brackets, a closed string) and are copied.
      // A string still open there is not a valid line's: the byte loop's verdict decides it.
      if (!in_string) {
        const auto n = static_cast<std::size_t>(end - p);
        std::memcpy(o, p, n);
        return static_cast<std::size_t>(o + n - out);
      }
    }
  }
#endif
  while (p < end) {
    const char c = *p;
    if (c == '"') {
      // The string up to its closing quote: printable ASCII without escapes or DEL only (what
      // json.dumps leaves alone), scanned 16 bytes at a time.
      const char* close = detail::scan_plain_string(p + 1, end, /*refuse_del=*/true);
      if (!close) return npos;
      const auto n = static_cast<std::size_t>(close + 1 - p);
      std::memcpy(o, p, n);
      o += n;
      p = close + 1;
    } else if (c == ',' || c == ':') {
      *o++ = c;
      *o++ = ' ';
      ++p;
    } else if (c == ' ' || c == '\t' || c == '\n' || c == '\r') {
      ++p;  // whitespace outside strings: json.dumps writes none
    } else {
      *o++ = c;  // numbers, literals, brackets (the line is valid JSON)
      ++p;
    }
  }
  return static_cast<std::size_t>(o - out);
}

/// python_dumps_plain appended to `out`; false (with `out` as it was) where it stops.
inline bool append_python_dumps_plain(std::string& out, std::string_view line) {
  const std::size_t start_size = out.size();
  out.resize(start_size + line.size() + line.size() / 2 + 16);
  const std::size_t n = python_dumps_plain(out.data() + start_size, line);
  if (n == static_cast<std::size_t>(-1)) {
    out.resize(start_size);
    return false;
  }
  out.resize(start_size + n);
  return true;
}

/// Append `line` (one JSON object) spelled as Python's `json.dumps(json.loads(line))` after
/// setting the `sets` members, without a newline. Throws format_error naming `site` on malformed input.
inline void append_python_dumps(std::string& out, std::string_view line, std::span<const PythonDumpsSet> sets = {},
                                const ErrorSite& site = {}) {
  detail::PythonDumps(out, line, sets, site).run();
}

}  // namespace failbank::records

namespace failbank::records {
/// Python's `json.dumps` spelling of a list of floats ("[0.1, -1.0]").
template <class Values>
std::string python_float_list(const Values& v) {
  std::string out = "[";
  for (Eigen::Index i = 0; i < v.size(); ++i) {
    if (i) out += ", ";
    if (v(i) == 0.0 && std::signbit(v(i))) out += "-0.0";
    else detail::append_python_float(out, v(i));
  }
  out += ']';
  return out;
}
}  // namespace failbank::records

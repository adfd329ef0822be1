#pragma once
// A small pull parser over one JSON text (one JSONL line), for the schema-driven record parsers.
// Building an nlohmann tree first and converting it costs several times more than the parse
// itself on 4–6 KB record lines; this cursor reads straight into the record structs.
//
// It accepts exactly RFC 8259 JSON (what Python's json.loads accepts minus NaN/Infinity), checks
// UTF-8, and every error throws format_error naming the site's file and record plus the dotted
// path of the field being read.
#include <charconv>
#if defined(__SSE2__)
#include <emmintrin.h>
#endif
#include <cstdint>
#include <cstring>
#include <string>
#include <string_view>
#include <vector>

#include "failbank/core/error.hpp"
#include "failbank/records/python_float.hpp"

namespace failbank::records::detail {

/// The first byte at or after `p` (before `end`) that a JSON string cannot copy as is: '"', '\\',
/// a control byte (< 0x20) or a non-ASCII byte (>= 0x80); `end` if none. 16 bytes per step with
/// SSE2 (one signed compare catches both < 0x20 and >= 0x80), then bytewise.
inline const char* find_string_special(const char* p, const char* end) {
#if defined(__SSE2__)
  const __m128i quote = _mm_set1_epi8('"'), backslash = _mm_set1_epi8('\\'), space = _mm_set1_epi8(0x20);
  while (end - p >= 16) {
    const __m128i v = _mm_loadu_si128(reinterpret_cast<const __m128i*>(p));
    const __m128i special =
        _mm_or_si128(_mm_or_si128(_mm_cmpeq_epi8(v, quote), _mm_cmpeq_epi8(v, backslash)), _mm_cmplt_epi8(v, space));
    const int mask = _mm_movemask_epi8(special);
    if (mask != 0) return p + __builtin_ctz(static_cast<unsigned>(mask));
    p += 16;
  }
#endif
  for (; p < end; ++p) {
    const auto c = static_cast<unsigned char>(*p);
    if (c == '"' || c == '\\' || c < 0x20 || c >= 0x80) return p;
  }
  return end;
}

class JsonCursor {
 public:
  /// `site` is referenced, not copied (a cursor per line allocates nothing): it must outlive
  /// the cursor.
  JsonCursor(std::string_view text, const ErrorSite& site)
      : begin_(text.data()), p_(text.data()), end_(text.data() + text.size()), site_(&site) {}
  JsonCursor(std::string_view, ErrorSite&&) = delete;  // a temporary site would dangle

  /// Throws format_error naming the site, the field path and the 1-based column (byte) of the
  /// cursor in the line.
  [[noreturn]] void fail(std::string_view what) const {
    ErrorSite s = *site_;
    std::string path = s.field;
    for (const auto& f : fields_) {
      if (!path.empty() && f.front() != '[') path += '.';
      path += f;
    }
    s.field = path;
    std::string msg(what);
    msg += " (column ";
    msg += std::to_string(static_cast<std::size_t>(p_ - begin_) + 1);
    msg += ')';
    throw format_error(s, msg);
  }

  /// Field path bookkeeping for error messages (push when descending into a key). The views
  /// are the keys object() is visiting (alive while their member is read), so a push copies
  /// no string.
  void push(std::string_view f) { fields_.push_back(f); }
  void pop() { fields_.pop_back(); }
  struct Scope {
    JsonCursor& c;
    Scope(JsonCursor& cur, std::string_view f) : c(cur) { c.push(f); }
    Scope(JsonCursor& cur, const char* f) : Scope(cur, std::string_view(f)) {}
    Scope(JsonCursor&, std::string&&) = delete;  // the view would outlive a temporary name
    ~Scope() { c.pop(); }
    Scope(const Scope&) = delete;
    Scope& operator=(const Scope&) = delete;
  };

  void ws() {
    while (p_ < end_ && (*p_ == ' ' || *p_ == '\t' || *p_ == '\n' || *p_ == '\r')) ++p_;
  }
  char peek() {
    ws();
    return p_ < end_ ? *p_ : '\0';
  }
  void expect(char c) {
    ws();
    if (p_ >= end_ || *p_ != c) fail(std::string("expected '") + c + "'");
    ++p_;
  }
  bool consume(char c) {
    ws();
    if (p_ < end_ && *p_ == c) {
      ++p_;
      return true;
    }
    return false;
  }
  bool at_end() {
    ws();
    return p_ >= end_;
  }
  void finish() {
    if (!at_end()) fail("trailing characters after the JSON value");
  }

  bool is_null() {
    if (peek() == 'n') {
      literal("null");
      return true;
    }
    return false;
  }

  bool boolean() {
    const char c = peek();
    if (c == 't') {
      literal("true");
      return true;
    }
    if (c == 'f') {
      literal("false");
      return false;
    }
    fail("expected true/false");
  }

  /// Also note whether every number read from here on is spelled as Python's json.dumps
  /// spells its value (a float as its repr, no integer "-0"): python_spelled() then tells
  /// whether the numbers of the text survive json.dumps(json.loads(text)) byte for byte, which
  /// records::append_python_dumps_plain relies on. Costs one memo lookup per float.
  void check_python_spelling() { floats_ = &FloatReprCache::local(); }
  bool python_spelled() const { return python_spelled_; }

  /// A JSON number as double (integers accepted). NaN/Infinity are not JSON and fail here.
  double number() {
    ws();
    const char* start = p_;
    const bool is_float = scan_number();
    double v = 0.0;
    const auto r = std::from_chars(start, p_, v);
    if (r.ec == std::errc::result_out_of_range) fail("number out of range");
    if (r.ec != std::errc() || r.ptr != p_) fail("expected a number");
    if (floats_) note_spelling(start, is_float, v);
    return v;
  }

  /// A JSON integer (no fraction or exponent, as Python writes ints).
  std::int64_t integer() {
    ws();
    const char* start = p_;
    const bool is_float = scan_number();
    if (is_float) fail("expected an integer");
    if (floats_) note_spelling(start, false, 0.0);
    std::int64_t v = 0;
    const auto r = std::from_chars(start, p_, v);
    if (r.ec != std::errc() || r.ptr != p_) fail("integer out of range");
    return v;
  }

  /// A JSON string, unescaped into `out` (UTF-8).
  void string(std::string& out) {
    ws();
    if (p_ >= end_ || *p_ != '"') fail("expected a string");
    ++p_;
    out.clear();
    const char* run = p_;
    for (;;) {
      p_ = find_string_special(p_, end_);  // skip the plain bytes in bulk
      if (p_ >= end_) fail("unterminated string");
      const auto c = static_cast<unsigned char>(*p_);
      if (c == '"') {
        out.append(run, p_);
        ++p_;
        return;
      }
      if (c < 0x20) fail("control character in a string");
      if (c == '\\') {
        out.append(run, p_);
        ++p_;
        escape(out);
        run = p_;
        continue;
      }
      if (c >= 0x80) {
        utf8_char();
        continue;
      }
      ++p_;
    }
  }
  std::string string() {
    std::string s;
    string(s);
    return s;
  }

  /// Iterate an object's members: `on_key(key)` must consume the value.
  template <class F>
  void object(F&& on_key) {
    expect('{');
    if (consume('}')) return;
    std::string key;
    for (;;) {
      string(key);
      expect(':');
      on_key(std::string_view(key));
      if (consume(',')) continue;
      expect('}');
      return;
    }
  }

  /// Iterate an array's elements: `on_item(index)` must consume the value.
  template <class F>
  void array(F&& on_item) {
    expect('[');
    if (consume(']')) return;
    for (std::size_t i = 0;; ++i) {
      on_item(i);
      if (consume(',')) continue;
      expect(']');
      return;
    }
  }

  /// Skip any value (unknown keys), validating it.
  void skip(int depth = 0) {
    if (depth > 256) fail("nesting too deep");
    const char c = peek();
    if (c == '{') {
      object([&](std::string_view) { skip(depth + 1); });
    } else if (c == '[') {
      array([&](std::size_t) { skip(depth + 1); });
    } else if (c == '"') {
      std::string s;
      string(s);
    } else if (c == 't' || c == 'f') {
      (void)boolean();
    } else if (c == 'n') {
      literal("null");
    } else {
      (void)number();
    }
  }

  /// The raw text of the next value (skipped and validated), for free-form members.
  std::string_view raw_value() {
    ws();
    const char* start = p_;
    skip();
    return std::string_view(start, static_cast<std::size_t>(p_ - start));
  }

 private:
  void literal(const char* lit) {
    const std::size_t n = std::strlen(lit);
    if (static_cast<std::size_t>(end_ - p_) < n || std::memcmp(p_, lit, n) != 0) fail(std::string("expected ") + lit);
    p_ += n;
  }

  /// Advance over a JSON number's grammar; returns true if it has a fraction or exponent.
  bool scan_number() {
    bool is_float = false;
    if (p_ < end_ && *p_ == '-') ++p_;
    if (p_ >= end_) fail("expected a number");
    if (*p_ == '0') {
      ++p_;
    } else if (*p_ >= '1' && *p_ <= '9') {
      while (p_ < end_ && *p_ >= '0' && *p_ <= '9') ++p_;
    } else {
      fail("expected a number");
    }
    if (p_ < end_ && *p_ == '.') {
      is_float = true;
      ++p_;
      if (p_ >= end_ || *p_ < '0' || *p_ > '9') fail("bad number: digit expected after '.'");
      while (p_ < end_ && *p_ >= '0' && *p_ <= '9') ++p_;
    }
    if (p_ < end_ && (*p_ == 'e' || *p_ == 'E')) {
      is_float = true;
      ++p_;
      if (p_ < end_ && (*p_ == '+' || *p_ == '-')) ++p_;
      if (p_ >= end_ || *p_ < '0' || *p_ > '9') fail("bad number: digit expected in exponent");
      while (p_ < end_ && *p_ >= '0' && *p_ <= '9') ++p_;
    }
    return is_float;
  }

  unsigned hex4() {
    if (end_ - p_ < 4) fail("truncated \\u escape");
    unsigned v = 0;
    for (int i = 0; i < 4; ++i) {
      const char c = *p_++;
      v <<= 4;
      if (c >= '0' && c <= '9') v |= static_cast<unsigned>(c - '0');
      else if (c >= 'a' && c <= 'f') v |= static_cast<unsigned>(c - 'a' + 10);
      else if (c >= 'A' && c <= 'F') v |= static_cast<unsigned>(c - 'A' + 10);
      else fail("bad hex digit in \\u escape");
    }
    return v;
  }

  static void put_utf8(std::string& out, unsigned cp) {
    if (cp < 0x80) {
      out += static_cast<char>(cp);
    } else if (cp < 0x800) {
      out += static_cast<char>(0xC0 | (cp >> 6));
      out += static_cast<char>(0x80 | (cp & 0x3F));
    } else if (cp < 0x10000) {
      out += static_cast<char>(0xE0 | (cp >> 12));
      out += static_cast<char>(0x80 | ((cp >> 6) & 0x3F));
      out += static_cast<char>(0x80 | (cp & 0x3F));
    } else {
      out += static_cast<char>(0xF0 | (cp >> 18));
      out += static_cast<char>(0x80 | ((cp >> 12) & 0x3F));
      out += static_cast<char>(0x80 | ((cp >> 6) & 0x3F));
      out += static_cast<char>(0x80 | (cp & 0x3F));
    }
  }

  void escape(std::string& out) {
    if (p_ >= end_) fail("truncated escape");
    const char c = *p_++;
    switch (c) {
      case '"': out += '"'; break;
      case '\\': out += '\\'; break;
      case '/': out += '/'; break;
      case 'b': out += '\b'; break;
      case 'f': out += '\f'; break;
      case 'n': out += '\n'; break;
      case 'r': out += '\r'; break;
      case 't': out += '\t'; break;
      case 'u': {
        unsigned cp = hex4();
        if (cp >= 0xD800 && cp <= 0xDBFF) {
          if (end_ - p_ < 6 || p_[0] != '\\' || p_[1] != 'u') fail("lone high surrogate in \\u escape");
          p_ += 2;
          const unsigned lo = hex4();
          if (lo < 0xDC00 || lo > 0xDFFF) fail("bad low surrogate in \\u escape");
          cp = 0x10000 + ((cp - 0xD800) << 10) + (lo - 0xDC00);
        } else if (cp >= 0xDC00 && cp <= 0xDFFF) {
          fail("lone low surrogate in \\u escape");
        }
        put_utf8(out, cp);
        break;
      }
      default: fail("bad escape in a string");
    }
  }

  /// Validate one multi-byte UTF-8 character at p_ and step over it.
  void utf8_char() {
    const auto c = static_cast<unsigned char>(*p_);
    int extra = 0;
    unsigned cp = 0;
    if ((c & 0xE0) == 0xC0) { extra = 1; cp = c & 0x1Fu; }
    else if ((c & 0xF0) == 0xE0) { extra = 2; cp = c & 0x0Fu; }
    else if ((c & 0xF8) == 0xF0) { extra = 3; cp = c & 0x07u; }
    else fail("invalid UTF-8 in a string");
    if (end_ - p_ <= extra) fail("truncated UTF-8 in a string");
    for (int i = 1; i <= extra; ++i) {
      const auto b = static_cast<unsigned char>(p_[i]);
      if ((b & 0xC0) != 0x80) fail("invalid UTF-8 in a string");
      cp = (cp << 6) | (b & 0x3Fu);
    }
    if ((extra == 1 && cp < 0x80) || (extra == 2 && cp < 0x800) || (extra == 3 && (cp < 0x10000 || cp > 0x10FFFF)) ||
        (cp >= 0xD800 && cp <= 0xDFFF))
      fail("invalid UTF-8 in a string");
    p_ += extra + 1;
  }

  const char* begin_;
  const char* p_;
  const char* end_;
  /// A number token [start, p_) as Python would spell it? (-0.0 is repr "-0.0", which the
  /// memo, writing "0.0" for every zero, does not spell: such a text counts as not spelled.)
  void note_spelling(const char* start, bool is_float, double v) {
    const std::string_view text(start, static_cast<std::size_t>(p_ - start));
    if (!is_float) {
      if (text == "-0") python_spelled_ = false;  // json.loads gives int 0
      return;
    }
    if (!floats_->spells(v, text, static_cast<std::size_t>(end_ - start))) python_spelled_ = false;
  }

  const ErrorSite* site_;
  std::vector<std::string_view> fields_;
  FloatReprCache* floats_ = nullptr;
  bool python_spelled_ = true;
};

}  // namespace failbank::records::detail

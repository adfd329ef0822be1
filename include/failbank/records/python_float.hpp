#pragma once
// Python's repr(float) written through a raw pointer, and a per-thread memo of it. Shared by the
// derived-record writer (admit/derived_json.hpp) and the step-view parser (records/step_view.hpp),
// which re-formats every float of a span it will copy verbatim and compares the bytes: a span is
// only copied when it is exactly what the writer would produce.
#include <bit>
#include <charconv>
#include <cstdint>
#include <cstring>
#include <string_view>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

namespace failbank::records::detail {

/// Python's repr(float(d)) for a finite d (−0.0 → "0.0") written at p (needs 32 bytes); returns
/// the end. The same bytes as records::detail::append_python_float, without std::string appends.
inline char* write_python_float(char* p, double d) {
  if (d == 0.0) {
    std::memcpy(p, "0.0", 3);
    return p + 3;
  }
  char buf[40];
  const auto res = std::to_chars(buf, buf + sizeof(buf), d, std::chars_format::scientific);
  const char* s = buf;
  const char* e = res.ptr;
  if (*s == '-') {
    *p++ = '-';
    ++s;
  }
  // s = "d[.ddd]e±XX[X]"
  char digits[24];
  std::size_t n = 0;
  const char* q = s;
  for (; *q != 'e'; ++q)
    if (*q != '.') digits[n++] = *q;
  ++q;  // past 'e'
  const bool neg_exp = *q == '-';
  ++q;  // past the sign (to_chars always writes one)
  int exp10 = 0;
  for (; q < e; ++q) exp10 = exp10 * 10 + (*q - '0');
  if (neg_exp) exp10 = -exp10;
  const int decpt = exp10 + 1;  // value = 0.d1d2…dn × 10^decpt
  if (decpt <= -4 || decpt > 16) {  // CPython format_float_short, repr mode
    *p++ = digits[0];
    if (n > 1) {
      *p++ = '.';
      std::memcpy(p, digits + 1, n - 1);
      p += n - 1;
    }
    *p++ = 'e';
    const int x = decpt - 1;
    *p++ = x < 0 ? '-' : '+';
    const int ax = x < 0 ? -x : x;
    if (ax < 10) *p++ = '0';
    p = std::to_chars(p, p + 4, ax).ptr;
  } else if (decpt <= 0) {
    *p++ = '0';
    *p++ = '.';
    for (int i = 0; i < -decpt; ++i) *p++ = '0';
    std::memcpy(p, digits, n);
    p += n;
  } else if (static_cast<std::size_t>(decpt) >= n) {
    std::memcpy(p, digits, n);
    p += n;
    for (std::size_t i = n; i < static_cast<std::size_t>(decpt); ++i) *p++ = '0';
    *p++ = '.';
    *p++ = '0';
  } else {
    const auto dp = static_cast<std::size_t>(decpt);
    std::memcpy(p, digits, dp);
    p += dp;
    *p++ = '.';
    std::memcpy(p, digits + dp, n - dp);
    p += n - dp;
  }
  return p;
}

/// A per-thread memo of write_python_float (direct-mapped on the bits). A derived record repeats
/// many of its floats (the teacher target shares components with the nominal and the
/// translation; every barrier of a row reappears in the H1/H2/H4 windows of the rows before it;
/// the thresholds, η and the rates come from small sets), and the shortest-repr search costs
/// ~20x a lookup. It memoises a pure function, so the bytes are unchanged.
class FloatReprCache {
 public:
  char* write(char* p, double d) {
    const Entry& e = entry(d);
    std::memcpy(p, e.text, 32);  // fixed-size copy; only len bytes count
    return p + e.len;
  }
  /// Whether `text` is exactly write(d)'s bytes, compared in place. With `readable` >= 32
  /// bytes readable at text.data() (the parser knows the rest of its line), one 32-byte masked
  /// compare instead of a memcmp call (that call was 2-3 % of the pipeline's read).
  bool spells(double d, std::string_view text, std::size_t readable) {
    const Entry& e = entry(d);
    const std::size_t n = text.size();
    if (n != e.len) return false;  // (so n < 32)
#if defined(__SSE2__)
    if (readable >= 32) {
      const auto* a = reinterpret_cast<const __m128i*>(text.data());
      const auto* b = reinterpret_cast<const __m128i*>(e.text);
      const unsigned eq =
          static_cast<unsigned>(_mm_movemask_epi8(_mm_cmpeq_epi8(_mm_loadu_si128(a), _mm_loadu_si128(b)))) |
          (static_cast<unsigned>(_mm_movemask_epi8(_mm_cmpeq_epi8(_mm_loadu_si128(a + 1), _mm_loadu_si128(b + 1)))) << 16);
      const unsigned want = (1u << n) - 1;
      return (eq & want) == want;
    }
#endif
    (void)readable;
    return std::memcmp(text.data(), e.text, n) == 0;
  }
  static FloatReprCache& local() {
    thread_local FloatReprCache cache;
    return cache;
  }

 private:
  static constexpr int kBits = 11;
  struct Entry {
    std::uint64_t bits = 0;
    std::uint8_t len = 0;
    char text[32];
  };
  const Entry& entry(double d) {
    const auto bits = std::bit_cast<std::uint64_t>(d);
    Entry& e = table_[(bits * 0x9E3779B97F4A7C15ULL) >> (64 - kBits)];
    if (e.len == 0 || e.bits != bits) {
      char* end = write_python_float(e.text, d);
      e.len = static_cast<std::uint8_t>(end - e.text);
      e.bits = bits;
    }
    return e;
  }
  Entry table_[std::size_t{1} << kBits];
};

}  // namespace failbank::records::detail

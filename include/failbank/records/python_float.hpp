#pragma once
// Python's repr(float) written through a raw pointer, and a per-thread memo of it. Shared by the
// derived-record writer (admit/derived_json.hpp) and the step-view parser (records/step_view.hpp),
// which re-formats every float of a span it will copy verbatim and compares the bytes: a span is
// only copied when it is exactly what the writer would produce.
#include <array>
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

/// Whether `text` is write_python_float(v)'s bytes, decided without formatting v, for the usual
/// token of a derived line: a positional decimal "[-]d.ddd" or "[-]0.[000]ddd" (no exponent, at
/// most 3 zeros after "0." and 19 digits after the point, 2 to 17 significant digits, last digit
/// not 0) of a normal v with 1e-4 <= |v| < 10, `v` being the correctly rounded double of `text`.
/// 1 yes, 0 no, -1 not decided (another shape or range, a tie, an interval end hit exactly, a
/// power of two): the caller then formats v and compares, as before.
///
/// Why it is exact: Python's repr is the shortest decimal that rounds to v, the closest to v
/// among those (to_chars' shortest round trip), laid out positionally for -4 < decpt <= 16, which
/// the shapes above are, in that layout. The text T = D x 10^-s (D its n significant digits)
/// rounds to v, so it lies in v's rounding interval [(2M-1) 2^(q-1), (2M+1) 2^(q-1)] (v = M 2^q).
/// A decimal of fewer digits lies there iff one with n-1 digits does (pad with zeros), and since
/// the interval is convex and holds T, iff T's neighbours at n-1 digits (D rounded down and up
/// to a multiple of 10) do. With none there, the repr has n digits and is T iff T is the n-digit
/// decimal closest to v: |T - v| < 10^-s / 2. Every comparison is done on integers scaled by
/// 2^(1-q) 10^s, below 2^125 for this range (D < 2^57, 1 - q <= 67, 10^s <= 10^19 < 2^64).
inline int repr_verdict(std::string_view text, double v) {
#if defined(__SIZEOF_INT128__)
  __extension__ typedef unsigned __int128 u128;  // (a GCC/clang extension: -Wpedantic)
  static constexpr auto kPow10 = [] {
    std::array<u128, 20> t{};
    t[0] = 1;
    for (std::size_t i = 1; i < t.size(); ++i) t[i] = t[i - 1] * 10;
    return t;
  }();
  const char* p = text.data();
  const char* const end = p + text.size();
  if (p < end && *p == '-') ++p;
  if (end - p < 3 || p[1] != '.' || end[-1] == '0') return -1;
  const auto lead = static_cast<unsigned>(p[0] - '0');
  if (lead > 9) return -1;
  const char* q = p + 2;
  const auto s = static_cast<std::size_t>(end - q);  // T = D x 10^-s
  if (s > 19) return -1;                              // (so the fraction's digits fit 64 bits)
  std::size_t zeros = 0;
  if (lead == 0)
    while (zeros < 4 && q[zeros] == '0') ++zeros;  // (the last digit is not 0: stays inside)
  const std::size_t n = s - zeros + (lead ? 1 : 0);  // significant digits
  if (n < 2 || n > 17 || zeros > 3) return -1;
  std::uint64_t f = 0;
  for (; end - q >= 8; q += 8) {  // eight digits at a time (the SWAR test and sum of fast_float)
    std::uint64_t w = 0;
    std::memcpy(&w, q, 8);
    if ((((w & 0xF0F0F0F0F0F0F0F0ULL) | (((w + 0x0606060606060606ULL) & 0xF0F0F0F0F0F0F0F0ULL) >> 4)) != 0x3333333333333333ULL))
      return -1;
    w -= 0x3030303030303030ULL;
    w = (w * 10) + (w >> 8);
    w = (((w & 0x000000FF000000FFULL) * (100 + (1000000ULL << 32))) + (((w >> 16) & 0x000000FF000000FFULL) * (1 + (10000ULL << 32)))) >> 32;
    f = f * 100000000u + static_cast<std::uint32_t>(w);
  }
  for (; q < end; ++q) {
    const auto c = static_cast<unsigned>(*q - '0');
    if (c > 9) return -1;
    f = f * 10 + c;
  }
  const std::uint64_t d = lead ? lead * static_cast<std::uint64_t>(kPow10[s]) + f : f;
  const double a = v < 0 ? -v : v;
  if (!(a >= 1e-4 && a < 10.0)) return -1;
  const auto bits = std::bit_cast<std::uint64_t>(a);
  const std::uint64_t m = (bits & ((std::uint64_t{1} << 52) - 1)) | (std::uint64_t{1} << 52);
  if (m == std::uint64_t{1} << 52) return -1;  // a power of two: its lower gap is half the upper
  const int sh = 1076 - static_cast<int>(bits >> 52);  // 1 - q (v = M 2^q), in [50, 67] here
  const u128 pow10 = kPow10[s];
  // Scaled by 2^(1-q) 10^s: T is D 2^(1-q), v is 2M 10^s, half a unit of T's last digit 2^-q.
  const u128 t_scaled = static_cast<u128>(d) << sh;
  const u128 v_scaled = static_cast<u128>(2 * m) * pow10;
  const u128 diff = t_scaled > v_scaled ? t_scaled - v_scaled : v_scaled - t_scaled;
  const u128 half = static_cast<u128>(1) << (sh - 1);
  if (diff == half) return -1;  // a tie between two n-digit decimals
  // The rounding interval's ends, scaled alike: (2M -+ 1) 10^s.
  const u128 lo = v_scaled - pow10, hi = v_scaled + pow10;
  const std::uint64_t down = d - d % 10, up = down + 10;
  const u128 down_scaled = static_cast<u128>(down) << sh, up_scaled = static_cast<u128>(up) << sh;
  if (down_scaled == lo || up_scaled == hi) return -1;  // an interval end: round-half-even decides
  if (down_scaled > lo || up_scaled < hi) return 0;     // a shorter decimal rounds to v
  return diff < half ? 1 : 0;
#else
  (void)text;
  (void)v;
  return -1;
#endif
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

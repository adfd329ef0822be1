#pragma once
// Canonical JSON, byte-identical to Python's
//   json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)   (ensure_ascii=True)
// with −0.0 written as 0.0 (reference-implementation.md §3.2). Byte identity matters: the release
// hashes these bytes (COMPLETE checksums), so a store written here must verify in Python and back.
//
// Three details differ from nlohmann::json::dump and are why this writer exists:
//  * floats use Python's repr: the shortest round-trip digits, exponent form iff the decimal
//    exponent is < -4 or >= 16 ("1e-05", "0.0001", "1e+16", "1000000000000000.0"), and ".0" on
//    integral values;
//  * ensure_ascii: every non-ASCII code point, and DEL (0x7f), becomes \uXXXX (lowercase hex,
//    surrogate pairs above U+FFFF); control characters other than \b \f \n \r \t become \u00XX;
//  * NaN/±Inf are refused (allow_nan=False) instead of being written as null.
// Keys are sorted by code point; nlohmann's std::map sorts UTF-8 bytes unsigned, which is the
// same order.
#include <charconv>
#include <cmath>
#include <cstdint>
#include <string>
#include <string_view>

#include <nlohmann/json.hpp>

#include "failbank/core/error.hpp"

namespace failbank::records {

namespace detail {

/// Append Python's repr(float(d)) for a finite d; −0.0 is written as 0.0.
inline void append_python_float(std::string& out, double d) {
  if (d == 0.0) {  // also catches −0.0 (§3.2: −0 → 0)
    out += "0.0";
    return;
  }
  char buf[64];
  // Shortest round-trip digits in scientific form, e.g. "-1.2345e-05", "1e+16".
  const auto res = std::to_chars(buf, buf + sizeof(buf), d, std::chars_format::scientific);
  std::string_view sci(buf, static_cast<std::size_t>(res.ptr - buf));
  bool negative = false;
  if (!sci.empty() && sci.front() == '-') {
    negative = true;
    sci.remove_prefix(1);
  }
  const std::size_t e_pos = sci.find('e');
  const std::string_view mant = sci.substr(0, e_pos);
  int exp10 = 0;
  {
    std::string_view e = sci.substr(e_pos + 1);
    if (!e.empty() && e.front() == '+') e.remove_prefix(1);
    std::from_chars(e.data(), e.data() + e.size(), exp10);
  }
  char digits[32];
  std::size_t n = 0;
  for (char c : mant)
    if (c != '.') digits[n++] = c;
  const int decpt = exp10 + 1;  // value = 0.d1d2…dn × 10^decpt
  if (negative) out += '-';
  if (decpt <= -4 || decpt > 16) {  // CPython format_float_short, repr mode
    out += digits[0];
    if (n > 1) {
      out += '.';
      out.append(digits + 1, n - 1);
    }
    out += 'e';
    const int e = decpt - 1;
    out += e < 0 ? '-' : '+';
    const int ae = e < 0 ? -e : e;
    if (ae < 10) out += '0';
    out += std::to_string(ae);
  } else if (decpt <= 0) {
    out += "0.";
    out.append(static_cast<std::size_t>(-decpt), '0');
    out.append(digits, n);
  } else if (static_cast<std::size_t>(decpt) >= n) {
    out.append(digits, n);
    out.append(static_cast<std::size_t>(decpt) - n, '0');
    out += ".0";
  } else {
    out.append(digits, static_cast<std::size_t>(decpt));
    out += '.';
    out.append(digits + decpt, n - static_cast<std::size_t>(decpt));
  }
}

inline void append_u_escape(std::string& out, unsigned cp) {
  static constexpr char hex[] = "0123456789abcdef";
  out += "\\u";
  out += hex[(cp >> 12) & 0xF];
  out += hex[(cp >> 8) & 0xF];
  out += hex[(cp >> 4) & 0xF];
  out += hex[cp & 0xF];
}

/// Append a JSON string literal with Python's ensure_ascii escaping. Throws on invalid UTF-8.
inline void append_python_string(std::string& out, std::string_view s) {
  out += '"';
  const auto* p = reinterpret_cast<const unsigned char*>(s.data());
  const auto* end = p + s.size();
  while (p < end) {
    const unsigned char c = *p;
    if (c < 0x80) {
      switch (c) {
        case '"': out += "\\\""; break;
        case '\\': out += "\\\\"; break;
        case '\n': out += "\\n"; break;
        case '\r': out += "\\r"; break;
        case '\t': out += "\\t"; break;
        case '\b': out += "\\b"; break;
        case '\f': out += "\\f"; break;
        default:
          if (c < 0x20 || c == 0x7f) append_u_escape(out, c);
          else out += static_cast<char>(c);
      }
      ++p;
      continue;
    }
    unsigned cp = 0;
    int extra = 0;
    if ((c & 0xE0) == 0xC0) { cp = c & 0x1Fu; extra = 1; }
    else if ((c & 0xF0) == 0xE0) { cp = c & 0x0Fu; extra = 2; }
    else if ((c & 0xF8) == 0xF0) { cp = c & 0x07u; extra = 3; }
    else throw invalid_argument("canonical JSON: invalid UTF-8 lead byte in a string");
    if (end - p <= extra) throw invalid_argument("canonical JSON: truncated UTF-8 sequence in a string");
    for (int i = 1; i <= extra; ++i) {
      if ((p[i] & 0xC0) != 0x80) throw invalid_argument("canonical JSON: invalid UTF-8 continuation byte");
      cp = (cp << 6) | (p[i] & 0x3Fu);
    }
    p += extra + 1;
    if (cp > 0xFFFF) {
      const unsigned v = cp - 0x10000;
      append_u_escape(out, 0xD800 | (v >> 10));
      append_u_escape(out, 0xDC00 | (v & 0x3FF));
    } else {
      append_u_escape(out, cp);
    }
  }
  out += '"';
}

}  // namespace detail

namespace detail {
/// The JSON path of the first non-finite float in `j` ("$.a[2].b"), or "" if there is none.
/// Only computed on the error path, so the writer does not build path strings per node.
inline std::string first_nonfinite_path(const nlohmann::json& j, const std::string& path = "$") {
  if (j.is_number_float()) return std::isfinite(j.get<double>()) ? std::string() : path;
  if (j.is_array()) {
    for (std::size_t i = 0; i < j.size(); ++i)
      if (auto p = first_nonfinite_path(j[i], path + "[" + std::to_string(i) + "]"); !p.empty()) return p;
  } else if (j.is_object()) {
    for (auto it = j.begin(); it != j.end(); ++it)
      if (auto p = first_nonfinite_path(it.value(), path + "." + it.key()); !p.empty()) return p;
  }
  return {};
}

struct NonFinite {};

inline void append_canonical_unchecked(std::string& out, const nlohmann::json& j) {
  using V = nlohmann::json::value_t;
  switch (j.type()) {
    case V::null: out += "null"; break;
    case V::boolean: out += j.get<bool>() ? "true" : "false"; break;
    case V::number_integer: out += std::to_string(j.get<std::int64_t>()); break;
    case V::number_unsigned: out += std::to_string(j.get<std::uint64_t>()); break;
    case V::number_float: {
      const double d = j.get<double>();
      if (!std::isfinite(d)) throw NonFinite{};
      append_python_float(out, d);
      break;
    }
    case V::string: append_python_string(out, j.get_ref<const std::string&>()); break;
    case V::array: {
      out += '[';
      bool first = true;
      for (const auto& v : j) {
        if (!first) out += ',';
        first = false;
        append_canonical_unchecked(out, v);
      }
      out += ']';
      break;
    }
    case V::object: {
      out += '{';
      bool first = true;
      for (auto it = j.begin(); it != j.end(); ++it) {  // std::map: already in sorted key order
        if (!first) out += ',';
        first = false;
        append_python_string(out, it.key());
        out += ':';
        append_canonical_unchecked(out, it.value());
      }
      out += '}';
      break;
    }
    case V::binary: throw invalid_argument("canonical JSON: binary values have no JSON form");
    case V::discarded: throw invalid_argument("canonical JSON: discarded value");
  }
}
}  // namespace detail

/// Append the canonical serialisation of `j` to `out`. Throws invalid_argument on NaN/Inf
/// (allow_nan=False), naming the JSON path of the offending value; `out` is then unspecified.
inline void append_canonical_json(std::string& out, const nlohmann::json& j) {
  try {
    detail::append_canonical_unchecked(out, j);
  } catch (const detail::NonFinite&) {
    throw invalid_argument(ErrorSite{"", "", detail::first_nonfinite_path(j)}, "canonical JSON: non-finite float (allow_nan=False)");
  }
}

/// The canonical serialisation of `j` as a string (no trailing newline).
inline std::string canonical_json(const nlohmann::json& j) {
  std::string out;
  append_canonical_json(out, j);
  return out;
}

}  // namespace failbank::records

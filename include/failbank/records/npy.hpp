#pragma once
// numpy `.npy` format version 1.0, written byte-for-byte as numpy 1.24's np.save writes it, so
// that a blob's content address (sha256 of the file bytes, reference-implementation.md §3.1) is
// the same whether this library or the release stored the array. Readable with
// np.load(allow_pickle=False): only plain (non-object) dtypes exist here.
//
// Layout: "\x93NUMPY" 0x01 0x00, uint16 LE header length, then the header
//   "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3), }"
// followed by spaces (numpy reserves 21 − len(repr(shape[0])) extra spaces so the first axis can
// grow in place) and '\n', padded so the data starts at a multiple of 64 bytes; then the C-order
// data.
#include <bit>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <span>
#include <string>
#include <string_view>
#include <type_traits>
#include <vector>

#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"

namespace failbank::records {

/// An array as stored in a blob: numpy dtype string, shape, raw C-order bytes.
struct NpyArray {
  std::string dtype;                ///< e.g. "<f8", "<f4", "|u1", "<i8"
  std::vector<std::int64_t> shape;  ///< () for a scalar
  std::string data;                 ///< C-order bytes, size = prod(shape) * itemsize

  std::int64_t element_count() const {
    std::int64_t n = 1;
    for (auto d : shape) n *= d;
    return n;
  }
  friend bool operator==(const NpyArray&, const NpyArray&) = default;
};

namespace detail {
template <class T>
constexpr const char* npy_descr() {
  static_assert(std::endian::native == std::endian::little, "the .npy writer assumes a little-endian host");
  if constexpr (std::is_same_v<T, double>) return "<f8";
  else if constexpr (std::is_same_v<T, float>) return "<f4";
  else if constexpr (std::is_same_v<T, std::uint8_t>) return "|u1";
  else if constexpr (std::is_same_v<T, std::int8_t>) return "|i1";
  else if constexpr (std::is_same_v<T, std::int16_t>) return "<i2";
  else if constexpr (std::is_same_v<T, std::uint16_t>) return "<u2";
  else if constexpr (std::is_same_v<T, std::int32_t>) return "<i4";
  else if constexpr (std::is_same_v<T, std::uint32_t>) return "<u4";
  else if constexpr (std::is_same_v<T, std::int64_t>) return "<i8";
  else if constexpr (std::is_same_v<T, std::uint64_t>) return "<u8";
  else if constexpr (std::is_same_v<T, bool>) return "|b1";
  else static_assert(sizeof(T) == 0, "no numpy dtype for this element type");
}

/// Item size in bytes of a numpy dtype string like "<f8" / "|u1"; 0 if it is not a plain
/// fixed-size numeric dtype (object, structured, string dtypes are refused).
inline std::size_t npy_itemsize(std::string_view descr) {
  if (descr.size() < 3) return 0;
  if (descr[0] != '<' && descr[0] != '>' && descr[0] != '|' && descr[0] != '=') return 0;
  const char kind = descr[1];
  if (kind != 'f' && kind != 'i' && kind != 'u' && kind != 'b' && kind != 'c') return 0;
  std::size_t n = 0;
  for (std::size_t i = 2; i < descr.size(); ++i) {
    if (descr[i] < '0' || descr[i] > '9') return 0;
    n = n * 10 + static_cast<std::size_t>(descr[i] - '0');
  }
  if (n == 0 || n > 16) return 0;
  return n;
}

inline std::string npy_shape_repr(const std::vector<std::int64_t>& shape) {
  std::string s = "(";
  for (std::size_t i = 0; i < shape.size(); ++i) {
    if (i) s += ", ";
    s += std::to_string(shape[i]);
  }
  if (shape.size() == 1) s += ',';
  s += ')';
  return s;
}

inline constexpr std::string_view kNpyMagic{"\x93NUMPY", 6};
inline constexpr std::size_t kNpyAlign = 64;             // numpy.lib.format.ARRAY_ALIGN
inline constexpr std::size_t kNpyGrowthAxisDigits = 21;  // numpy.lib.format.GROWTH_AXIS_MAX_DIGITS
}  // namespace detail

/// Serialise to .npy v1.0 bytes, identical to np.save(f, a, allow_pickle=False) with numpy 1.24.
FAILBANK_DECL std::string npy_encode(const NpyArray& a)
#if FAILBANK_DEFINITIONS
{
  const std::size_t item = detail::npy_itemsize(a.dtype);
  if (item == 0) throw invalid_argument(ErrorSite{"", "", "dtype"}, "npy_encode: unsupported dtype '" + a.dtype + "'");
  for (auto d : a.shape)
    if (d < 0) throw invalid_argument(ErrorSite{"", "", "shape"}, "npy_encode: negative dimension");
  if (static_cast<std::size_t>(a.element_count()) * item != a.data.size())
    throw dimension_error(ErrorSite{"", "", "data"}, "npy_encode: data has " + std::to_string(a.data.size()) +
                                                         " bytes, shape and dtype need " +
                                                         std::to_string(static_cast<std::size_t>(a.element_count()) * item));
  std::string header = "{'descr': '" + a.dtype + "', 'fortran_order': False, 'shape': " + detail::npy_shape_repr(a.shape) + ", }";
  if (!a.shape.empty()) header.append(detail::kNpyGrowthAxisDigits - std::to_string(a.shape[0]).size(), ' ');
  const std::size_t hlen = header.size() + 1;
  const std::size_t pad = detail::kNpyAlign - ((detail::kNpyMagic.size() + 2 + 2 + hlen) % detail::kNpyAlign);
  header.append(pad, ' ');
  header += '\n';
  if (header.size() > 0xFFFF) throw invalid_argument("npy_encode: header too long for format 1.0");
  std::string out;
  out.reserve(10 + header.size() + a.data.size());
  out.append(detail::kNpyMagic);
  out += '\x01';
  out += '\x00';
  out += static_cast<char>(header.size() & 0xFF);
  out += static_cast<char>((header.size() >> 8) & 0xFF);
  out += header;
  out += a.data;
  return out;
}
#else
;
#endif

/// Build an NpyArray from typed C-order values.
template <class T>
NpyArray make_npy(std::vector<std::int64_t> shape, std::span<const T> values) {
  NpyArray a;
  a.dtype = detail::npy_descr<T>();
  a.shape = std::move(shape);
  if (static_cast<std::size_t>(a.element_count()) != values.size())
    throw dimension_error(ErrorSite{"", "", "shape"}, "make_npy: shape holds " + std::to_string(a.element_count()) +
                                                          " elements, got " + std::to_string(values.size()));
  a.data.resize(values.size() * sizeof(T));
  if (!values.empty()) std::memcpy(a.data.data(), values.data(), a.data.size());
  return a;
}

/// Typed copy of the array's values (dtype must match T exactly).
template <class T>
std::vector<T> npy_values(const NpyArray& a, const ErrorSite& site = {}) {
  if (a.dtype != detail::npy_descr<T>())
    throw format_error(site, "npy: dtype is '" + a.dtype + "', expected '" + detail::npy_descr<T>() + "'");
  std::vector<T> out(a.data.size() / sizeof(T));
  if (!out.empty()) std::memcpy(out.data(), a.data.data(), out.size() * sizeof(T));
  return out;
}

namespace detail {
/// Parse the Python-literal header dict of a .npy file (only what np.save writes).
FAILBANK_DECL void parse_npy_header(std::string_view h, NpyArray& a, const ErrorSite& site)
#if FAILBANK_DEFINITIONS
{
  auto fail = [&](const std::string& what) -> void { throw format_error(site, "npy header: " + what); };
  auto find_value = [&](std::string_view key) -> std::size_t {
    std::string k1(1, '\'');  // built by appends: GCC 12 warns falsely (-Wrestrict) on "'" + std::string
    k1.append(key);
    k1 += '\'';
    std::size_t p = h.find(k1);
    if (p == std::string_view::npos) fail("missing key " + k1);
    p += k1.size();
    while (p < h.size() && h[p] == ' ') ++p;
    if (p >= h.size() || h[p] != ':') fail("expected ':' after " + k1);
    ++p;
    while (p < h.size() && h[p] == ' ') ++p;
    return p;
  };
  if (h.empty() || h.front() != '{') fail("does not start with '{'");
  {
    std::size_t p = find_value("descr");
    if (p >= h.size() || (h[p] != '\'' && h[p] != '"')) fail("descr is not a string (structured dtypes are not supported)");
    const char q = h[p];
    const std::size_t e = h.find(q, p + 1);
    if (e == std::string_view::npos) fail("unterminated descr");
    a.dtype = std::string(h.substr(p + 1, e - p - 1));
    if (npy_itemsize(a.dtype) == 0) fail("unsupported dtype '" + a.dtype + "'");
  }
  {
    std::size_t p = find_value("fortran_order");
    if (h.substr(p, 5) == "False") {
    } else if (h.substr(p, 4) == "True") {
      fail("fortran_order=True is not supported");
    } else {
      fail("fortran_order is not True/False");
    }
  }
  {
    std::size_t p = find_value("shape");
    if (p >= h.size() || h[p] != '(') fail("shape is not a tuple");
    ++p;
    a.shape.clear();
    for (;;) {
      while (p < h.size() && (h[p] == ' ' || h[p] == ',')) ++p;
      if (p >= h.size()) fail("unterminated shape");
      if (h[p] == ')') break;
      std::int64_t v = 0;
      bool any = false;
      while (p < h.size() && h[p] >= '0' && h[p] <= '9') {
        if (v > (INT64_MAX - 9) / 10) fail("dimension too large");
        v = v * 10 + (h[p] - '0');
        ++p;
        any = true;
      }
      if (!any) fail("bad character in shape");
      // 'L' suffix of Python 2 longs is tolerated for old files.
      if (p < h.size() && h[p] == 'L') ++p;
      a.shape.push_back(v);
    }
  }
}
#else
;
#endif
}  // namespace detail

/// Parse .npy bytes (format 1.0, 2.0 or 3.0, C order, plain dtypes). Throws format_error naming
/// `site` on anything else, including a data size that does not match dtype × shape.
FAILBANK_DECL NpyArray npy_decode(std::string_view bytes, const ErrorSite& site = {})
#if FAILBANK_DEFINITIONS
{
  if (bytes.size() < 10 || bytes.substr(0, 6) != detail::kNpyMagic) throw format_error(site, "npy: bad magic (not a .npy file)");
  const auto major = static_cast<unsigned char>(bytes[6]);
  std::size_t header_len = 0;
  std::size_t prefix = 0;
  if (major == 1) {
    header_len = static_cast<unsigned char>(bytes[8]) | (static_cast<std::size_t>(static_cast<unsigned char>(bytes[9])) << 8);
    prefix = 10;
  } else if (major == 2 || major == 3) {
    if (bytes.size() < 12) throw format_error(site, "npy: truncated header length");
    for (int i = 0; i < 4; ++i)
      header_len |= static_cast<std::size_t>(static_cast<unsigned char>(bytes[static_cast<std::size_t>(8 + i)])) << (8 * i);
    prefix = 12;
  } else {
    throw format_error(site, "npy: unsupported format version " + std::to_string(major));
  }
  if (bytes.size() < prefix + header_len) throw format_error(site, "npy: truncated header");
  NpyArray a;
  detail::parse_npy_header(bytes.substr(prefix, header_len), a, site);
  const std::size_t item = detail::npy_itemsize(a.dtype);
  std::size_t count = 1;
  for (auto d : a.shape) {
    if (d != 0 && count > SIZE_MAX / static_cast<std::size_t>(d)) throw format_error(site, "npy: shape overflows");
    count *= static_cast<std::size_t>(d);
  }
  const std::size_t data_size = bytes.size() - prefix - header_len;
  if (count > SIZE_MAX / item || count * item != data_size)
    throw format_error(site, "npy: data has " + std::to_string(data_size) + " bytes, dtype and shape need " +
                                 std::to_string(count * item));
  a.data = std::string(bytes.substr(prefix + header_len));
  return a;
}
#else
;
#endif

}  // namespace failbank::records

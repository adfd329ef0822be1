#pragma once
// A NumPy array as openpi's msgpack_numpy carries it: raw C-order bytes, the dtype string with its
// byte order (numpy's `dtype.str`, e.g. "<f4", ">f8", "|u1") and the shape. Only the plain
// numeric and bool dtypes are accepted; object, void, complex and unknown dtypes are refused,
// because openpi's decoder does not check them (a '|O' array crashes the server).
#include <algorithm>
#include <bit>
#include <cstdint>
#include <cstring>
#include <span>
#include <string>
#include <type_traits>
#include <vector>

#include "failbank/core/error.hpp"

namespace failbank::serve {

/// The element kinds the wire format may carry.
enum class DtypeKind { boolean, int_, uint, float_ };

struct Dtype {
  DtypeKind kind = DtypeKind::float_;
  int itemsize = 8;
  bool big_endian = false;  ///< only meaningful when itemsize > 1
};

/// Parse numpy's dtype.str ("<f4", "|u1", ">i8", "|b1", "=f8"); throws format_error naming
/// `where` for anything the protocol must not carry.
inline Dtype parse_dtype(const std::string& s, const std::string& where = "") {
  auto bad = [&](const char* why) -> Dtype {
    throw format_error(ErrorSite{"", where, "dtype"}, "dtype '" + s + "' " + why);
  };
  if (s.size() >= 2) {  // name the kinds openpi's packer refuses before anything else
    if (s[1] == 'c') return bad("is complex, which the protocol must not carry");
    if (s[1] == 'O') return bad("is object, which the protocol must not carry");
    if (s[1] == 'V') return bad("is void, which the protocol must not carry");
  }
  if (s.size() < 3) return bad("is not a numpy dtype string");
  const char order = s[0];
  if (order != '<' && order != '>' && order != '|' && order != '=') return bad("has no byte-order character");
  int size = 0;
  for (std::size_t i = 2; i < s.size(); ++i) {
    if (s[i] < '0' || s[i] > '9') return bad("has a malformed item size");
    size = size * 10 + (s[i] - '0');
    if (size > 16) return bad("has an unsupported item size");
  }
  Dtype d;
  d.itemsize = size;
  d.big_endian = order == '>';
  switch (s[1]) {
    case 'b': d.kind = DtypeKind::boolean; if (size != 1) return bad("is not a 1-byte bool"); break;
    case 'i': d.kind = DtypeKind::int_; break;
    case 'u': d.kind = DtypeKind::uint; break;
    case 'f': d.kind = DtypeKind::float_; if (size != 4 && size != 8) return bad("is not float32/float64"); break;
    case 'c': return bad("is complex, which the protocol must not carry");
    case 'O': return bad("is object, which the protocol must not carry");
    case 'V': return bad("is void, which the protocol must not carry");
    default: return bad("has an unsupported kind");
  }
  if (d.kind == DtypeKind::int_ || d.kind == DtypeKind::uint)
    if (size != 1 && size != 2 && size != 4 && size != 8) return bad("has an unsupported integer size");
  return d;
}

namespace detail {
template <class T>
constexpr const char* dtype_str() {
  constexpr bool le = std::endian::native == std::endian::little;
  static_assert(std::endian::native == std::endian::little || std::endian::native == std::endian::big);
  if constexpr (std::is_same_v<T, bool>) return "|b1";
  else if constexpr (std::is_same_v<T, std::uint8_t>) return "|u1";
  else if constexpr (std::is_same_v<T, std::int8_t>) return "|i1";
  else if constexpr (std::is_same_v<T, std::uint16_t>) return le ? "<u2" : ">u2";
  else if constexpr (std::is_same_v<T, std::int16_t>) return le ? "<i2" : ">i2";
  else if constexpr (std::is_same_v<T, std::uint32_t>) return le ? "<u4" : ">u4";
  else if constexpr (std::is_same_v<T, std::int32_t>) return le ? "<i4" : ">i4";
  else if constexpr (std::is_same_v<T, std::uint64_t>) return le ? "<u8" : ">u8";
  else if constexpr (std::is_same_v<T, std::int64_t>) return le ? "<i8" : ">i8";
  else if constexpr (std::is_same_v<T, float>) return le ? "<f4" : ">f4";
  else if constexpr (std::is_same_v<T, double>) return le ? "<f8" : ">f8";
  else static_assert(sizeof(T) == 0, "unsupported ndarray element type");
}

inline void load_swapped(unsigned char* dst, const unsigned char* src, int n, bool swap) {
  for (int i = 0; i < n; ++i) dst[i] = swap ? src[n - 1 - i] : src[i];
}
}  // namespace detail

/// One array on the wire.
struct NdArray {
  std::string dtype = "<f8";
  std::vector<std::int64_t> shape;
  std::string data;  ///< raw C-order bytes, exactly numpy's tobytes()

  std::int64_t size() const {
    std::int64_t n = 1;
    for (auto s : shape) n *= s;
    return n;
  }

  /// An array of `values` (native byte order) with `shape`; throws if the sizes disagree.
  template <class T>
  static NdArray from(std::span<const T> values, std::vector<std::int64_t> shape) {
    NdArray a;
    a.dtype = detail::dtype_str<T>();
    a.shape = std::move(shape);
    if (a.size() != static_cast<std::int64_t>(values.size()))
      throw dimension_error(ErrorSite{"", "", "shape"}, "ndarray shape holds " + std::to_string(a.size()) + " elements, data has " +
                                                             std::to_string(values.size()));
    a.data.resize(values.size() * sizeof(T));
    if (!values.empty()) std::memcpy(a.data.data(), values.data(), a.data.size());
    return a;
  }
  template <class T>
  static NdArray from(const std::vector<T>& values, std::vector<std::int64_t> shape) {
    return from(std::span<const T>(values.data(), values.size()), std::move(shape));
  }

  /// Throws format_error (naming `where`) unless dtype is allowed, the shape non-negative and
  /// the byte count equal to size × itemsize.
  Dtype validate(const std::string& where = "") const {
    const Dtype d = parse_dtype(dtype, where);
    for (auto s : shape)
      if (s < 0) throw format_error(ErrorSite{"", where, "shape"}, "negative dimension in ndarray shape");
    const auto want = static_cast<std::uint64_t>(size()) * static_cast<std::uint64_t>(d.itemsize);
    if (want != data.size())
      throw format_error(ErrorSite{"", where, "data"}, "ndarray of dtype " + dtype + " and " + std::to_string(size()) +
                                                           " elements needs " + std::to_string(want) + " bytes, got " +
                                                           std::to_string(data.size()));
    return d;
  }

  /// The elements with exactly dtype T in native order (no conversion); throws if dtype differs.
  template <class T>
  std::vector<T> values(const std::string& where = "") const {
    validate(where);
    if (dtype != detail::dtype_str<T>())
      throw format_error(ErrorSite{"", where, "dtype"}, "ndarray has dtype " + dtype + ", expected " + detail::dtype_str<T>());
    std::vector<T> out(static_cast<std::size_t>(size()));
    if (!out.empty()) std::memcpy(out.data(), data.data(), data.size());
    return out;
  }

  /// Every element converted to double (any accepted dtype, either byte order).
  std::vector<double> to_doubles(const std::string& where = "") const {
    const Dtype d = validate(where);
    const bool swap = d.itemsize > 1 && d.big_endian != (std::endian::native == std::endian::big);
    std::vector<double> out(static_cast<std::size_t>(size()));
    const auto* p = reinterpret_cast<const unsigned char*>(data.data());
    unsigned char buf[8];
    for (std::size_t i = 0; i < out.size(); ++i, p += d.itemsize) {
      detail::load_swapped(buf, p, d.itemsize, swap);
      double v = 0.0;
      switch (d.kind) {
        case DtypeKind::boolean: v = buf[0] != 0 ? 1.0 : 0.0; break;
        case DtypeKind::float_:
          if (d.itemsize == 4) { float f; std::memcpy(&f, buf, 4); v = f; }
          else { std::memcpy(&v, buf, 8); }
          break;
        case DtypeKind::int_: {
          std::int64_t x = 0;
          if (d.itemsize == 1) { std::int8_t y; std::memcpy(&y, buf, 1); x = y; }
          else if (d.itemsize == 2) { std::int16_t y; std::memcpy(&y, buf, 2); x = y; }
          else if (d.itemsize == 4) { std::int32_t y; std::memcpy(&y, buf, 4); x = y; }
          else { std::memcpy(&x, buf, 8); }
          v = static_cast<double>(x);
          break;
        }
        case DtypeKind::uint: {
          std::uint64_t x = 0;
          if (d.itemsize == 1) { x = buf[0]; }
          else if (d.itemsize == 2) { std::uint16_t y; std::memcpy(&y, buf, 2); x = y; }
          else if (d.itemsize == 4) { std::uint32_t y; std::memcpy(&y, buf, 4); x = y; }
          else { std::memcpy(&x, buf, 8); }
          v = static_cast<double>(x);
          break;
        }
      }
      out[i] = v;
    }
    return out;
  }

  friend bool operator==(const NdArray&, const NdArray&) = default;
};

}  // namespace failbank::serve

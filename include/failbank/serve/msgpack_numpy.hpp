#pragma once
// openpi's msgpack encoding of observation and result dicts (openpi-client msgpack_numpy.py):
//   - an ndarray is a map {__ndarray__: true, data: bin(raw C-order bytes), dtype: str, shape: [int]}
//     whose four special keys are msgpack *bin*, not str (sent as str the server sees a plain dict);
//   - a numpy scalar is {__npgeneric__: true, data: <native int/float/bool>, dtype: str};
//   - everything else is plain msgpack (str keys, str/int/float/bool/nil/array/map values).
// Packing writes exactly that; unpacking turns ndarrays into NdArray (keyed by their '/'-joined
// path) and every other value into JSON, refusing what the protocol must not carry.
#include <cstdint>
#include <map>
#include <string>
#include <string_view>
#include <variant>

#include <msgpack.hpp>
#include <nlohmann/json.hpp>

#include "failbank/core/error.hpp"
#include "failbank/serve/ndarray.hpp"

namespace failbank::serve {

/// One value of an observation dict.
using ObsValue = std::variant<NdArray, std::string, double, std::int64_t, bool>;
/// An observation dict as the server's policy sees it (e.g. "observation/image" -> uint8 HWC).
using ObsDict = std::map<std::string, ObsValue>;

/// A decoded result (or metadata) dict: every ndarray by its path ("actions",
/// "policy_timing/x"), everything else as JSON (ndarrays appear there as {"__ndarray__": path}).
struct Decoded {
  std::map<std::string, NdArray> arrays;
  nlohmann::json values = nlohmann::json::object();
};

namespace detail {
inline void pack_key(msgpack::packer<msgpack::sbuffer>& pk, std::string_view k) {
  pk.pack_str(static_cast<std::uint32_t>(k.size()));
  pk.pack_str_body(k.data(), static_cast<std::uint32_t>(k.size()));
}
inline void pack_bin_key(msgpack::packer<msgpack::sbuffer>& pk, std::string_view k) {
  pk.pack_bin(static_cast<std::uint32_t>(k.size()));
  pk.pack_bin_body(k.data(), static_cast<std::uint32_t>(k.size()));
}

inline void pack_ndarray(msgpack::packer<msgpack::sbuffer>& pk, const NdArray& a, const std::string& where) {
  a.validate(where);  // never send what the server's decoder would choke on
  pk.pack_map(4);
  pack_bin_key(pk, "__ndarray__");
  pk.pack_true();
  pack_bin_key(pk, "data");
  pk.pack_bin(static_cast<std::uint32_t>(a.data.size()));
  pk.pack_bin_body(a.data.data(), static_cast<std::uint32_t>(a.data.size()));
  pack_bin_key(pk, "dtype");
  pack_key(pk, a.dtype);
  pack_bin_key(pk, "shape");
  pk.pack_array(static_cast<std::uint32_t>(a.shape.size()));
  for (auto s : a.shape) pk.pack_int64(s);
}

inline std::string key_of(const msgpack::object& k, const std::string& where) {
  switch (k.type) {
    case msgpack::type::STR: return std::string(k.via.str.ptr, k.via.str.size);
    case msgpack::type::BIN: return std::string(k.via.bin.ptr, k.via.bin.size);
    case msgpack::type::POSITIVE_INTEGER: return std::to_string(k.via.u64);
    case msgpack::type::NEGATIVE_INTEGER: return std::to_string(k.via.i64);
    default: throw format_error(ErrorSite{"", where, ""}, "map key of unsupported msgpack type");
  }
}

/// The value under bin key `name` in map `m`, or nullptr.
inline const msgpack::object* bin_field(const msgpack::object& m, std::string_view name) {
  for (std::uint32_t i = 0; i < m.via.map.size; ++i) {
    const auto& k = m.via.map.ptr[i].key;
    if (k.type == msgpack::type::BIN && std::string_view(k.via.bin.ptr, k.via.bin.size) == name) return &m.via.map.ptr[i].val;
  }
  return nullptr;
}

inline NdArray unpack_ndarray(const msgpack::object& m, const std::string& where) {
  const auto* data = bin_field(m, "data");
  const auto* dtype = bin_field(m, "dtype");
  const auto* shape = bin_field(m, "shape");
  if (!data || !dtype || !shape) throw format_error(ErrorSite{"", where, "__ndarray__"}, "ndarray map lacks data, dtype or shape");
  NdArray a;
  if (data->type != msgpack::type::BIN) throw format_error(ErrorSite{"", where, "data"}, "ndarray data is not msgpack bin");
  a.data.assign(data->via.bin.ptr, data->via.bin.size);
  if (dtype->type != msgpack::type::STR) throw format_error(ErrorSite{"", where, "dtype"}, "ndarray dtype is not a string");
  a.dtype.assign(dtype->via.str.ptr, dtype->via.str.size);
  if (shape->type != msgpack::type::ARRAY) throw format_error(ErrorSite{"", where, "shape"}, "ndarray shape is not an array");
  for (std::uint32_t i = 0; i < shape->via.array.size; ++i) {
    const auto& s = shape->via.array.ptr[i];
    if (s.type != msgpack::type::POSITIVE_INTEGER) throw format_error(ErrorSite{"", where, "shape"}, "ndarray shape entry is not a non-negative int");
    a.shape.push_back(static_cast<std::int64_t>(s.via.u64));
  }
  a.validate(where);
  return a;
}

inline nlohmann::json unpack_value(const msgpack::object& o, const std::string& path, Decoded& out) {
  switch (o.type) {
    case msgpack::type::NIL: return nullptr;
    case msgpack::type::BOOLEAN: return o.via.boolean;
    case msgpack::type::POSITIVE_INTEGER: return o.via.u64;
    case msgpack::type::NEGATIVE_INTEGER: return o.via.i64;
    case msgpack::type::FLOAT32:
    case msgpack::type::FLOAT64: return o.via.f64;
    case msgpack::type::STR: return std::string(o.via.str.ptr, o.via.str.size);
    case msgpack::type::BIN: return std::string(o.via.bin.ptr, o.via.bin.size);
    case msgpack::type::ARRAY: {
      nlohmann::json a = nlohmann::json::array();
      for (std::uint32_t i = 0; i < o.via.array.size; ++i)
        a.push_back(unpack_value(o.via.array.ptr[i], path + "/" + std::to_string(i), out));
      return a;
    }
    case msgpack::type::MAP: {
      if (bin_field(o, "__ndarray__")) {
        out.arrays[path] = unpack_ndarray(o, path);
        return {{"__ndarray__", path}};
      }
      if (bin_field(o, "__npgeneric__")) {
        const auto* data = bin_field(o, "data");
        const auto* dtype = bin_field(o, "dtype");
        if (!data || !dtype || dtype->type != msgpack::type::STR)
          throw format_error(ErrorSite{"", path, "__npgeneric__"}, "numpy scalar map lacks data or dtype");
        parse_dtype(std::string(dtype->via.str.ptr, dtype->via.str.size), path);
        return unpack_value(*data, path, out);  // data is a native msgpack scalar, not bytes
      }
      nlohmann::json m = nlohmann::json::object();
      for (std::uint32_t i = 0; i < o.via.map.size; ++i) {
        const std::string k = key_of(o.via.map.ptr[i].key, path);
        m[k] = unpack_value(o.via.map.ptr[i].val, path.empty() ? k : path + "/" + k, out);
      }
      return m;
    }
    default: throw format_error(ErrorSite{"", path, ""}, "msgpack extension types are not part of the protocol");
  }
}
}  // namespace detail

/// msgpack(obs) with openpi's ndarray encoding, into `buf` (cleared first; its capacity is kept,
/// so a caller that reuses it allocates nothing per request once it has grown).
inline void pack_obs_into(const ObsDict& obs, msgpack::sbuffer& buf) {
  buf.clear();
  msgpack::packer<msgpack::sbuffer> pk(&buf);
  pk.pack_map(static_cast<std::uint32_t>(obs.size()));
  for (const auto& entry : obs) {  // not a structured binding: clang 14 cannot capture one (P1091)
    const std::string& k = entry.first;
    detail::pack_key(pk, k);
    std::visit(
        [&](const auto& x) {
          using T = std::decay_t<decltype(x)>;
          if constexpr (std::is_same_v<T, NdArray>) detail::pack_ndarray(pk, x, k);
          else if constexpr (std::is_same_v<T, std::string>) detail::pack_key(pk, x);
          else if constexpr (std::is_same_v<T, double>) pk.pack_double(x);
          else if constexpr (std::is_same_v<T, std::int64_t>) pk.pack_int64(x);
          else if constexpr (std::is_same_v<T, bool>) { if (x) pk.pack_true(); else pk.pack_false(); }
        },
        entry.second);
  }
}

/// msgpack(obs) with openpi's ndarray encoding.
inline std::string pack_obs(const ObsDict& obs) {
  msgpack::sbuffer buf;
  pack_obs_into(obs, buf);
  return std::string(buf.data(), buf.size());
}

/// Decode one frame; the top level must be a map. Throws format_error on malformed msgpack.
inline Decoded unpack_dict(std::string_view bytes) {
  msgpack::object_handle oh;
  try {
    oh = msgpack::unpack(bytes.data(), bytes.size());
  } catch (const std::exception& e) {
    throw format_error(std::string("malformed msgpack frame (") + std::to_string(bytes.size()) + " bytes): " + e.what());
  }
  const msgpack::object& o = oh.get();
  if (o.type != msgpack::type::MAP) throw format_error("msgpack frame is not a map");
  Decoded d;
  d.values = detail::unpack_value(o, "", d);
  return d;
}

}  // namespace failbank::serve

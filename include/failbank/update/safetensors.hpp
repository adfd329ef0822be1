#pragma once
// Minimal safetensors reader/writer (https://github.com/huggingface/safetensors, format section):
//   [8 bytes: little-endian u64 N] [N bytes: JSON header, space-padded] [raw little-endian tensors]
// header = { "<name>": {"dtype": "F32"|"F64", "shape": [..], "data_offsets": [begin, end]}, …,
//            "__metadata__": {"key": "string", …} }, offsets relative to the data area, tensors in
// C (row-major) order. Python reads these files with `safetensors`, or with struct/json + numpy.
// Policy weights and LoRA adapters are stored this way. The reader validates everything before
// it trusts it and names the file, tensor and field in each error; writes go to a temporary file
// that is renamed over the target, so a crash never leaves a half-written file under the name.
#include <nlohmann/json.hpp>

#include <algorithm>
#include <bit>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <string>
#include <string_view>
#include <vector>

#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"
#include "failbank/records/file_io.hpp"

namespace failbank::update {

static_assert(std::endian::native == std::endian::little, "safetensors I/O assumes a little-endian host");

enum class Dtype { f32, f64 };

inline const char* dtype_name(Dtype d) { return d == Dtype::f32 ? "F32" : "F64"; }
inline std::size_t dtype_size(Dtype d) { return d == Dtype::f32 ? 4 : 8; }

/// One tensor; `values` in C order (last index fastest), held as double whatever the dtype.
struct Tensor {
  std::string name;
  Dtype dtype = Dtype::f64;
  std::vector<std::int64_t> shape;
  std::vector<double> values;

  /// Number of elements; invalid_argument (naming the tensor) for a negative extent or a product
  /// that overflows std::size_t (an unchecked product wraps: [2^32, 2^32] would claim 0 elements).
  std::size_t numel() const;
};

namespace detail {
/// prod(shape) · elem_size, or false if an extent is negative or the product overflows size_t.
inline bool checked_nbytes(const std::vector<std::int64_t>& shape, std::size_t elem_size, std::size_t& out) {
  std::size_t n = elem_size;
  for (auto s : shape) {
    if (s < 0) return false;
    if (__builtin_mul_overflow(n, static_cast<std::size_t>(s), &n)) return false;
  }
  out = n;
  return true;
}
}  // namespace detail

inline std::size_t Tensor::numel() const {
  std::size_t n = 0;
  if (!detail::checked_nbytes(shape, 1, n))
    throw invalid_argument(ErrorSite{"", name, "shape"}, "extents are negative or their product overflows");
  return n;
}

struct SafetensorsFile {
  std::string path;
  std::map<std::string, Tensor> tensors;
  std::map<std::string, std::string> metadata;

  /// The tensor `name` with exactly this shape (and dtype, if given); format_error otherwise.
  const Tensor& expect(const std::string& name, const std::vector<std::int64_t>& shape) const {
    const auto it = tensors.find(name);
    if (it == tensors.end()) throw format_error(ErrorSite{path, name, ""}, "tensor is missing");
    if (it->second.shape != shape) {
      std::string want = nlohmann::json(shape).dump(), got = nlohmann::json(it->second.shape).dump();
      throw format_error(ErrorSite{path, name, "shape"}, "expected " + want + ", found " + got);
    }
    return it->second;
  }
  const Tensor& expect(const std::string& name, const std::vector<std::int64_t>& shape, Dtype dtype) const {
    const Tensor& t = expect(name, shape);
    if (t.dtype != dtype)
      throw format_error(ErrorSite{path, name, "dtype"},
                         std::string("expected ") + dtype_name(dtype) + ", found " + dtype_name(t.dtype));
    return t;
  }
  /// A metadata string; format_error naming the key if it is absent.
  const std::string& meta(const std::string& key) const {
    const auto it = metadata.find(key);
    if (it == metadata.end()) throw format_error(ErrorSite{path, "__metadata__", key}, "metadata key is missing");
    return it->second;
  }
};

namespace detail {
/// Adapter checkpoints and metrics are replaced atomically and durably by the records layer's
/// writer: a unique O_EXCL temp name (concurrent writers never share one), fsync, rename, directory
/// fsync, and no temp file left behind on failure.
inline void write_file_atomic(const std::filesystem::path& path, const std::string& bytes) {
  records::detail::atomic_write_file(path, bytes, true);
}
}  // namespace detail

/// Write tensors (sorted by name, contiguous) and string metadata; atomic.
FAILBANK_DECL void write_safetensors(const std::filesystem::path& path, const std::vector<Tensor>& tensors,
                                     const std::map<std::string, std::string>& metadata = {})
#if FAILBANK_DEFINITIONS
{
  std::vector<const Tensor*> order;
  for (const auto& t : tensors) {
    if (t.name.empty() || t.name == "__metadata__")
      throw invalid_argument(ErrorSite{path.string(), t.name, "name"}, "invalid tensor name");
    for (auto s : t.shape)
      if (s < 0) throw invalid_argument(ErrorSite{path.string(), t.name, "shape"}, "negative extent");
    if (std::size_t nb = 0; !detail::checked_nbytes(t.shape, dtype_size(t.dtype), nb))
      throw invalid_argument(ErrorSite{path.string(), t.name, "shape"}, "byte size overflows");
    if (t.values.size() != t.numel())
      throw dimension_error(ErrorSite{path.string(), t.name, "values"}, "value count does not match the shape");
    order.push_back(&t);
  }
  std::sort(order.begin(), order.end(), [](const Tensor* a, const Tensor* b) { return a->name < b->name; });
  for (std::size_t i = 1; i < order.size(); ++i)
    if (order[i]->name == order[i - 1]->name)
      throw invalid_argument(ErrorSite{path.string(), order[i]->name, "name"}, "duplicate tensor name");

  nlohmann::json header = nlohmann::json::object();
  std::size_t offset = 0;
  for (const Tensor* t : order) {
    const std::size_t nbytes = t->numel() * dtype_size(t->dtype);
    header[t->name] = {{"dtype", dtype_name(t->dtype)}, {"shape", t->shape}, {"data_offsets", {offset, offset + nbytes}}};
    offset += nbytes;
  }
  if (!metadata.empty()) header["__metadata__"] = metadata;
  std::string head = header.dump();
  while ((head.size() % 8) != 0) head.push_back(' ');  // keeps the data area 8-byte aligned

  std::string bytes;
  bytes.resize(8 + head.size() + offset);
  const std::uint64_t n = head.size();
  std::memcpy(bytes.data(), &n, 8);
  std::memcpy(bytes.data() + 8, head.data(), head.size());
  char* data = bytes.data() + 8 + head.size();
  for (const Tensor* t : order) {
    if (t->values.empty()) continue;  // zero-element tensor: no bytes (and memcpy from null is UB)
    if (t->dtype == Dtype::f64) {
      std::memcpy(data, t->values.data(), t->values.size() * 8);
      data += t->values.size() * 8;
    } else {
      for (double v : t->values) {
        const float f = static_cast<float>(v);
        std::memcpy(data, &f, 4);
        data += 4;
      }
    }
  }
  detail::write_file_atomic(path, bytes);
}
#else
;
#endif

/// Validate and decode the bytes of a safetensors file holding F32/F64 tensors; `file` names it
/// in errors. Only failbank::format_error leaves it for bad bytes (tests/fuzz fuzzes this).
FAILBANK_DECL SafetensorsFile parse_safetensors(std::string_view bytes, const std::string& file)
#if FAILBANK_DEFINITIONS
{
  if (bytes.size() < 8) throw format_error(ErrorSite{file, "", "header_length"}, "file shorter than the 8-byte header length");
  std::uint64_t n = 0;
  std::memcpy(&n, bytes.data(), 8);
  if (n > bytes.size() - 8)
    throw format_error(ErrorSite{file, "", "header_length"},
                       "header length " + std::to_string(n) + " exceeds the file size " + std::to_string(bytes.size()));
  nlohmann::json header;
  try {
    header = nlohmann::json::parse(bytes.begin() + 8, bytes.begin() + 8 + static_cast<std::ptrdiff_t>(n));
  } catch (const nlohmann::json::exception& e) {
    throw format_error(ErrorSite{file, "", "header"}, std::string("header is not valid JSON: ") + e.what());
  }
  if (!header.is_object()) throw format_error(ErrorSite{file, "", "header"}, "header is not a JSON object");
  const std::size_t data_size = bytes.size() - 8 - static_cast<std::size_t>(n);
  const char* data = bytes.data() + 8 + n;

  SafetensorsFile out;
  out.path = file;
  std::vector<std::pair<std::uint64_t, std::uint64_t>> spans;
  for (auto it = header.begin(); it != header.end(); ++it) {
    const std::string& name = it.key();
    const auto& entry = it.value();
    if (name == "__metadata__") {
      if (!entry.is_object()) throw format_error(ErrorSite{file, name, ""}, "metadata is not an object");
      for (auto m = entry.begin(); m != entry.end(); ++m) {
        if (!m.value().is_string()) throw format_error(ErrorSite{file, name, m.key()}, "metadata value is not a string");
        out.metadata[m.key()] = m.value().get<std::string>();
      }
      continue;
    }
    if (!entry.is_object()) throw format_error(ErrorSite{file, name, ""}, "tensor entry is not an object");
    Tensor t;
    t.name = name;
    if (!entry.contains("dtype") || !entry["dtype"].is_string())
      throw format_error(ErrorSite{file, name, "dtype"}, "missing or not a string");
    const std::string dt = entry["dtype"].get<std::string>();
    if (dt == "F32") t.dtype = Dtype::f32;
    else if (dt == "F64") t.dtype = Dtype::f64;
    else throw format_error(ErrorSite{file, name, "dtype"}, "unsupported dtype '" + dt + "' (F32 or F64 expected)");
    if (!entry.contains("shape") || !entry["shape"].is_array())
      throw format_error(ErrorSite{file, name, "shape"}, "missing or not an array");
    for (const auto& s : entry["shape"]) {
      if (!s.is_number_integer() || s.get<std::int64_t>() < 0)
        throw format_error(ErrorSite{file, name, "shape"}, "extents must be non-negative integers");
      t.shape.push_back(s.get<std::int64_t>());
    }
    if (!entry.contains("data_offsets") || !entry["data_offsets"].is_array() || entry["data_offsets"].size() != 2 ||
        !entry["data_offsets"][0].is_number_unsigned() || !entry["data_offsets"][1].is_number_unsigned())
      throw format_error(ErrorSite{file, name, "data_offsets"}, "must be two non-negative integers");
    const auto begin = entry["data_offsets"][0].get<std::uint64_t>();
    const auto end = entry["data_offsets"][1].get<std::uint64_t>();
    if (begin > end || end > data_size)
      throw format_error(ErrorSite{file, name, "data_offsets"},
                         "[" + std::to_string(begin) + ", " + std::to_string(end) + "] lies outside the data area of " +
                             std::to_string(data_size) + " bytes");
    // Checked product: an unchecked one wraps ([2^32, 2^32] F32 claimed 0 bytes and was accepted).
    std::size_t nbytes = 0;
    if (!detail::checked_nbytes(t.shape, dtype_size(t.dtype), nbytes))
      throw format_error(ErrorSite{file, name, "shape"}, "element count overflows");
    if (end - begin != nbytes)
      throw format_error(ErrorSite{file, name, "data_offsets"},
                         "byte length " + std::to_string(end - begin) + " does not match shape and dtype (" +
                             std::to_string(nbytes) + " bytes)");
    t.values.resize(nbytes / dtype_size(t.dtype));
    if (t.dtype == Dtype::f64) {
      if (!t.values.empty()) std::memcpy(t.values.data(), data + begin, t.values.size() * 8);
    } else {
      for (std::size_t i = 0; i < t.values.size(); ++i) {
        float f;
        std::memcpy(&f, data + begin + 4 * i, 4);
        t.values[i] = static_cast<double>(f);
      }
    }
    spans.emplace_back(begin, end);
    out.tensors.emplace(name, std::move(t));
  }
  // The spec requires the tensors to tile the data area exactly: no overlap, no holes.
  std::sort(spans.begin(), spans.end());
  std::uint64_t cursor = 0;
  for (const auto& [b, e] : spans) {
    if (b != cursor) throw format_error(ErrorSite{file, "", "data_offsets"}, "tensors overlap or leave a hole in the data area");
    cursor = e;
  }
  if (cursor != data_size) throw format_error(ErrorSite{file, "", "data_offsets"}, "trailing bytes after the last tensor");
  return out;
}
#else
;
#endif

/// Read and validate a safetensors file holding F32/F64 tensors.
inline SafetensorsFile read_safetensors(const std::filesystem::path& path) {
  const std::string file = path.string();
  std::ifstream in(path, std::ios::binary);
  if (!in) throw io_error(ErrorSite{file, "", ""}, "cannot open for reading");
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  return parse_safetensors(bytes, file);
}

}  // namespace failbank::update

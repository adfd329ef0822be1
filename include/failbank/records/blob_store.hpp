#pragma once
// The content-addressed blob store blobs/<sha[:2]>/<sha256>.npy (reference-implementation.md §3.1).
//
// A blob's name is the SHA-256 of its file bytes, so two writers storing the same array write the
// same bytes under the same name. A reference's `nbytes` is the array's data bytes (numpy's
// `value.nbytes`, what the release's records/blobs.py writes); stores written by this library
// before that change hold the .npy file size there. Readers accept both meanings, decided by the
// blob's .npy header (detail::nbytes_matches): the two can never coincide, since the header is
// at least 64 bytes. A writer never writes the final name directly: it writes a temp
// file beside it, fsyncs, then link(2)s it to the final name. link fails with EEXIST instead of
// overwriting, so concurrent writers (threads or processes) never clash and a reader never sees a
// half-written blob; the loser just removes its temp file.
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <filesystem>
#include <optional>
#include <string>
#include <string_view>

#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"
#include "failbank/records/file_io.hpp"
#include "failbank/records/npy.hpp"
#include "failbank/records/schema.hpp"
#include "failbank/records/sha256.hpp"

namespace failbank::records {

namespace detail {
/// Data bytes of an encoded .npy blob (file size minus magic, length field and header), or
/// nullopt when `bytes` does not start like a .npy file.
inline std::optional<std::size_t> npy_data_bytes(std::string_view bytes) {
  if (bytes.size() < 10 || bytes.substr(0, 6) != kNpyMagic) return std::nullopt;
  const auto major = static_cast<unsigned char>(bytes[6]);
  std::size_t header_len = 0, prefix = 0;
  if (major == 1) {
    header_len = static_cast<unsigned char>(bytes[8]) | (static_cast<std::size_t>(static_cast<unsigned char>(bytes[9])) << 8);
    prefix = 10;
  } else if ((major == 2 || major == 3) && bytes.size() >= 12) {
    for (int i = 0; i < 4; ++i)
      header_len |= static_cast<std::size_t>(static_cast<unsigned char>(bytes[static_cast<std::size_t>(8 + i)])) << (8 * i);
    prefix = 12;
  } else {
    return std::nullopt;
  }
  if (bytes.size() < prefix + header_len) return std::nullopt;
  return bytes.size() - prefix - header_len;
}

/// True when a reference's nbytes fits the blob: the array's data bytes (the release's meaning,
/// written since schema-v1 interop) or the whole file's size (this library's older stores).
inline bool nbytes_matches(std::int64_t nbytes, std::string_view bytes) {
  if (nbytes == static_cast<std::int64_t>(bytes.size())) return true;
  const auto data = npy_data_bytes(bytes);
  return data && nbytes == static_cast<std::int64_t>(*data);
}
}  // namespace detail

struct BlobStoreOptions {
  /// fsync each new blob and its shard directory before returning (so an episode's COMPLETE can
  /// never be durable while a blob it references is not). Off only for throwaway stores.
  bool durable = true;
};

class BlobStore {
 public:
  /// `blobs_dir` is <record_root>/blobs; it is created on the first put.
  explicit BlobStore(std::filesystem::path blobs_dir, BlobStoreOptions options = {})
      : dir_(std::move(blobs_dir)), options_(options) {}

  const std::filesystem::path& dir() const noexcept { return dir_; }

  /// "ab/abcdef….npy", relative to blobs/.
  static std::string relative_path(std::string_view sha) {
    return std::string(sha.substr(0, 2)) + "/" + std::string(sha) + ".npy";
  }
  std::filesystem::path path_of(std::string_view sha) const { return dir_ / relative_path(sha); }

  /// Store an array; returns its reference. Idempotent: storing equal arrays twice stores one file.
  BlobRef put(const NpyArray& a) { return put_encoded(npy_encode(a), a.dtype, a.shape); }

  /// Store already-encoded .npy bytes (whose dtype/shape the caller states for the reference).
  /// The reference's nbytes is the data size the header announces (numpy's `nbytes`).
  FAILBANK_DECL BlobRef put_encoded(std::string_view npy_bytes, std::string dtype, std::vector<std::int64_t> shape);

  /// Check that a referenced blob exists with the right size and SHA-256. Returns "" when good,
  /// else the reason (the store is only read).
  /// `file_size` / `data_size`, when given, receive the verified blob's sizes.
  std::string check(const BlobRef& ref, std::int64_t* file_size = nullptr, std::int64_t* data_size = nullptr) const {
    if (!is_lower_hex(ref.sha256, 64)) return "blob reference has a malformed sha256 '" + ref.sha256 + "'";
    if (ref.path != relative_path(ref.sha256)) return "blob path '" + ref.path + "' does not match its sha256";
    const std::filesystem::path p = dir_ / ref.path;
    std::string bytes;
    try {
      bytes = detail::read_file(p);
    } catch (const io_error& e) {
      return std::string("blob missing or unreadable: ") + e.what();
    }
    if (!detail::nbytes_matches(ref.nbytes, bytes))
      return "blob " + p.string() + " has " + std::to_string(detail::npy_data_bytes(bytes).value_or(0)) + " data bytes (" +
             std::to_string(bytes.size()) + " file bytes), reference nbytes says " + std::to_string(ref.nbytes);
    if (sha256_hex(bytes) != ref.sha256) return "blob " + p.string() + " fails its sha256 check";
    if (file_size) *file_size = static_cast<std::int64_t>(bytes.size());
    if (data_size) *data_size = static_cast<std::int64_t>(detail::npy_data_bytes(bytes).value_or(0));
    return {};
  }

  /// Whether check(ref) would return "" (the blob is there, with the right size and SHA-256),
  /// without its message: for a pass that checks many blobs and takes check() for the reason
  /// of a refusal. `dir_fd` is this store's directory opened by open_dir() (or -1: by path);
  /// `buf` is the caller's reused buffer. Opening relative to the directory saves the walk of
  /// its path for every blob, and the reused buffer an allocation (admit checks ~6,600 blobs
  /// on the 180k store; benchmarks/admit/RESULTS.md, issue 13 session 10).
  bool ok(const BlobRef& ref, int dir_fd, detail::ByteBuffer& buf) const {
    if (!is_lower_hex(ref.sha256, 64) || ref.path != relative_path(ref.sha256)) return false;
    const int fd = dir_fd >= 0 ? ::openat(dir_fd, ref.path.c_str(), O_RDONLY | O_CLOEXEC)
                               : ::open((dir_ / ref.path).c_str(), O_RDONLY | O_CLOEXEC);
    if (fd < 0) return false;
    buf.clear();
    buf.reserve(std::size_t{1} << 16);
    bool good = true;
    for (;;) {
      if (buf.size() == buf.capacity()) buf.reserve(buf.capacity() * 2);
      const ssize_t n = ::read(fd, buf.data() + buf.size(), buf.capacity() - buf.size());
      if (n < 0) {
        if (errno == EINTR) continue;
        good = false;
        break;
      }
      if (n == 0) break;
      buf.resize_uninitialized(buf.size() + static_cast<std::size_t>(n));
    }
    ::close(fd);
    if (!good || !detail::nbytes_matches(ref.nbytes, buf.view())) return false;
    unsigned char d[32];
    detail::sha256_raw(buf.data(), buf.size(), d);
    char hex[64];
    detail::to_hex(d, 32, hex);
    return std::string_view(hex, 64) == ref.sha256;
  }
  /// This store's directory for ok(): a descriptor the caller closes, or -1 (ok() then opens
  /// each blob by its whole path).
  int open_dir() const { return ::open(dir_.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC); }

  /// An Optional reference (nominal_action_chunk_ref may be null in the release's schema): a null
  /// one is a format_error, since the caller needs the array.
  NpyArray get(const std::optional<BlobRef>& ref) const {
    if (!ref) throw format_error(ErrorSite{dir_.string(), "", ""}, "the blob reference is null (no array was recorded)");
    return get(*ref);
  }

  /// Load and verify a blob; throws format_error/io_error naming the blob's path.
  FAILBANK_DECL NpyArray get(const BlobRef& ref) const;

 private:
  std::filesystem::path dir_;
  BlobStoreOptions options_;
};

#if FAILBANK_DEFINITIONS
FAILBANK_DECL BlobRef BlobStore::put_encoded(std::string_view npy_bytes, std::string dtype, std::vector<std::int64_t> shape) {
  const auto data_bytes = detail::npy_data_bytes(npy_bytes);
  if (!data_bytes) throw invalid_argument(ErrorSite{"", "", keys::nbytes}, "BlobStore::put_encoded: bytes are not a .npy file");
  BlobRef ref;
  ref.kind = "npy";
  ref.sha256 = sha256_hex(npy_bytes);
  ref.path = relative_path(ref.sha256);
  ref.dtype = std::move(dtype);
  ref.shape = std::move(shape);
  ref.nbytes = static_cast<std::int64_t>(*data_bytes);
  const std::filesystem::path final_path = dir_ / ref.path;
  struct stat st {};
  if (::stat(final_path.c_str(), &st) == 0) {
    if (static_cast<std::size_t>(st.st_size) != npy_bytes.size())
      throw format_error(ErrorSite{final_path.string(), "", ""},
                         "existing blob has " + std::to_string(st.st_size) + " bytes, its content needs " +
                             std::to_string(npy_bytes.size()) + " (corrupt store; not overwriting)");
    return ref;  // already stored (content addressing: same name, same bytes)
  }
  const std::filesystem::path shard = final_path.parent_path();
  detail::make_dirs(shard);
  const std::filesystem::path tmp = shard / (".tmp-" + ref.sha256.substr(0, 8) + "-" + detail::unique_suffix());
  detail::write_new_file(tmp, npy_bytes, options_.durable);
  const int rc = ::link(tmp.c_str(), final_path.c_str());
  const int e = errno;
  ::unlink(tmp.c_str());
  if (rc != 0 && e != EEXIST) detail::throw_io(final_path, "cannot link blob into place", e);
  if (rc == 0 && options_.durable) detail::fsync_dir(shard);
  return ref;
}

FAILBANK_DECL NpyArray BlobStore::get(const BlobRef& ref) const {
  if (!is_lower_hex(ref.sha256, 64) || ref.path != relative_path(ref.sha256))
    throw format_error(ErrorSite{(dir_ / ref.path).string(), "", keys::sha256}, "malformed blob reference");
  const std::filesystem::path p = dir_ / ref.path;
  const std::string bytes = detail::read_file(p);
  const ErrorSite site{p.string(), "", ""};
  if (!detail::nbytes_matches(ref.nbytes, bytes))
    throw format_error(ErrorSite{p.string(), "", keys::nbytes},
                       "reference nbytes " + std::to_string(ref.nbytes) + " is neither the blob's data bytes (" +
                           std::to_string(detail::npy_data_bytes(bytes).value_or(0)) + ") nor its file size (" +
                           std::to_string(bytes.size()) + ")");
  if (sha256_hex(bytes) != ref.sha256) throw format_error(site, "blob fails its sha256 check");
  return npy_decode(bytes, site);
}
#endif

}  // namespace failbank::records

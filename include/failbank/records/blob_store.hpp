#pragma once
// The content-addressed blob store blobs/<sha[:2]>/<sha256>.npy (reference-implementation.md §3.1).
//
// A blob's name is the SHA-256 of its file bytes, so two writers storing the same array write the
// same bytes under the same name. A writer never writes the final name directly: it writes a temp
// file beside it, fsyncs, then link(2)s it to the final name. link fails with EEXIST instead of
// overwriting, so concurrent writers (threads or processes) never clash and a reader never sees a
// half-written blob; the loser just removes its temp file.
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <filesystem>
#include <string>
#include <string_view>

#include "failbank/core/error.hpp"
#include "failbank/records/file_io.hpp"
#include "failbank/records/npy.hpp"
#include "failbank/records/schema.hpp"
#include "failbank/records/sha256.hpp"

namespace failbank::records {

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
  BlobRef put_encoded(std::string_view npy_bytes, std::string dtype, std::vector<std::int64_t> shape) {
    BlobRef ref;
    ref.kind = "npy";
    ref.sha256 = sha256_hex(npy_bytes);
    ref.path = relative_path(ref.sha256);
    ref.dtype = std::move(dtype);
    ref.shape = std::move(shape);
    ref.nbytes = static_cast<std::int64_t>(npy_bytes.size());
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

  /// Check that a referenced blob exists with the right size and SHA-256. Returns "" when good,
  /// else the reason (the store is only read).
  std::string check(const BlobRef& ref) const {
    if (!is_lower_hex(ref.sha256, 64)) return "blob reference has a malformed sha256 '" + ref.sha256 + "'";
    if (ref.path != relative_path(ref.sha256)) return "blob path '" + ref.path + "' does not match its sha256";
    const std::filesystem::path p = dir_ / ref.path;
    std::string bytes;
    try {
      bytes = detail::read_file(p);
    } catch (const io_error& e) {
      return std::string("blob missing or unreadable: ") + e.what();
    }
    if (static_cast<std::int64_t>(bytes.size()) != ref.nbytes)
      return "blob " + p.string() + " has " + std::to_string(bytes.size()) + " bytes, reference says " + std::to_string(ref.nbytes);
    if (sha256_hex(bytes) != ref.sha256) return "blob " + p.string() + " fails its sha256 check";
    return {};
  }

  /// Load and verify a blob; throws format_error/io_error naming the blob's path.
  NpyArray get(const BlobRef& ref) const {
    if (!is_lower_hex(ref.sha256, 64) || ref.path != relative_path(ref.sha256))
      throw format_error(ErrorSite{(dir_ / ref.path).string(), "", keys::sha256}, "malformed blob reference");
    const std::filesystem::path p = dir_ / ref.path;
    const std::string bytes = detail::read_file(p);
    const ErrorSite site{p.string(), "", ""};
    if (static_cast<std::int64_t>(bytes.size()) != ref.nbytes)
      throw format_error(site, "blob size " + std::to_string(bytes.size()) + " != reference nbytes " + std::to_string(ref.nbytes));
    if (sha256_hex(bytes) != ref.sha256) throw format_error(site, "blob fails its sha256 check");
    return npy_decode(bytes, site);
  }

 private:
  std::filesystem::path dir_;
  BlobStoreOptions options_;
};

}  // namespace failbank::records

#pragma once
// A JSONL file assembled from blocks at known offsets: the parallel store pipeline computes each
// episode's lines on any worker thread, gives the blocks their file offsets in episode order
// (reserve, under the caller's lock), and then every worker writes its own blocks with pwrite at
// the same time. The bytes are those of writing the blocks one after the other, whatever the
// thread count. Like AtomicLineWriter, the file is built as `<dir>/.<name>.tmp-<unique>` and
// renamed into place by commit(), so a reader never sees a half-written fold file.
#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cstdint>
#include <filesystem>
#include <string>
#include <string_view>

#include "failbank/core/error.hpp"
#include "failbank/records/file_io.hpp"

namespace failbank::admit {

class BlockFile {
 public:
  explicit BlockFile(std::filesystem::path path) : path_(std::move(path)) {
    const std::filesystem::path dir = path_.parent_path().empty() ? std::filesystem::path(".") : path_.parent_path();
    records::detail::make_dirs(dir);
    tmp_ = dir / ("." + path_.filename().string() + ".tmp-" + records::detail::unique_suffix());
    fd_ = ::open(tmp_.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666);
    if (fd_ < 0) records::detail::throw_io(tmp_, "cannot create temp file", errno);
  }
  BlockFile(const BlockFile&) = delete;
  BlockFile& operator=(const BlockFile&) = delete;
  ~BlockFile() {
    if (fd_ >= 0) {
      ::close(fd_);
      ::unlink(tmp_.c_str());
    }
  }

  /// Claim the next `n` bytes of the file; returns their offset. Not thread-safe: call it in
  /// output order (the pipeline holds its ordering lock).
  std::uint64_t reserve(std::size_t n) {
    const std::uint64_t at = size_;
    size_ += n;
    ahead_.before(fd_, size_);  // disk blocks ahead of the writes (records::detail::WriteAhead)
    return at;
  }

  /// Write `bytes` at `offset` (a range claimed by reserve). Safe from several threads at once.
  void write_at(std::uint64_t offset, std::string_view bytes) const {
    const char* p = bytes.data();
    std::size_t left = bytes.size();
    while (left > 0) {
      const ssize_t n = ::pwrite(fd_, p, left, static_cast<off_t>(offset));
      if (n < 0) {
        if (errno == EINTR) continue;
        records::detail::throw_io(tmp_, "write failed", errno);
      }
      p += n;
      left -= static_cast<std::size_t>(n);
      offset += static_cast<std::uint64_t>(n);
    }
  }

  std::uint64_t size() const noexcept { return size_; }
  const std::filesystem::path& path() const noexcept { return path_; }

  /// Close (fsync first if durable) and rename into place.
  void commit(bool durable = false) {
    ahead_.trim(fd_, size_);
    if (durable) records::detail::fsync_fd(fd_, tmp_);
    const int fd = fd_;
    fd_ = -1;
    if (::close(fd) != 0) {
      ::unlink(tmp_.c_str());
      throw io_error(ErrorSite{tmp_.string(), "", ""}, "close failed");
    }
    if (::rename(tmp_.c_str(), path_.c_str()) != 0) {
      const int e = errno;
      ::unlink(tmp_.c_str());
      records::detail::throw_io(path_, "rename failed", e);
    }
  }

 private:
  std::filesystem::path path_, tmp_;
  int fd_ = -1;
  std::uint64_t size_ = 0;
  records::detail::WriteAhead ahead_;
};

}  // namespace failbank::admit

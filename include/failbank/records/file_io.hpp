#pragma once
// POSIX file helpers the store is built on: whole-file reads, durable writes (fsync of the file
// and of its directory, so a rename or link survives a power cut), atomic replace (temp + rename)
// and names for temp files that never collide across threads or processes.
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cstdint>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <functional>
#include <memory>
#include <string>
#include <string_view>
#include <thread>

#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"

namespace failbank::records::detail {

namespace fs = std::filesystem;

inline std::string errno_text(int e) { return std::strerror(e); }

[[noreturn]] inline void throw_io(const fs::path& p, std::string_view what, int e) {
  throw io_error(ErrorSite{p.string(), "", ""}, std::string(what) + ": " + errno_text(e));
}

/// Read a whole file. Throws io_error naming the path.
FAILBANK_DECL std::string read_file(const fs::path& p)
#if FAILBANK_DEFINITIONS
{
  const int fd = ::open(p.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) throw_io(p, "cannot open for reading", errno);
  std::string out;
  struct stat st {};
  if (::fstat(fd, &st) == 0 && st.st_size > 0) out.reserve(static_cast<std::size_t>(st.st_size));
  char buf[1 << 16];
  for (;;) {
    const ssize_t n = ::read(fd, buf, sizeof(buf));
    if (n < 0) {
      if (errno == EINTR) continue;
      const int e = errno;
      ::close(fd);
      throw_io(p, "read failed", e);
    }
    if (n == 0) break;
    out.append(buf, static_cast<std::size_t>(n));
  }
  ::close(fd);
  return out;
}
#else
;
#endif

/// A growable byte buffer whose growth does not zero-fill (std::string::resize would write every
/// byte once more before read(2) overwrites it). Reused across files by the store reader, so a
/// 1M-record pass does not map and fault in fresh pages for every episode.
class ByteBuffer {
 public:
  char* data() noexcept { return data_.get(); }
  const char* data() const noexcept { return data_.get(); }
  std::size_t size() const noexcept { return size_; }
  std::string_view view() const noexcept { return {data_.get(), size_}; }
  void clear() noexcept { size_ = 0; }
  /// Make room for `n` bytes in total, keeping the first size() bytes.
  void reserve(std::size_t n) {
    if (n <= cap_) return;
    const std::size_t cap = std::max(n, cap_ + cap_ / 2);
    std::unique_ptr<char[]> d(new char[cap]);
    if (size_) std::memcpy(d.get(), data_.get(), size_);
    data_ = std::move(d);
    cap_ = cap;
  }
  void resize_uninitialized(std::size_t n) {
    reserve(n);
    size_ = n;
  }
  std::size_t capacity() const noexcept { return cap_; }

 private:
  std::unique_ptr<char[]> data_;
  std::size_t size_ = 0;
  std::size_t cap_ = 0;
};

/// Read a whole file into `out` (replacing its contents) with one read(2) per call in the common
/// case: the size comes from fstat and the loop only continues if the file turns out longer.
/// Throws io_error naming the path.
FAILBANK_DECL void read_file_into(const fs::path& p, ByteBuffer& out)
#if FAILBANK_DEFINITIONS
{
  const int fd = ::open(p.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) throw_io(p, "cannot open for reading", errno);
  struct stat st {};
  std::size_t want = 1 << 16;
  if (::fstat(fd, &st) == 0 && st.st_size >= 0) want = static_cast<std::size_t>(st.st_size) + 1;  // +1 sees EOF
  out.clear();
  out.reserve(want);
  for (;;) {
    if (out.size() == out.capacity()) out.reserve(out.capacity() * 2);
    const ssize_t n = ::read(fd, out.data() + out.size(), out.capacity() - out.size());
    if (n < 0) {
      if (errno == EINTR) continue;
      const int e = errno;
      ::close(fd);
      throw_io(p, "read failed", e);
    }
    if (n == 0) break;
    out.resize_uninitialized(out.size() + static_cast<std::size_t>(n));
  }
  ::close(fd);
}
#else
;
#endif

FAILBANK_DECL void write_all(int fd, std::string_view bytes, const fs::path& p)
#if FAILBANK_DEFINITIONS
{
  const char* d = bytes.data();
  std::size_t left = bytes.size();
  while (left > 0) {
    const ssize_t n = ::write(fd, d, left);
    if (n < 0) {
      if (errno == EINTR) continue;
      throw_io(p, "write failed", errno);
    }
    d += n;
    left -= static_cast<std::size_t>(n);
  }
}
#else
;
#endif

/// Disk blocks reserved ahead of a file written front to back (fallocate with
/// FALLOC_FL_KEEP_SIZE: the length stays that of the bytes written). ext4's delayed allocation
/// otherwise reserves every 4 KB block on its own inside write(2): writing 311 MB in 1 MB blocks
/// here took 0.065 s of system time plain and 0.043 s with the blocks reserved ahead
/// (benchmarks/admit/RESULTS.md, issue 13 session 9). Only the allocation changes, never a byte;
/// where the file system cannot (EOPNOTSUPP, ENOSPC, not Linux) the writes go on as before.
class WriteAhead {
 public:
  /// Bytes [0, end) are about to be written: reserve past `end` if not reserved yet (doubling
  /// steps, 1 to 64 MiB, so a small file reserves little).
  void before(int fd, std::uint64_t end) noexcept {
#if defined(__linux__) && defined(FALLOC_FL_KEEP_SIZE)
    if (off_ || end <= reserved_) return;
    const std::uint64_t step = std::clamp<std::uint64_t>(end, std::uint64_t{1} << 20, std::uint64_t{64} << 20);
    const std::uint64_t want = end + step;
    if (::fallocate(fd, FALLOC_FL_KEEP_SIZE, static_cast<off_t>(reserved_), static_cast<off_t>(want - reserved_)) != 0) {
      off_ = true;
      return;
    }
    reserved_ = want;
#else
    (void)fd;
    (void)end;
#endif
  }
  /// The file is complete at `size` bytes: give back the blocks reserved past it (ftruncate to
  /// its own length frees them). A failure there leaves the bytes as they are (only the spare
  /// blocks stay allocated), so it is not an error.
  void trim(int fd, std::uint64_t size) noexcept {
    if (reserved_ > size) {
      const int rc = ::ftruncate(fd, static_cast<off_t>(size));
      (void)rc;
    }
    reserved_ = 0;
  }

 private:
  std::uint64_t reserved_ = 0;
  bool off_ = false;
};

inline void fsync_fd(int fd, const fs::path& p) {
  if (::fsync(fd) != 0) throw_io(p, "fsync failed", errno);
}

/// fsync a directory so that entries created/renamed in it are durable.
inline void fsync_dir(const fs::path& dir) {
  const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) throw_io(dir, "cannot open directory for fsync", errno);
  const int rc = ::fsync(fd);
  const int e = errno;
  ::close(fd);
  if (rc != 0) throw_io(dir, "directory fsync failed", e);
}

/// A name suffix unique across processes and threads: pid, a hash of the thread id, a process-wide
/// counter and the clock.
FAILBANK_DECL std::string unique_suffix()
#if FAILBANK_DEFINITIONS
{
  static std::atomic<std::uint64_t> counter{0};
  const auto tid = std::hash<std::thread::id>{}(std::this_thread::get_id());
  timespec ts{};
  ::clock_gettime(CLOCK_REALTIME, &ts);
  return std::to_string(::getpid()) + "-" + std::to_string(tid % 1000000007ULL) + "-" +
         std::to_string(counter.fetch_add(1)) + "-" + std::to_string(ts.tv_nsec);
}
#else
;
#endif

/// Create `p` exclusively and write `bytes` (fsync'd if `durable`). Fails if `p` exists. On any
/// failure after the create, `p` is removed again: O_EXCL made it ours, and a half-written file
/// must neither pass for a finished one nor (as a temp file) be left behind.
FAILBANK_DECL void write_new_file(const fs::path& p, std::string_view bytes, bool durable)
#if FAILBANK_DEFINITIONS
{
  const int fd = ::open(p.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
  if (fd < 0) throw_io(p, "cannot create", errno);
  try {
    write_all(fd, bytes, p);
    if (durable) fsync_fd(fd, p);
  } catch (...) {
    ::close(fd);
    ::unlink(p.c_str());
    throw;
  }
  if (::close(fd) != 0) {
    const int e = errno;
    ::unlink(p.c_str());
    throw_io(p, "close failed", e);
  }
}
#else
;
#endif

/// Atomically replace `p` with `bytes`: write a temp file beside it, fsync, rename, fsync the dir.
FAILBANK_DECL void atomic_write_file(const fs::path& p, std::string_view bytes, bool durable = true)
#if FAILBANK_DEFINITIONS
{
  std::string name(1, '.');  // appends, not operator+: GCC 12 -Wrestrict false positive
  name += p.filename().string();
  name += ".tmp-";
  name += unique_suffix();
  const fs::path tmp = p.parent_path() / name;
  try {
    write_new_file(tmp, bytes, durable);  // removes tmp itself on failure
  } catch (const io_error& e) {
    // Name the destination the caller asked for; the temp path (in what()) says which step failed.
    throw io_error(ErrorSite{p.string(), "", ""}, e.what());
  }
  if (::rename(tmp.c_str(), p.c_str()) != 0) {
    const int e = errno;
    ::unlink(tmp.c_str());
    throw_io(p, "rename failed", e);
  }
  if (durable) fsync_dir(p.parent_path().empty() ? fs::path(".") : p.parent_path());
}
#else
;
#endif

inline void make_dirs(const fs::path& p) {
  std::error_code ec;
  fs::create_directories(p, ec);
  if (ec) throw io_error(ErrorSite{p.string(), "", ""}, "cannot create directory: " + ec.message());
}

/// ISO-8601 UTC time with microseconds, as Python's datetime.now(timezone.utc).isoformat().
FAILBANK_DECL std::string utc_now_iso()
#if FAILBANK_DEFINITIONS
{
  timespec ts{};
  ::clock_gettime(CLOCK_REALTIME, &ts);
  std::tm tm{};
  ::gmtime_r(&ts.tv_sec, &tm);
  char buf[64];
  std::strftime(buf, sizeof(buf), "%Y-%m-%dT%H:%M:%S", &tm);
  char us[32];
  std::snprintf(us, sizeof(us), ".%06ld+00:00", static_cast<long>(ts.tv_nsec / 1000));
  return std::string(buf) + us;
}
#else
;
#endif

}  // namespace failbank::records::detail

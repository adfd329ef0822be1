#pragma once
// A JSONL file processed in parallel chunks with the output of a serial pass: the file is cut
// into chunks at line starts (line_chunk_start: a chunk starts after the first '\n' at or past
// its nominal offset, so any thread finds the same cut; LineChunkFile reads one chunk), workers
// compute chunks into the slots of a bounded ring, and the calling thread consumes the slots in
// file order.
// Whatever the thread count, the consumer sees the chunks' results in file order, so a writer
// appending them produces the serial pass's bytes, and sums taken in the consumer are taken in
// file order.
//
// Line numbers: a worker does not know how many lines precede its chunk; it numbers from 1. A
// chunk whose computation threw is computed again by the consumer, serially, with its true first
// line number (the lines before it are counted by then), so the exception the caller sees is the
// serial pass's: the first failing line in file order, named with its file, line and field.
#include <sys/stat.h>
#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <condition_variable>
#include <cstddef>
#include <cstring>
#include <exception>
#include <filesystem>
#include <mutex>
#include <string>
#include <string_view>
#include <thread>
#include <vector>

#include "failbank/core/error.hpp"
#include "failbank/records/file_io.hpp"

namespace failbank::admit {

/// The first byte of chunk `i` when `text` is cut every `chunk_bytes` at line starts: 0 for
/// chunk 0, else just past the first '\n' at or after byte i * chunk_bytes - 1 (text.size() if
/// none). Non-decreasing in i; a line longer than a chunk leaves empty chunks.
inline std::size_t line_chunk_start(std::string_view text, std::size_t chunk_bytes, std::size_t i) {
  if (i == 0) return 0;
  const std::size_t from = i * chunk_bytes - 1;
  if (from >= text.size()) return text.size();
  const void* nl = std::memchr(text.data() + from, '\n', text.size() - from);
  return nl ? static_cast<std::size_t>(static_cast<const char*>(nl) - text.data()) + 1 : text.size();
}

/// How many chunks of `chunk_bytes` cover `size` bytes (at least 1).
inline std::size_t line_chunk_count(std::size_t size, std::size_t chunk_bytes) {
  return std::max<std::size_t>(1, (size + chunk_bytes - 1) / chunk_bytes);
}

/// A file read in line chunks (line_chunk_start's cuts) by pread(2) into a buffer the caller
/// reuses: each worker reads its chunk, and a few bytes around it to find the cuts, straight into
/// its own buffer. It mapped the file before (mmap, MADV_POPULATE_READ per chunk and
/// MADV_DONTNEED behind the writer): the page-table work and the TLB shootdowns of that were
/// ~16 % of admit's samples against a copy into a buffer that stays in the worker's cache
/// (benchmarks/admit/RESULTS.md, issue 13 session 10). Where pread is refused (a pipe, /proc)
/// the file is read into memory once and cut there. A file that turns out shorter than it was
/// at open (truncated meanwhile) is an io_error naming it, never a silently shorter pass.
class LineChunkFile {
 public:
  explicit LineChunkFile(const std::filesystem::path& path) : path_(path) {
    fd_ = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd_ < 0) records::detail::throw_io(path, "cannot open for reading", errno);
    struct stat st {};
    if (::fstat(fd_, &st) == 0 && S_ISREG(st.st_mode)) {
      size_ = static_cast<std::size_t>(st.st_size);
#if defined(POSIX_FADV_SEQUENTIAL)
      (void)::posix_fadvise(fd_, 0, 0, POSIX_FADV_SEQUENTIAL);
#endif
    } else {
      ::close(fd_);
      fd_ = -1;
      whole_ = true;
      owned_ = records::detail::read_file(path);
      size_ = owned_.size();
    }
  }
  LineChunkFile(const LineChunkFile&) = delete;
  LineChunkFile& operator=(const LineChunkFile&) = delete;
  ~LineChunkFile() {
    if (fd_ >= 0) ::close(fd_);
  }
  std::size_t size() const noexcept { return size_; }
  /// Bytes [line_chunk_start(i), line_chunk_start(i + 1)) of the file, cut every `chunk_bytes`
  /// (a view into `buf`, valid until `buf` is used again; or into the file's bytes held here).
  /// Safe from several threads at once, each with its own buffer.
  std::string_view chunk(std::size_t chunk_bytes, std::size_t i, records::detail::ByteBuffer& buf) const {
    if (whole_) {
      const std::size_t b = line_chunk_start(owned_, chunk_bytes, i), e = line_chunk_start(owned_, chunk_bytes, i + 1);
      return std::string_view(owned_).substr(b, e - b);
    }
    // Chunk i starts past the first '\n' at or after `from` (0 for chunk 0) and ends past the
    // first '\n' at or after `to` (the file's end if there is none): line_chunk_start's cuts.
    const std::size_t from = i == 0 ? 0 : i * chunk_bytes - 1;
    const std::size_t to = (i + 1) * chunk_bytes - 1;
    if (from >= size_) return {};
    buf.clear();
    // The nominal range and a line's worth past it: the end's '\n' is usually in the first read.
    fill(buf, from, std::min(size_, to + kSlack));
    std::size_t start = 0;  // offset in buf
    if (i != 0) {
      // A '\n' in [from, to) starts the chunk; none there means the first one at or after
      // `from` is also the first one at or after `to`: the chunk is empty.
      const std::size_t look = std::min(to, size_) - from;
      const void* nl = std::memchr(buf.data(), '\n', look);
      if (!nl) return {};
      start = static_cast<std::size_t>(static_cast<const char*>(nl) - buf.data()) + 1;
    }
    if (to >= size_) return std::string_view(buf.data() + start, buf.size() - start);
    std::size_t at = to - from;  // search for the end's '\n' from here
    for (;;) {
      const void* nl = std::memchr(buf.data() + at, '\n', buf.size() - at);
      if (nl) {
        const auto end = static_cast<std::size_t>(static_cast<const char*>(nl) - buf.data()) + 1;
        return std::string_view(buf.data() + start, end - start);
      }
      if (from + buf.size() >= size_) return std::string_view(buf.data() + start, buf.size() - start);
      at = buf.size();
      fill(buf, from + buf.size(), std::min(size_, from + 2 * buf.size()));  // a long line: read on
    }
  }

 private:
  static constexpr std::size_t kSlack = std::size_t{64} << 10;
  /// Append file bytes [b, e) to buf (whose bytes are the file's from some offset up to b).
  void fill(records::detail::ByteBuffer& buf, std::size_t b, std::size_t e) const {
    const std::size_t have = buf.size();
    buf.resize_uninitialized(have + (e - b));
    std::size_t got = 0;
    while (got < e - b) {
      const ssize_t n = ::pread(fd_, buf.data() + have + got, e - b - got, static_cast<off_t>(b + got));
      if (n < 0) {
        if (errno == EINTR) continue;
        records::detail::throw_io(path_, "read failed", errno);
      }
      if (n == 0)
        throw io_error(ErrorSite{path_.string(), "", ""},
                       "the file ended at byte " + std::to_string(b + got) + " while being read (it had " +
                           std::to_string(size_) + " bytes when opened)");
      got += static_cast<std::size_t>(n);
    }
  }

  std::filesystem::path path_;
  int fd_ = -1;
  std::size_t size_ = 0;
  bool whole_ = false;
  std::string owned_;
};


/// Visit the lines of `text` as for_each_line visits a file's (blank lines skipped but
/// numbered, a last line without '\n' still a line), numbering the first `first_line`; returns
/// how many line numbers the text used.
template <class Visit>
std::size_t visit_lines(std::string_view text, std::size_t first_line, Visit&& visit) {
  std::size_t n = first_line, start = 0;
  while (start < text.size()) {
    const void* hit = std::memchr(text.data() + start, '\n', text.size() - start);
    const std::size_t nl = hit ? static_cast<std::size_t>(static_cast<const char*>(hit) - text.data()) : text.size();
    if (nl > start) visit(text.substr(start, nl - start), n);
    ++n;
    start = nl + 1;
  }
  return n - first_line;
}

/// The ordered parallel pass (see the header comment). `compute(worker, i, slot, first_line)`
/// fills `slot` (a reused Slot) for chunk i; workers call it with first_line 0 ("unknown"), the
/// consumer's serial re-run of a failed chunk with the true one. `consume(i, slot)` runs on the
/// calling thread in chunk order and returns the number of line numbers chunk i used. `workers`
/// threads compute (at least 1); the first exception in chunk order (compute's, via the re-run,
/// or consume's) stops the pass and is rethrown after every thread has joined.
template <class Slot, class Compute, class Consume>
void ordered_chunks(std::size_t n, unsigned workers, Compute&& compute, Consume&& consume) {
  workers = std::max(1u, static_cast<unsigned>(std::min<std::size_t>(workers, std::max<std::size_t>(n, 1))));
  struct Entry {
    Slot slot{};
    std::exception_ptr err;
    bool ready = false;  // guarded by mu
  };
  const std::size_t window = 2 * static_cast<std::size_t>(workers) + 2;
  std::vector<Entry> ring(window);
  std::mutex mu;
  std::condition_variable cv_ready, cv_space;
  std::size_t next_claim = 0, next_consume = 0;  // guarded by mu
  bool stop = false;                              // guarded by mu

  auto work = [&](unsigned w) {
    for (;;) {
      std::size_t i = 0;
      {
        std::unique_lock<std::mutex> lock(mu);
        cv_space.wait(lock, [&] { return stop || next_claim >= n || next_claim < next_consume + window; });
        if (stop || next_claim >= n) return;
        i = next_claim++;
      }
      Entry& e = ring[i % window];
      e.err = nullptr;
      try {
        compute(w, i, e.slot, std::size_t{0});
      } catch (...) {
        e.err = std::current_exception();
      }
      {
        std::lock_guard<std::mutex> lock(mu);
        e.ready = true;
      }
      cv_ready.notify_all();
    }
  };
  std::vector<std::thread> pool;
  std::exception_ptr failure;
  try {
    for (unsigned w = 0; w < workers; ++w) pool.emplace_back(work, w);
  } catch (...) {
    failure = std::current_exception();
  }
  std::size_t first_line = 1;
  for (std::size_t i = 0; i < n && !failure && !pool.empty(); ++i) {
    Entry& e = ring[i % window];
    {
      std::unique_lock<std::mutex> lock(mu);
      cv_ready.wait(lock, [&] { return e.ready; });
    }
    try {
      if (e.err) {
        // The serial pass over this chunk, with its true line numbers: it throws the error the
        // serial pass would (and if it does not, its result stands; the worker's was a transient).
        e.slot = Slot{};
        compute(workers, i, e.slot, first_line);
      }
      first_line += consume(i, e.slot);
    } catch (...) {
      failure = std::current_exception();
    }
    {
      std::lock_guard<std::mutex> lock(mu);
      e.ready = false;
      next_consume = i + 1;
      if (failure) stop = true;
    }
    cv_space.notify_all();
  }
  {
    std::lock_guard<std::mutex> lock(mu);
    stop = true;
  }
  cv_space.notify_all();
  for (auto& t : pool) t.join();
  if (failure) std::rethrow_exception(failure);
}

}  // namespace failbank::admit

#pragma once
// A JSONL file processed in parallel chunks with the output of a serial pass: the file is mapped
// (MappedFile), cut into chunks at line starts (line_chunk_start: a chunk starts after the first
// '\n' at or past its nominal offset, so any thread finds the same cut), workers compute chunks
// into the slots of a bounded ring, and the calling thread consumes the slots in file order.
// Whatever the thread count, the consumer sees the chunks' results in file order, so a writer
// appending them produces the serial pass's bytes, and sums taken in the consumer are taken in
// file order.
//
// Line numbers: a worker does not know how many lines precede its chunk; it numbers from 1. A
// chunk whose computation threw is computed again by the consumer, serially, with its true first
// line number (the lines before it are counted by then), so the exception the caller sees is the
// serial pass's: the first failing line in file order, named with its file, line and field.
#include <sys/mman.h>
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

/// The bytes of a whole file, read-only: mmap of the page cache (no copy into a buffer; 4 KB
/// lines straddling buffer blocks needed a carry copy), or the file read into memory where
/// mmap is refused (a pipe, /proc). Empty for an empty file.
class MappedFile {
 public:
  explicit MappedFile(const std::filesystem::path& path) {
    const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd < 0) records::detail::throw_io(path, "cannot open for reading", errno);
    struct stat st {};
    if (::fstat(fd, &st) == 0 && S_ISREG(st.st_mode) && st.st_size > 0) {
      size_ = static_cast<std::size_t>(st.st_size);
      void* m = ::mmap(nullptr, size_, PROT_READ, MAP_PRIVATE, fd, 0);
      if (m != MAP_FAILED) {
        map_ = static_cast<const char*>(m);
      }
    }
    ::close(fd);
    if (!map_) {
      size_ = 0;
      if (!(S_ISREG(st.st_mode) && st.st_size == 0)) owned_ = records::detail::read_file(path);
    }
  }
  MappedFile(const MappedFile&) = delete;
  MappedFile& operator=(const MappedFile&) = delete;
  ~MappedFile() {
    if (map_) ::munmap(const_cast<char*>(map_), size_);
  }
  std::string_view bytes() const noexcept { return map_ ? std::string_view(map_, size_) : std::string_view(owned_); }
  /// About to read bytes [begin, end): map their pages in one call (MADV_POPULATE_READ, Linux
  /// 5.14) instead of one page fault per 16 pages; a no-op where the kernel lacks it.
  void prefault(std::size_t begin, std::size_t end) const noexcept {
#if defined(MADV_POPULATE_READ)
    if (!map_) return;
    const auto page = static_cast<std::size_t>(::sysconf(_SC_PAGESIZE));
    const std::size_t b = begin / page * page, e = std::min(end, size_);
    if (b < e) ::madvise(const_cast<char*>(map_) + b, e - b, MADV_POPULATE_READ);
#else
    (void)begin;
    (void)end;
#endif
  }
  /// Done with bytes [begin, end): unmap the whole pages inside it (the page cache keeps them;
  /// only this process's resident set shrinks, so a pass over a large file stays small).
  void release(std::size_t begin, std::size_t end) const noexcept {
    if (!map_) return;
    const auto page = static_cast<std::size_t>(::sysconf(_SC_PAGESIZE));
    const std::size_t b = (begin + page - 1) / page * page, e = std::min(end, size_) / page * page;
    if (b < e) ::madvise(const_cast<char*>(map_) + b, e - b, MADV_DONTNEED);
  }

 private:
  const char* map_ = nullptr;
  std::size_t size_ = 0;
  std::string owned_;
};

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

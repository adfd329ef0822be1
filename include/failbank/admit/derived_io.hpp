#pragma once
// Derived-record JSONL files (reference-implementation.md §3.4): one canonical-JSON record per
// line. Writers stream into a temp file beside the target and rename it into place on commit, so
// a reader never sees a half-written fold file; readers stream line by line and name the file,
// line and field of anything that does not parse.
#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/admit/derived_json.hpp"
#include "failbank/admit/derived_parse.hpp"
#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"
#include "failbank/records/canonical_json.hpp"
#include "failbank/records/file_io.hpp"
#include "failbank/records/schema.hpp"

namespace failbank::admit {

namespace fs = std::filesystem;

/// Streams lines into `<dir>/.<name>.tmp-<unique>` and renames it to `path` on commit().
class AtomicLineWriter {
 public:
  explicit AtomicLineWriter(fs::path path) : path_(std::move(path)) {
    records::detail::make_dirs(path_.parent_path().empty() ? fs::path(".") : path_.parent_path());
    tmp_ = path_.parent_path() / ("." + path_.filename().string() + ".tmp-" + records::detail::unique_suffix());
    file_ = std::fopen(tmp_.c_str(), "wbx");
    if (!file_) throw io_error(ErrorSite{tmp_.string(), "", ""}, "cannot create temp file");
    buffer_.reserve(kFlushBytes + 4096);
  }
  AtomicLineWriter(const AtomicLineWriter&) = delete;
  AtomicLineWriter& operator=(const AtomicLineWriter&) = delete;
  ~AtomicLineWriter() {
    if (file_) {
      std::fclose(file_);
      std::error_code ec;
      fs::remove(tmp_, ec);
    }
  }

  void line(std::string_view text) {
    buffer_.append(text);
    buffer_ += '\n';
    ++lines_;
    if (buffer_.size() >= kFlushBytes) flush();
  }

  /// `n` whole lines at once (`text` is their bytes, each line ending in '\n').
  void lines_block(std::string_view text, std::size_t n) {
    // A small block joins the buffer; a large one (admit's chunks) is written from where it is
    // (copying it into the buffer first was a memcpy of every written byte).
    if (text.size() < kDirectBytes && buffer_.size() + text.size() < kFlushBytes) {
      buffer_.append(text);
    } else {
      flush();
      ahead_.before(fileno(file_), written_ + text.size());
      if (!text.empty() && std::fwrite(text.data(), 1, text.size(), file_) != text.size())
        throw io_error(ErrorSite{tmp_.string(), "", ""}, "write failed (disk full?)");
      written_ += text.size();
    }
    lines_ += n;
  }

  void record(const records::DerivedRecord& d) {
    scratch_.clear();
    append_derived_json(scratch_, d);
    line(scratch_);
  }

  std::size_t lines() const noexcept { return lines_; }
  const fs::path& path() const noexcept { return path_; }

  /// Flush, fsync (if durable), close and rename into place.
  void commit(bool durable = false) {
    flush();  // on failure file_ stays set, so the destructor removes the temp file
    if (std::fflush(file_) != 0) records::detail::throw_io(tmp_, "write failed (disk full?)", errno);
    ahead_.trim(fileno(file_), written_);
    if (durable && (std::fflush(file_) != 0 || ::fsync(fileno(file_)) != 0))
      records::detail::throw_io(tmp_, "fsync failed", errno);
    std::error_code ec;
    if (std::fclose(file_) != 0) {
      const int e = errno;
      file_ = nullptr;
      fs::remove(tmp_, ec);  // a temp file that may be short is litter, never a fold file
      records::detail::throw_io(tmp_, "close failed", e);
    }
    file_ = nullptr;
    fs::rename(tmp_, path_, ec);
    if (ec) {
      fs::remove(tmp_, ec);
      throw io_error(ErrorSite{path_.string(), "", ""}, "rename failed: " + ec.message());
    }
  }

 private:
  static constexpr std::size_t kFlushBytes = 1 << 20;
  static constexpr std::size_t kDirectBytes = 1 << 16;
  void flush() {
    if (buffer_.empty()) return;
    ahead_.before(fileno(file_), written_ + buffer_.size());
    if (std::fwrite(buffer_.data(), 1, buffer_.size(), file_) != buffer_.size())
      throw io_error(ErrorSite{tmp_.string(), "", ""}, "write failed (disk full?)");
    written_ += buffer_.size();
    buffer_.clear();
  }
  fs::path path_, tmp_;
  std::FILE* file_ = nullptr;
  std::string buffer_, scratch_;
  std::size_t lines_ = 0;
  std::uint64_t written_ = 0;  ///< bytes handed to file_
  records::detail::WriteAhead ahead_;
};

/// Visit every line of a JSONL file (1-based line numbers; blank lines are skipped; a last line
/// without '\n' is still a line). Reads in 1 MiB blocks; a line is a view into the block (or
/// into a carry buffer when it straddles two), valid during the visit only.
inline void for_each_line(const fs::path& path, const std::function<void(std::string_view, std::size_t)>& visit) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) throw io_error(ErrorSite{path.string(), "", ""}, "cannot open for reading");
  struct Closer {
    int fd;
    ~Closer() { ::close(fd); }
  } closer{fd};
  std::string buf(std::size_t{1} << 20, '\0'), carry;
  std::size_t n = 0;
  for (;;) {
    const ssize_t got = ::read(fd, buf.data(), buf.size());
    if (got < 0) {
      if (errno == EINTR) continue;
      throw io_error(ErrorSite{path.string(), "", ""}, "read failed");
    }
    if (got == 0) break;
    const std::string_view chunk(buf.data(), static_cast<std::size_t>(got));
    std::size_t start = 0;
    for (;;) {
      const std::size_t nl = chunk.find('\n', start);
      if (nl == std::string_view::npos) {
        carry.append(chunk.substr(start));
        break;
      }
      ++n;
      if (carry.empty()) {
        if (nl > start) visit(chunk.substr(start, nl - start), n);
      } else {
        carry.append(chunk.substr(start, nl - start));
        visit(carry, n);
        carry.clear();
      }
      start = nl + 1;
    }
  }
  if (!carry.empty()) visit(carry, ++n);
}

/// One line of a derived file -> the record (the direct parser of derived_parse.hpp; errors
/// name the file, "line <n>" and the field).
inline records::DerivedRecord parse_derived_line(std::string_view line, const fs::path& path, std::size_t n) {
  return parse_derived_record_line(line, ErrorSite{path.string(), "line " + std::to_string(n), ""});
}

/// The same into a reused record (see parse_derived_record_into).
inline void parse_derived_line_into(std::string_view line, const fs::path& path, std::size_t n, records::DerivedRecord& d) {
  parse_derived_record_into(line, ErrorSite{path.string(), "line " + std::to_string(n), ""}, d);
}

/// Visit every derived record of a JSONL file.
inline void for_each_derived(const fs::path& path, const std::function<void(records::DerivedRecord&&)>& visit) {
  for_each_line(path, [&](std::string_view line, std::size_t n) { visit(parse_derived_line(line, path, n)); });
}

FAILBANK_DECL std::vector<records::DerivedRecord> read_derived(const fs::path& path)
#if FAILBANK_DEFINITIONS
{
  std::vector<records::DerivedRecord> out;
  for_each_derived(path, [&](records::DerivedRecord&& d) { out.push_back(std::move(d)); });
  return out;
}
#else
;
#endif

FAILBANK_DECL void write_derived(const fs::path& path, std::span<const records::DerivedRecord> recs)
#if FAILBANK_DEFINITIONS
{
  AtomicLineWriter w(path);
  for (const auto& d : recs) w.record(d);
  w.commit();
}
#else
;
#endif

/// Atomically write a small JSON document canonically (manifests).
inline void write_json_file(const fs::path& path, const nlohmann::json& j) {
  records::detail::make_dirs(path.parent_path());
  records::detail::atomic_write_file(path, records::canonical_json(j) + "\n", false);
}

/// Byte-for-byte copy through a temp file (validation passes through untouched).
inline void copy_file_atomic(const fs::path& from, const fs::path& to) {
  records::detail::make_dirs(to.parent_path());
  records::detail::atomic_write_file(to, records::detail::read_file(from), false);
}

}  // namespace failbank::admit

#pragma once
// Atomic whole-file writes (temp file in the same directory, fsync, rename) and whole-file reads,
// for results files and loop markers: a reader sees the old file or the new one, never half of one.
// POSIX only (fsync); the library's targets are Linux.
#include <fcntl.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <string_view>

#include "failbank/core/error.hpp"

namespace failbank::eval {

namespace detail {
inline std::string temp_name_for(const std::filesystem::path& target) {
  static std::atomic<unsigned long> counter{0};
  return target.filename().string() + ".tmp." + std::to_string(static_cast<long>(::getpid())) + "." +
         std::to_string(counter.fetch_add(1));
}
}  // namespace detail

/// Write `content` to `path` atomically; creates parent directories. Throws io_error naming the file.
inline void write_file_atomic(const std::filesystem::path& path, std::string_view content) {
  namespace fs = std::filesystem;
  std::error_code ec;
  if (path.has_parent_path()) {
    fs::create_directories(path.parent_path(), ec);
    if (ec) throw io_error(ErrorSite{path.parent_path().string(), "", ""}, "cannot create directory: " + ec.message());
  }
  const fs::path tmp = path.parent_path() / detail::temp_name_for(path);
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) throw io_error(ErrorSite{tmp.string(), "", ""}, std::string("cannot open for writing: ") + std::strerror(errno));
  std::size_t done = 0;
  while (done < content.size()) {
    const ssize_t w = ::write(fd, content.data() + done, content.size() - done);
    if (w < 0) {
      if (errno == EINTR) continue;
      const std::string why = std::strerror(errno);
      ::close(fd);
      fs::remove(tmp, ec);
      throw io_error(ErrorSite{tmp.string(), "", ""}, "write failed: " + why);
    }
    done += static_cast<std::size_t>(w);
  }
  if (::fsync(fd) != 0 || ::close(fd) != 0) {
    fs::remove(tmp, ec);
    throw io_error(ErrorSite{tmp.string(), "", ""}, std::string("fsync/close failed: ") + std::strerror(errno));
  }
  fs::rename(tmp, path, ec);
  if (ec) {
    fs::remove(tmp, ec);
    throw io_error(ErrorSite{path.string(), "", ""}, "rename failed: " + ec.message());
  }
}

/// Read a whole file. Throws io_error naming the file.
inline std::string read_file(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw io_error(ErrorSite{path.string(), "", ""}, "cannot open for reading");
  std::ostringstream ss;
  ss << in.rdbuf();
  if (in.bad()) throw io_error(ErrorSite{path.string(), "", ""}, "read failed");
  return ss.str();
}

}  // namespace failbank::eval

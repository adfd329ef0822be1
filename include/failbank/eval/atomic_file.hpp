#pragma once
// Atomic whole-file writes and whole-file reads for results files and loop markers: a reader sees
// the old file or the new one, never half of one. Thin wrappers over records/file_io.hpp, so the
// evaluation and the loop get the store's guarantees (O_EXCL temp names unique across threads and
// processes, fsync of the file and of its directory, no temp file left on any failure).
#include <filesystem>
#include <string>
#include <string_view>

#include "failbank/records/file_io.hpp"

namespace failbank::eval {

/// Write `content` to `path` atomically and durably; creates parent directories. Throws io_error
/// naming the file.
inline void write_file_atomic(const std::filesystem::path& path, std::string_view content) {
  if (path.has_parent_path()) ::failbank::records::detail::make_dirs(path.parent_path());
  ::failbank::records::detail::atomic_write_file(path, content, /*durable=*/true);
}

/// Read a whole file (bytes as they are). Throws io_error naming the file.
inline std::string read_file(const std::filesystem::path& path) {
  return ::failbank::records::detail::read_file(path);
}

}  // namespace failbank::eval

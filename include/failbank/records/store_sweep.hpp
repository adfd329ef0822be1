#pragma once
// The store sweep (`failbank store gc`): remove the temp files and work directories that writers
// killed mid-write leave behind, never a live writer's.
//
// Every temp name this library makes carries its writer's pid (records::detail::unique_suffix
// starts with it):
//   blobs/<sh>/.tmp-<sha[:8]>-<pid>-…              BlobStore::put
//   **/.<name>.tmp-<pid>-…                         atomic_write_file, AtomicLineWriter, BlockFile
//                                                  (results/**/.result.json.tmp-…, fold files)
//   **/.<name>.partial-<pid>-…, .<name>.old-<pid>-…  publish_dir work and old trees (directories)
// A candidate is removed iff the pid in its name is not a running process on this host AND it was
// last modified more than `min_age` ago. The pid test alone would be fooled by a writer on
// another host or in another pid namespace sharing the store (its pid looks dead here) and, in
// the other direction, a reused pid only keeps a dead writer's file longer (never removes a live
// one). The age threshold (default 10 minutes, longer than any single temp file's life: a blob,
// a result or a fold file is written in well under that on this machine) covers the first case.
// `.partial/<shard>/<id>/` episode directories carry no pid; they are counted, not removed (the
// next writer of that id removes its stale partial, and readers ignore .partial/).
#include <sys/stat.h>

#include <chrono>
#include <cstdint>
#include <filesystem>
#include <string>
#include <string_view>
#include <vector>

#include "failbank/core/compilation.hpp"
#include "failbank/records/output_guard.hpp"
#include "failbank/records/sha256.hpp"

namespace failbank::records {

struct SweepOptions {
  std::chrono::seconds min_age{600};
  bool dry_run = false;  ///< list what would be removed, remove nothing
};

struct SweepReport {
  std::vector<std::filesystem::path> removed;  ///< (or, in a dry run, that would be)
  std::size_t kept_live = 0;       ///< its writer still runs
  std::size_t kept_young = 0;      ///< writer gone, but younger than min_age
  std::size_t partial_episodes = 0;  ///< .partial/<shard>/<id> directories (counted only)
  std::uintmax_t bytes = 0;        ///< bytes of the removed files
};

namespace detail {

/// The writer pid in a temp or work name of this library, or 0 if `name` is not one.
inline long temp_name_pid(std::string_view name) {
  if (name.empty() || name[0] != '.') return 0;
  for (std::string_view tag : {std::string_view(".tmp-"), std::string_view(".partial-"), std::string_view(".old-")}) {
    std::size_t at = name.rfind(tag);
    if (name.compare(0, tag.size(), tag) == 0) at = 0;  // blobs' ".tmp-<sha8>-<pid>-…"
    if (at == std::string_view::npos) continue;
    std::string_view rest = name.substr(at + tag.size());
    // A blob temp's 8 hex digits of its sha256 come first (a pid has at most 7 digits).
    if (tag == ".tmp-" && rest.size() > 9 && rest[8] == '-' && is_lower_hex(rest.substr(0, 8), 8)) rest = rest.substr(9);
    if (const long pid = pid_of_suffix(rest)) return pid;
  }
  return 0;
}

}  // namespace detail

/// Sweep the store (or any output root) at `root`. Symlinks are not followed.
FAILBANK_DECL SweepReport sweep_store(const std::filesystem::path& root, const SweepOptions& opt = {})
#if FAILBANK_DEFINITIONS
{
  namespace fs = std::filesystem;
  SweepReport rep;
  if (!fs::is_directory(root)) throw io_error(ErrorSite{root.string(), "", ""}, "store gc: not a directory");
  const auto now = fs::file_time_type::clock::now();
  std::vector<fs::path> doomed;
  std::error_code ec;
  for (auto it = fs::recursive_directory_iterator(root, fs::directory_options::skip_permission_denied, ec);
       !ec && it != fs::recursive_directory_iterator(); it.increment(ec)) {
    const fs::path& p = it->path();
    const std::string name = p.filename().string();
    if (it->is_symlink(ec)) {
      it.disable_recursion_pending();
      continue;
    }
    if (it.depth() == 2 && p.parent_path().parent_path().filename() == ".partial" &&
        p.parent_path().parent_path().parent_path() == root && it->is_directory(ec)) {
      ++rep.partial_episodes;
      it.disable_recursion_pending();
      continue;
    }
    const long pid = detail::temp_name_pid(name);
    if (pid == 0) continue;
    const bool dir = it->is_directory(ec);
    if (dir && name.find(".tmp-") != std::string::npos && name.find(".partial-") == std::string::npos &&
        name.find(".old-") == std::string::npos)
      continue;  // temp *files* only under .tmp- names
    if (dir) it.disable_recursion_pending();
    if (detail::pid_alive(pid)) {
      ++rep.kept_live;
      continue;
    }
    const auto mtime = fs::last_write_time(p, ec);
    if (ec || now - mtime < opt.min_age) {
      ec.clear();
      ++rep.kept_young;
      continue;
    }
    doomed.push_back(p);
  }
  if (ec) throw io_error(ErrorSite{root.string(), "", ""}, "store gc: cannot list: " + ec.message());
  for (const auto& p : doomed) {
    std::error_code e2;
    std::uintmax_t bytes = 0;
    if (fs::is_directory(fs::symlink_status(p, e2))) {
      for (auto f = fs::recursive_directory_iterator(p, e2); !e2 && f != fs::recursive_directory_iterator(); f.increment(e2))
        if (f->is_regular_file(e2)) bytes += f->file_size(e2);
    } else {
      bytes = fs::file_size(p, e2);
    }
    if (!opt.dry_run) {
      fs::remove_all(p, e2);
      if (e2) throw io_error(ErrorSite{p.string(), "", ""}, "store gc: cannot remove: " + e2.message());
    }
    rep.bytes += bytes;
    rep.removed.push_back(p);
  }
  return rep;
}
#else
;
#endif

}  // namespace failbank::records

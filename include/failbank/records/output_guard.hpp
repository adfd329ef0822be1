#pragma once
// Fail-closed outputs for the commands that write (derive, admit, merge, controls, export):
//
//   * an output may not be, contain, or lie inside any of the command's inputs (refuse_overlap):
//     `merge --out P --round r1=P/inner` or `derive --out STORE/episodes` would otherwise
//     destroy or poison the data they read;
//   * an output directory that exists must be empty or carry the marker file of the same command
//     (check_output_dir / write_marker): a command replaces only what it wrote itself, never a
//     user's folder that happens to sit at the path;
//   * a multi-file output is built in a sibling directory and published with one rename
//     (publish_dir): rename(2) when the destination is absent or empty, else an atomic
//     renameat2(RENAME_EXCHANGE) of the two trees, after which the old tree (now under the temp
//     name, which this command created) is removed. A process killed at any instant leaves the
//     old or the new tree at the path, never a mix; a killed run leaves at most a hidden
//     `.<name>.partial-<pid>-…` sibling, which sweep_stale_siblings (called by the next publish
//     of the same path) removes once its pid is no longer running.
#include <fcntl.h>
#include <signal.h>
#include <stdio.h>
#include <sys/stat.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <cerrno>
#include <filesystem>
#include <string>
#include <string_view>
#include <vector>

#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"
#include "failbank/records/file_io.hpp"

namespace failbank::records {

namespace fs = std::filesystem;

/// The marker a command leaves in each directory it owns: one line, `failbank <command>`.
inline constexpr const char* kWriterMarkerFile = ".failbank-writer";

namespace detail {

/// Absolute, normalised, symlinks of the existing prefix resolved, no trailing separator.
inline fs::path resolved_path(const fs::path& p) {
  std::error_code ec;
  fs::path r = fs::weakly_canonical(fs::absolute(p), ec);
  if (ec) r = fs::absolute(p).lexically_normal();
  r = r.lexically_normal();
  if (!r.has_filename() && r.has_parent_path() && r != r.root_path()) r = r.parent_path();
  return r;
}

/// True iff `inner` is `outer` or lies inside it (both resolved).
inline bool path_within(const fs::path& inner, const fs::path& outer) {
  auto i = inner.begin();
  for (auto o = outer.begin(); o != outer.end(); ++o, ++i) {
    if (o->empty()) continue;
    if (i == inner.end() || *i != *o) return false;
  }
  return true;
}

inline std::string marker_text(std::string_view command) {
  std::string t = "failbank ";
  t += command;
  t += '\n';
  return t;
}

/// The pid at the start of a temp-name suffix (records::detail::unique_suffix starts with it), or 0.
inline long pid_of_suffix(std::string_view s) {
  long pid = 0;
  std::size_t i = 0;
  for (; i < s.size() && s[i] >= '0' && s[i] <= '9' && i < 10; ++i) pid = pid * 10 + (s[i] - '0');
  if (i == 0 || i >= s.size() || s[i] != '-') return 0;
  return pid;
}

/// True iff a process with this pid runs on this host (EPERM: it exists, owned by another user).
/// A zombie (exited, not yet reaped: common in containers whose init does not reap) is not.
inline bool pid_alive(long pid) {
  if (pid <= 0) return false;
  if (::kill(static_cast<pid_t>(pid), 0) != 0 && errno != EPERM) return false;
  std::string stat;
  try {
    stat = read_file("/proc/" + std::to_string(pid) + "/stat");
  } catch (const failbank::error&) {
    return true;  // no /proc: trust kill()
  }
  const std::size_t close = stat.rfind(')');
  return !(close != std::string::npos && close + 2 < stat.size() && stat[close + 2] == 'Z');
}

}  // namespace detail

/// A name used as one path component (a fold, a held-out offset, a round tag): non-empty, no
/// '/', no NUL, not "." or "..". Throws invalid_argument naming `field`.
inline void require_plain_name(std::string_view field, std::string_view name) {
  if (name.empty() || name == "." || name == ".." || name.find('/') != std::string_view::npos ||
      name.find('\0') != std::string_view::npos)
    throw invalid_argument(ErrorSite{"", "", std::string(field)},
                           "'" + std::string(name) + "' is not a plain directory name (empty, '.', '..' or has a '/')");
}

/// Refuse (invalid_argument naming both paths) an output that is, contains, or lies inside any
/// input. Paths are compared after resolving symlinks, so a symlinked blobs/ counts as its target.
inline void refuse_overlap(std::string_view command, const fs::path& out, const std::vector<fs::path>& inputs) {
  const fs::path o = detail::resolved_path(out);
  for (const auto& in : inputs) {
    if (in.empty()) continue;
    const fs::path i = detail::resolved_path(in);
    std::string why;
    if (o == i) why = "is the input ";
    else if (detail::path_within(o, i)) why = "lies inside the input ";
    else if (detail::path_within(i, o)) why = "contains the input ";
    if (why.empty()) continue;
    throw invalid_argument(ErrorSite{out.string(), "", ""}, "failbank " + std::string(command) + ": the output " +
                                                                 o.string() + " " + why + i.string() +
                                                                 "; choose an output outside every input");
  }
}

/// True iff `dir` carries the marker of `command`.
inline bool has_marker(const fs::path& dir, std::string_view command) {
  std::error_code ec;
  const fs::path m = dir / kWriterMarkerFile;
  if (!fs::is_regular_file(m, ec)) return false;
  try {
    return detail::read_file(m) == detail::marker_text(command);
  } catch (const failbank::error&) {
    return false;
  }
}

namespace detail {
/// What an unmarked output folder looks like it holds, when it looks like a failbank (or the
/// release's) output written before markers existed: a derived fold, a derived/admitted root,
/// a merged bank, a control-bank folder. Empty otherwise.
inline std::string legacy_output_kind(const fs::path& out) {
  std::error_code ec;
  auto file = [&](const fs::path& p) { return fs::is_regular_file(p, ec); };
  if (file(out / "bank_manifest.json")) return "a merged bank";
  if (file(out / "train.jsonl") && file(out / "manifest.json")) return "a derived or admitted fold";
  if (file(out / "derived" / "schema_version.txt") || fs::is_directory(out / "derived" / "folds", ec))
    return "a derived or admitted root";
  for (const char* c : {"sft0", "sham", "sftpos", "correction_only"})
    if (fs::is_directory(out / c / "derived", ec)) return "a folder of control banks";
  return {};
}
}  // namespace detail

/// An output directory may be written (and later replaced) iff it does not exist, is an empty
/// directory, or carries `command`'s marker. Anything else is refused, naming the path; an
/// output that looks like one written before markers existed (detail::legacy_output_kind) is
/// named as such, with the way forward. `replace_unmarked` (the CLI's --force) accepts any
/// existing directory: the caller must have refused overlaps with its inputs (refuse_overlap)
/// first, which --force never skips.
inline void check_output_dir(std::string_view command, const fs::path& out, bool replace_unmarked = false) {
  std::error_code ec;
  const auto st = fs::symlink_status(out, ec);
  if (ec || !fs::exists(st)) return;
  if (!fs::is_directory(st))
    throw invalid_argument(ErrorSite{out.string(), "", ""},
                           "failbank " + std::string(command) + ": the output exists and is not a directory");
  if (fs::is_empty(out, ec) && !ec) return;
  if (has_marker(out, command)) return;
  if (replace_unmarked) return;
  const std::string legacy = detail::legacy_output_kind(out);
  if (!legacy.empty())
    throw invalid_argument(ErrorSite{out.string(), "", ""},
                           "failbank " + std::string(command) + ": the output looks like " + legacy +
                               " written before failbank marked its outputs (no " + kWriterMarkerFile +
                               " naming failbank " + std::string(command) +
                               "), so it is not replaced by default; pass --force (API: replace_unmarked) to "
                               "replace it, or remove it yourself");
  throw invalid_argument(ErrorSite{out.string(), "", ""},
                         "failbank " + std::string(command) + ": the output exists and was not written by failbank " +
                             std::string(command) + " (no " + kWriterMarkerFile +
                             " marker naming it); refusing to replace it: remove it yourself, choose another path, "
                             "or pass --force (API: replace_unmarked) if it is yours to replace");
}

/// Leave `command`'s marker in `dir` (atomic write; `dir` must exist).
inline void write_marker(const fs::path& dir, std::string_view command, bool durable = false) {
  detail::atomic_write_file(dir / kWriterMarkerFile, detail::marker_text(command), durable);
}

/// Remove the `.<name>.partial-<pid>-…` and `.<name>.old-<pid>-…` siblings of `dest` that a run
/// of publish_dir killed before it finished left behind, when their pid no longer runs. Returns
/// how many were removed. Only names this file's scheme creates are touched.
inline std::size_t sweep_stale_siblings(const fs::path& dest) {
  const fs::path parent = dest.parent_path().empty() ? fs::path(".") : dest.parent_path();
  std::error_code ec;
  std::size_t n = 0;
  const std::string base = "." + dest.filename().string();
  std::vector<fs::path> stale;
  for (fs::directory_iterator it(parent, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    for (const char* kind : {".partial-", ".old-"}) {
      const std::string prefix = base + kind;
      if (name.size() > prefix.size() && name.compare(0, prefix.size(), prefix) == 0) {
        const long pid = detail::pid_of_suffix(std::string_view(name).substr(prefix.size()));
        if (pid > 0 && pid != static_cast<long>(::getpid()) && !detail::pid_alive(pid)) stale.push_back(it->path());
      }
    }
  }
  for (const auto& p : stale) {
    fs::remove_all(p, ec);
    if (!ec) ++n;
  }
  return n;
}

/// A sibling work directory for `dest`: `<parent>/.<name>.partial-<pid>-…` (created).
FAILBANK_DECL fs::path make_work_dir(const fs::path& dest)
#if FAILBANK_DEFINITIONS
{
  const fs::path parent = dest.parent_path().empty() ? fs::path(".") : dest.parent_path();
  detail::make_dirs(parent);
  sweep_stale_siblings(dest);
  std::string name(1, '.');  // appends, not operator+: GCC 12 -Wrestrict false positive
  name += dest.filename().string();
  name += ".partial-";
  name += detail::unique_suffix();
  const fs::path work = parent / name;
  if (::mkdir(work.c_str(), 0777) != 0) detail::throw_io(work, "cannot create the work directory", errno);
  return work;
}
#else
;
#endif

/// Removes a work directory on scope exit unless released (it is ours: make_work_dir made it).
struct WorkDirGuard {
  fs::path path;
  bool armed = true;
  WorkDirGuard() = default;
  explicit WorkDirGuard(fs::path p) : path(std::move(p)) {}
  WorkDirGuard(const WorkDirGuard&) = delete;
  WorkDirGuard& operator=(const WorkDirGuard&) = delete;
  ~WorkDirGuard() {
    if (armed && !path.empty()) {
      std::error_code ec;
      fs::remove_all(path, ec);
    }
  }
};

/// Publish the complete directory `work` at `dest` in one step (see the header comment). The old
/// tree, if any, must have passed check_output_dir; it ends up under `work`'s name and is removed.
/// With `replace` false a non-empty `dest` is refused instead.
inline void publish_dir(const fs::path& work, const fs::path& dest, bool durable = false, bool replace = true) {
  const fs::path parent = dest.parent_path().empty() ? fs::path(".") : dest.parent_path();
  if (durable) detail::fsync_dir(work);
  // rename(2) replaces an absent destination or an empty directory atomically.
  if (::rename(work.c_str(), dest.c_str()) == 0) {
    if (durable) detail::fsync_dir(parent);
    return;
  }
  const int e = errno;
  if ((e != ENOTEMPTY && e != EEXIST) || !replace) detail::throw_io(dest, "cannot publish (rename)", e);
  if (::syscall(SYS_renameat2, AT_FDCWD, work.c_str(), AT_FDCWD, dest.c_str(), 2u /* RENAME_EXCHANGE */) != 0) {
    const int e2 = errno;
    if (e2 != EINVAL && e2 != ENOSYS) detail::throw_io(dest, "cannot publish (exchange)", e2);
    // A filesystem without RENAME_EXCHANGE: move the old tree aside first. A kill between the two
    // renames leaves the old tree under `.<name>.old-<pid>-…` and nothing at dest.
    std::string name(1, '.');
    name += dest.filename().string();
    name += ".old-";
    name += detail::unique_suffix();
    const fs::path old = parent / name;
    if (::rename(dest.c_str(), old.c_str()) != 0) detail::throw_io(dest, "cannot move the old output aside", errno);
    if (::rename(work.c_str(), dest.c_str()) != 0) {
      const int e3 = errno;
      ::rename(old.c_str(), dest.c_str());
      detail::throw_io(dest, "cannot publish (rename)", e3);
    }
    if (durable) detail::fsync_dir(parent);
    std::error_code ec;
    fs::remove_all(old, ec);
    return;
  }
  if (durable) detail::fsync_dir(parent);
  std::error_code ec;
  fs::remove_all(work, ec);  // the old tree, now under the work directory's name
}

}  // namespace failbank::records

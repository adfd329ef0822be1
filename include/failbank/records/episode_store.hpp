#pragma once
// The Stage-1 episode store, schema v1 layout (reference-implementation.md §3.1):
//
//   <root>/.partial/<shard>/<episode_id>/   in progress; renamed away when complete
//   <root>/episodes/<shard>/<episode_id>/{episode.json, raw_steps.jsonl, COMPLETE[, result.json]}
//   <root>/blobs/<sha[:2]>/<sha256>.npy
//   <root>/committed/<shard>/<episode_id>   empty; this library's index of committed episodes
//
// shard = the first 2 hex characters of episode_id. The writer appends canonical-JSON RawStep
// lines under .partial/, then writes episode.json, then COMPLETE (sha256 and size of every other
// file), fsyncs, and renames the directory into episodes/. Every JSON file ends with '\n' and an
// inline result.json is named by a non-null result_ref, as the release's records/recorder.py
// writes them, so its Stage 2a reads these stores unmodified. A process killed at any point leaves
// either nothing under episodes/ or a complete episode.
//
// committed/ is this library's addition to the release's layout: one empty file per episode,
// created right after the rename that publishes it. Nothing else lists a store's episodes, so
// without it an episode folder deleted from episodes/ is simply not there; with it the reader
// refuses the missing episode by path (StoreReader::missing_episodes, part of every scan). The
// release's tools read only episodes/*/*/ and blobs/ (pipeline/build_derived.py globs
// "episodes/*/*/episode.json"), so they ignore it, and a store without committed/ (written by the
// release or by a version before it) reads as before, with a deleted episode folder then not
// detectable. A kill between the rename and the index entry leaves a readable episode that is
// not indexed (its later deletion goes unnoticed), never an entry without its episode.
//
// The reader is fail-closed: an episode without COMPLETE, with a listed file missing, a size or
// checksum mismatch, an unlisted file, a line count different from step_count, or a line that does
// not parse, is refused with a message naming its path and the reason; the rest of the store still
// loads. The reader opens files read-only and never modifies the store.
#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <condition_variable>
#include <deque>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <functional>
#include <map>
#include <mutex>
#include <optional>
#include <set>
#include <string>
#include <string_view>
#include <thread>
#include <unordered_map>
#include <unordered_set>
#include <utility>
#include <vector>

#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"
#include "failbank/records/blob_store.hpp"
#include "failbank/records/canonical_json.hpp"
#include "failbank/records/file_io.hpp"
#include "failbank/records/raw_step_json.hpp"
#include "failbank/records/schema.hpp"
#include "failbank/records/sha256.hpp"
#include "failbank/records/step_view.hpp"

namespace failbank::records {

/// The current UTC time as the release writes it ("2026-01-01T00:00:00.000000+00:00"), for
/// EpisodeRaw::started_at_utc.
inline std::string utc_now_iso() { return detail::utc_now_iso(); }

/// A fresh episode id for a new episode of run `label`: sha256("{label}|{pid}|{utc now}")[:24],
/// as the release does (§3.1). Two calls in one process differ by their microsecond timestamps;
/// for ids that must not depend on the clock, use episode_id(label, pid, any string).
FAILBANK_DECL std::string new_episode_id(std::string_view label)
#if FAILBANK_DEFINITIONS
{
  return episode_id(label, static_cast<long>(::getpid()), detail::utc_now_iso());
}
#else
;
#endif

inline constexpr const char* kEpisodeManifestFile = "episode.json";
inline constexpr const char* kCompleteFile = "COMPLETE";
inline constexpr const char* kInlineResultFile = "result.json";
/// result_ref.source of a result written into the episode directory (the release's "inline").
inline constexpr const char* kInlineResultSource = "inline";
inline constexpr const char* kChecksumsKey = "checksums";
inline constexpr const char* kSizeBytesKey = "size_bytes";
inline constexpr const char* kCompletedAtKey = "completed_at_utc";

/// The directory names of a store.
struct StoreLayout {
  std::filesystem::path root;
  std::filesystem::path episodes() const { return root / "episodes"; }
  std::filesystem::path partial() const { return root / ".partial"; }
  std::filesystem::path blobs() const { return root / "blobs"; }
  /// The index of committed episodes (see the header comment).
  std::filesystem::path committed() const { return root / "committed"; }
  std::filesystem::path committed_entry(std::string_view episode_id) const {
    return committed() / shard_of(episode_id) / std::string(episode_id);
  }
  static std::string shard_of(std::string_view episode_id) { return std::string(episode_id.substr(0, 2)); }
  std::filesystem::path episode_dir(std::string_view episode_id) const {
    return episodes() / shard_of(episode_id) / std::string(episode_id);
  }
  std::filesystem::path partial_dir(std::string_view episode_id) const {
    return partial() / shard_of(episode_id) / std::string(episode_id);
  }
};

struct EpisodeWriterOptions {
  /// fsync files and directories before the rename that publishes the episode.
  bool durable = true;
};

/// Writes one episode atomically. Not copyable; one writer per episode id.
class EpisodeWriter {
 public:
  /// `header.episode_id` must be 24 lowercase hex characters (it names the shard and directory).
  FAILBANK_DECL EpisodeWriter(std::filesystem::path root, EpisodeRaw header, EpisodeWriterOptions options = {});

  EpisodeWriter(const EpisodeWriter&) = delete;
  EpisodeWriter& operator=(const EpisodeWriter&) = delete;

  /// An uncommitted writer removes its partial directory (an exception unwound the episode).
  ~EpisodeWriter() {
    if (fd_ >= 0) ::close(fd_);
    if (!committed_) {
      std::error_code ec;
      std::filesystem::remove_all(dir_, ec);
    }
  }

  const std::string& episode_id() const noexcept { return header_.episode_id; }
  std::size_t step_count() const noexcept { return steps_; }

  /// Append one step (serialised canonically, one line). Throws invalid_argument on NaN/Inf or a
  /// step of another episode; io_error if the disk refuses.
  FAILBANK_DECL void append(const RawStep& step);

  /// Append an already-serialised canonical line (without '\n'); for tools that copy stores.
  void append_line(std::string_view canonical_line) {
    buffer_.append(canonical_line);
    buffer_ += '\n';
    ++steps_;
    if (buffer_.size() >= kFlushBytes) flush();
  }

  /// Publish the episode: an optional inline result.json, episode.json (with step_count,
  /// finalized_at_utc and, for an inline result without a caller-given result_ref, a result_ref
  /// with the result's absolute final path, sha256 and source "inline"), COMPLETE with the
  /// checksums, then the rename into episodes/. Returns the final directory.
  FAILBANK_DECL std::filesystem::path commit(std::optional<Json> inline_result = std::nullopt);

  /// Whether commit() wrote this episode's committed/ index entry (false only if the disk refused
  /// it after the episode itself was published: the episode is then readable but not indexed).
  bool indexed() const noexcept { return indexed_; }

 private:
  /// The committed/ entry, after the episode is published (never before: an entry always has
  /// its episode). One empty file per episode, so concurrent writers never share a file. A
  /// failure here does not undo the published episode; it is reported by indexed().
  void index_committed() noexcept {
    try {
      const std::filesystem::path entry = layout_.committed_entry(header_.episode_id);
      detail::make_dirs(entry.parent_path());
      const int fd = ::open(entry.c_str(), O_WRONLY | O_CREAT | O_CLOEXEC, 0644);
      if (fd < 0) return;
      ::close(fd);
      if (options_.durable) detail::fsync_dir(entry.parent_path());
      indexed_ = true;
    } catch (...) {
    }
  }

  void flush() {
    if (buffer_.empty()) return;
    detail::write_all(fd_, buffer_, dir_ / header_.steps_file);
    steps_hash_.update(buffer_);
    steps_bytes_ += buffer_.size();
    buffer_.clear();
  }

  static constexpr std::size_t kFlushBytes = 1u << 20;
  StoreLayout layout_;
  EpisodeRaw header_;
  EpisodeWriterOptions options_;
  std::filesystem::path dir_;
  int fd_ = -1;
  std::string buffer_;
  std::string line_;
  Sha256 steps_hash_;
  std::size_t steps_bytes_ = 0;
  std::size_t steps_ = 0;
  bool committed_ = false;
  bool indexed_ = false;
};

#if FAILBANK_DEFINITIONS
FAILBANK_DECL EpisodeWriter::EpisodeWriter(std::filesystem::path root, EpisodeRaw header, EpisodeWriterOptions options)
    : layout_{std::move(root)}, header_(std::move(header)), options_(options) {
  if (!is_lower_hex(header_.episode_id, 24))
    throw invalid_argument(ErrorSite{"", header_.episode_id, keys::episode_id}, "episode_id must be 24 lowercase hex characters");
  dir_ = layout_.partial_dir(header_.episode_id);
  if (std::filesystem::exists(layout_.episode_dir(header_.episode_id)))
    throw invalid_argument(ErrorSite{layout_.episode_dir(header_.episode_id).string(), header_.episode_id, ""},
                           "an episode with this id is already committed");
  std::error_code ec;
  std::filesystem::remove_all(dir_, ec);  // a stale partial of a crashed writer with this id
  detail::make_dirs(dir_);
  const std::filesystem::path steps = dir_ / header_.steps_file;
  fd_ = ::open(steps.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
  if (fd_ < 0) detail::throw_io(steps, "cannot create", errno);
  buffer_.reserve(kFlushBytes + (64u << 10));  // never regrown: appends stay copies, not reallocations
}

FAILBANK_DECL void EpisodeWriter::append(const RawStep& step) {
  if (committed_) throw invalid_argument("EpisodeWriter::append after commit");
  if (step.episode_id != header_.episode_id)
    throw invalid_argument(ErrorSite{"", "row " + std::to_string(steps_), keys::episode_id},
                           "step belongs to episode '" + step.episode_id + "', writer is for '" + header_.episode_id + "'");
  // Into a scratch line first: a NaN throws midway and must not leave half a line behind.
  line_.clear();
  append_raw_step_json(line_, step);  // = canonical_json(to_json_value(step)), without the tree
  buffer_ += line_;
  buffer_ += '\n';
  ++steps_;
  if (buffer_.size() >= kFlushBytes) flush();
}

FAILBANK_DECL std::filesystem::path EpisodeWriter::commit(std::optional<Json> inline_result) {
  if (committed_) throw invalid_argument("EpisodeWriter::commit called twice");
  flush();
  if (options_.durable) detail::fsync_fd(fd_, dir_ / header_.steps_file);
  ::close(fd_);
  fd_ = -1;

  header_.step_count = static_cast<std::int64_t>(steps_);
  if (header_.finalized_at_utc.empty()) header_.finalized_at_utc = detail::utc_now_iso();
  const std::filesystem::path final_dir = layout_.episode_dir(header_.episode_id);
  // Every JSON file ends with '\n', as the release's recorder writes them (records/recorder.py).
  std::string result_text;
  if (inline_result) {
    result_text = canonical_json(*inline_result) + "\n";
    detail::write_new_file(dir_ / kInlineResultFile, result_text, options_.durable);
    // The release's Stage 2a finds the outcome only through result_ref.path (it never looks for
    // an inline file), so the reference names the file where it will live after the rename.
    if (!header_.result_ref)
      header_.result_ref = ResultRef{std::filesystem::absolute(final_dir / kInlineResultFile).string(),
                                     sha256_hex(result_text), kInlineResultSource};
  }
  const std::string manifest = canonical_json(to_json_value(header_)) + "\n";
  detail::write_new_file(dir_ / kEpisodeManifestFile, manifest, options_.durable);

  Json checksums = Json::object();
  checksums[kEpisodeManifestFile] = Json{{keys::sha256, sha256_hex(manifest)}, {kSizeBytesKey, manifest.size()}};
  checksums[header_.steps_file] = Json{{keys::sha256, steps_hash_.hex_digest()}, {kSizeBytesKey, steps_bytes_}};
  if (inline_result)
    checksums[kInlineResultFile] = Json{{keys::sha256, sha256_hex(result_text)}, {kSizeBytesKey, result_text.size()}};
  const Json complete{{keys::schema_version, std::string(kRawSchemaVersion)},
                      {keys::episode_id, header_.episode_id},
                      {keys::step_count, header_.step_count},
                      {kChecksumsKey, std::move(checksums)},
                      {kCompletedAtKey, detail::utc_now_iso()}};
  detail::write_new_file(dir_ / kCompleteFile, canonical_json(complete) + "\n", options_.durable);
  if (options_.durable) detail::fsync_dir(dir_);

  detail::make_dirs(final_dir.parent_path());
  if (::rename(dir_.c_str(), final_dir.c_str()) != 0) detail::throw_io(final_dir, "cannot publish episode (rename)", errno);
  if (options_.durable) {
    detail::fsync_dir(final_dir.parent_path());
    detail::fsync_dir(dir_.parent_path());
  }
  committed_ = true;
  index_committed();
  return final_dir;
}
#endif

// ---- reading -------------------------------------------------------------------------------------

/// Why an episode was refused. `message()` = "<path>: <reason>".
struct Refusal {
  std::filesystem::path path;
  std::string reason;
  std::string message() const { return path.string() + ": " + reason; }
};

struct LoadedEpisode {
  std::filesystem::path dir;
  EpisodeRaw manifest;
  std::vector<RawStep> steps;
  Json complete;                       ///< the COMPLETE marker (checksums of every file)
  std::vector<std::string> step_lines; ///< the raw lines, if ReaderOptions::keep_lines
};

struct ReaderOptions {
  /// Parse raw_steps.jsonl into RawStep values (off: only checksums and the line count).
  bool parse_steps = true;
  /// Also check every blob a step references (size and sha256), once per distinct blob: a missing
  /// or damaged blob refuses the episode, naming the blob's path. On by default (fail closed);
  /// turn it off only for speed on a store whose blobs are verified otherwise.
  bool verify_blobs = true;
  /// Keep the verified raw lines (for tools that copy or re-hash).
  bool keep_lines = false;
  /// Threads that load and verify episodes in for_each / load_all: 0 and 1 = everything in the
  /// calling thread (measured fastest on the 2-core machine: 1.06 s vs 1.33-1.99 s CPU and 1.55 s
  /// vs 2.0-3.0 s wall for 60k records, benchmarks/records/RESULTS.md), N > 1 = N loader threads. The visitor always runs in the calling thread, one
  /// episode at a time, in episode_dirs() order, so results do not depend on this number.
  unsigned threads = 0;
};

/// The outcome of loading one episode directory: exactly one of the two is set.
struct EpisodeLoad {
  std::optional<LoadedEpisode> episode;
  std::optional<Refusal> refusal;
};

/// Summary of a scan over the whole store.
struct StoreScan {
  std::size_t episodes_loaded = 0;
  std::size_t steps_loaded = 0;
  std::vector<Refusal> refusals;
};

/// Per-thread buffers of the reader, reused across episodes (a 300-step raw_steps.jsonl is ~2 MB).
struct ReaderScratch {
  detail::ByteBuffer file;
  std::vector<std::size_t> line_ends;
  RawStep step;  ///< parse target when steps are verified but not kept
  StepSpanMemo span_memo;  ///< load_view's, cleared for every episode
};

/// One verified episode as step views over its verified raw_steps.jsonl bytes (step_view.hpp),
/// for the Stage 2 pipeline: the same checks as a LoadedEpisode, no RawStep per canonical line.
struct EpisodeView {
  std::filesystem::path dir;
  EpisodeRaw manifest;
  Json complete;
  std::vector<StepView> steps;
  /// The fully parsed steps of the lines that are not provably canonical (StepView::full points
  /// here; a deque, so the pointers stay valid while it grows).
  std::deque<RawStep> fallback;
};

/// Buffers of StoreReader::load_view, reused across episodes; `episode` (and every view in it)
/// is valid until the next load_view with this scratch.
struct ViewScratch {
  ReaderScratch reader;
  EpisodeView episode;
};

namespace detail {

/// Digests of blobs already verified during a scan, shared by the loading threads. A blob is
/// hashed once per store, not once per episode or step. Kept per blob: its file size and its
/// .npy data bytes, the two meanings a reference's nbytes may have (blob_store.hpp).
class VerifiedBlobs {
 public:
  struct Sizes {
    std::int64_t file = 0;
    std::int64_t data = 0;
    bool fits(std::int64_t nbytes) const { return nbytes == file || nbytes == data; }
  };
  /// The verified sizes of blob `sha`, if it was verified.
  std::optional<Sizes> find(std::string_view sha) const {
    std::lock_guard<std::mutex> lk(m_);
    auto it = sizes_.find(sha);
    if (it == sizes_.end()) return std::nullopt;
    return it->second;
  }
  void insert(std::string_view sha, Sizes sizes) {
    std::lock_guard<std::mutex> lk(m_);
    sizes_.emplace(std::string(sha), sizes);
  }

 private:
  mutable std::mutex m_;
  std::map<std::string, Sizes, std::less<>> sizes_;
};

/// True iff `path` is blobs/-relative "<sha[:2]>/<sha>.npy" (BlobStore::relative_path, without
/// building the string).
inline bool blob_path_matches(std::string_view path, std::string_view sha) {
  return path.size() == sha.size() + 7 && sha.size() >= 2 && path.compare(0, 2, sha.substr(0, 2)) == 0 && path[2] == '/' &&
         path.compare(3, sha.size(), sha) == 0 && path.compare(3 + sha.size(), 4, ".npy") == 0;
}

}  // namespace detail

namespace detail {
/// Why `text` does not parse, as nlohmann's parser says it: "... parse error at line L, column
/// C: ..." (1-based, the column counting bytes).
inline std::string json_error_position(std::string_view text) {
  try {
    const Json j = Json::parse(text);
    (void)j;
  } catch (const std::exception& e) {
    return e.what();
  }
  return "parses";
}
}  // namespace detail

class StoreReader {
 public:
  explicit StoreReader(std::filesystem::path root, ReaderOptions options = {})
      : layout_{std::move(root)}, options_(options), blobs_(layout_.blobs(), BlobStoreOptions{false}) {}

  const StoreLayout& layout() const noexcept { return layout_; }
  const ReaderOptions& options() const noexcept { return options_; }

  /// Every episodes/<shard>/<id> directory, sorted (deterministic order). .partial/ is ignored.
  std::vector<std::filesystem::path> episode_dirs() const {
    std::vector<std::filesystem::path> out;
    std::error_code ec;
    if (!std::filesystem::is_directory(layout_.episodes(), ec)) return out;
    for (const auto& shard : std::filesystem::directory_iterator(layout_.episodes(), ec)) {
      if (!shard.is_directory(ec)) continue;
      for (const auto& ep : std::filesystem::directory_iterator(shard.path(), ec)) out.push_back(ep.path());
    }
    std::sort(out.begin(), out.end());
    return out;
  }

  /// The episode ids of the committed/ index, sorted (empty for a store without one).
  std::vector<std::string> committed_ids() const {
    std::vector<std::string> out;
    std::error_code ec;
    for (std::filesystem::directory_iterator s(layout_.committed(), ec), end; !ec && s != end; s.increment(ec)) {
      std::error_code ec2;
      for (std::filesystem::directory_iterator e(s->path(), ec2), end2; !ec2 && e != end2; e.increment(ec2)) {
        std::string id = e->path().filename().string();
        if (is_lower_hex(id, 24) && StoreLayout::shard_of(id) == s->path().filename().string()) out.push_back(std::move(id));
      }
    }
    std::sort(out.begin(), out.end());
    return out;
  }

  /// A refusal for every episode the committed/ index lists whose folder is not in episodes/
  /// (deleted or moved after its commit), in id order, each naming the missing folder. Empty
  /// for a store without the index (nothing to compare against). for_each includes these.
  std::vector<Refusal> missing_episodes() const {
    std::vector<Refusal> out;
    for (const auto& id : committed_ids()) {
      const std::filesystem::path dir = layout_.episode_dir(id);
      std::error_code ec;
      if (std::filesystem::is_directory(dir, ec)) continue;
      out.push_back(Refusal{dir, "episode folder missing: the store's committed/ index lists it (written when it was "
                                 "committed), but the folder is gone; if it was removed on purpose, remove " +
                                     layout_.committed_entry(id).string() + " too"});
    }
    return out;
  }

  /// Load and verify one episode directory. Bad data never throws: it is a Refusal. Safe to call
  /// from several threads at once (on one reader or several); each thread reuses its own file
  /// buffer across calls.
  EpisodeLoad load(const std::filesystem::path& dir) {
    thread_local ReaderScratch scratch;
    return load(dir, scratch);
  }

  /// The same with caller-owned buffers.
  EpisodeLoad load(const std::filesystem::path& dir, ReaderScratch& scratch) {
    EpisodeLoad out;
    try {
      std::string reason;
      LoadedEpisode ep = load_checked(dir, scratch, reason);
      if (!reason.empty()) out.refusal = Refusal{dir, reason};
      else out.episode = std::move(ep);
    } catch (const std::exception& e) {
      out.refusal = Refusal{dir, e.what()};
    }
    return out;
  }

  /// Load and verify one episode as step views into `vs.episode` (valid until the next call
  /// with `vs`): the same fail-closed checks and refusal messages as load(); a line that is not
  /// provably canonical is parsed in full (StepView::full). ReaderOptions::parse_steps and
  /// keep_lines do not apply (the views are the parse, the lines stay in `vs`); verify_blobs does.
  /// Returns the refusal, or nothing when the episode loaded.
  std::optional<Refusal> load_view(const std::filesystem::path& dir, ViewScratch& vs) {
    EpisodeView& ep = vs.episode;
    ep.steps.clear();
    ep.fallback.clear();
    ep.manifest = EpisodeRaw{};
    ep.complete = Json();
    try {
      std::string reason;
      std::string_view steps_text;
      if (verify_files(dir, vs.reader, reason, ep, steps_text)) view_lines(dir, vs.reader, steps_text, ep, reason);
      if (!reason.empty()) return Refusal{dir, reason};
    } catch (const std::exception& e) {
      return Refusal{dir, e.what()};
    }
    return std::nullopt;
  }

  /// Visit every good episode in episode_dirs() order; refused ones are collected in the returned
  /// scan. Episodes are loaded and verified by ReaderOptions::threads threads a few episodes
  /// ahead of the visitor, which runs in the calling thread. An exception from the visitor stops
  /// the loaders and propagates.
  StoreScan for_each(const std::function<void(LoadedEpisode&&)>& visit) {
    StoreScan scan = for_each_present(visit);
    for (auto& r : missing_episodes()) scan.refusals.push_back(std::move(r));
    return scan;
  }

  /// Load every good episode into memory.
  std::pair<std::vector<LoadedEpisode>, StoreScan> load_all() {
    std::vector<LoadedEpisode> eps;
    StoreScan scan = for_each([&](LoadedEpisode&& e) { eps.push_back(std::move(e)); });
    return {std::move(eps), std::move(scan)};
  }

 private:
  /// for_each over the episode folders that are there (without the missing-episode check).
  FAILBANK_DECL StoreScan for_each_present(const std::function<void(LoadedEpisode&&)>& visit);

  // Each file is read once into the thread's buffer; its size and sha256 are checked on that
  // buffer and raw_steps.jsonl is split and parsed from the same bytes.
  FAILBANK_DECL LoadedEpisode load_checked(const std::filesystem::path& dir, ReaderScratch& scratch, std::string& reason);

  void view_lines(const std::filesystem::path& dir, ReaderScratch& scratch, std::string_view steps_text, EpisodeView& ep,
                  std::string& reason) {
    const std::string dir_id = dir.filename().string();
    const std::vector<std::size_t>& ends = scratch.line_ends;
    const std::size_t lines = ends.size();
    ep.steps.reserve(lines);
    BlobsSeen seen;
    SpansSeen spans_ok;
    StepSpanMemo& memo = scratch.span_memo;  // views into this episode's steps_text
    memo.clear();
    std::size_t start = 0;
    for (std::size_t row = 0; row < lines; ++row) {
      const std::string_view line(steps_text.data() + start, ends[row] - start);
      start = ends[row] + 1;
      StepView& v = ep.steps.emplace_back();
      if (!parse_step_view(line, v, memo)) {
        RawStep& s = ep.fallback.emplace_back();
        if (!try_parse_canonical_raw_step(line, s))
          s = parse_raw_step_line_general(line, ErrorSite{(dir / ep.manifest.steps_file).string(), "row " + std::to_string(row), ""});
        v = view_of(s);
      }
      if (v.episode_id != dir_id) {
        reason = "row " + std::to_string(row) + ": episode_id '" + std::string(v.episode_id) + "' of another episode";
        return;
      }
      if (options_.verify_blobs) {
        // A fast-path view's reference members are canonical spans: read the few fields the
        // check needs from them instead of parsing the whole line again (which doubled the
        // read's CPU time).
        std::string why;
        if (v.full) {
          why = verify_step_blobs(*v.full, seen);
        } else {
          // A member the view parser found in its memo (bytes equal to an earlier line's) whose
          // blobs passed then holds the same references: nothing to check again.
          auto member = [&](std::size_t m, std::string_view span, std::string_view field, bool is_map) {
            StepSpanMemo::Entry* e = memo.hit[m];
            if (e && e->blobs_verified) return std::string();
            std::string w = verify_span_once(span, field, is_map, seen, spans_ok);
            if (w.empty() && e) e->blobs_verified = true;
            return w;
          };
          why = member(2, v.text.raw_observation_refs, keys::raw_observation_refs, true);
          if (why.empty()) why = member(0, v.text.model_input_refs, keys::model_input_refs, true);
          if (why.empty()) why = member(1, v.text.nominal_action_chunk_ref, keys::nominal_action_chunk_ref, false);
        }
        if (!why.empty()) {
          reason = "row " + std::to_string(row) + ": " + why;
          return;
        }
      }
    }
  }

  /// Everything the reader checks before the lines are parsed: COMPLETE, the listing, sizes and
  /// sha256 of every file, episode.json, the trailing newline and the line count. On success
  /// `ep` has dir, manifest and complete, `steps_text` is the verified raw_steps.jsonl (in
  /// scratch.file) and scratch.line_ends its line ends; otherwise `reason` says why.
  template <class Episode>
  bool verify_files(const std::filesystem::path& dir, ReaderScratch& scratch, std::string& reason, Episode& ep,
                    std::string_view& steps_text_out) {
    ep.dir = dir;
    const std::string dir_id = dir.filename().string();
    const std::filesystem::path complete_path = dir / kCompleteFile;
    std::error_code ec;
    if (!std::filesystem::is_regular_file(complete_path, ec)) {
      reason = "missing COMPLETE marker (episode never finished writing)";
      return false;
    }
    const std::string complete_text = detail::read_file(complete_path);
    Json complete = Json::parse(complete_text, nullptr, /*allow_exceptions=*/false);
    if (complete.is_discarded()) {
      reason = "COMPLETE is not valid JSON: " + detail::json_error_position(complete_text);
      return false;
    }
    if (!complete.is_object()) {
      reason = "COMPLETE is not a JSON object";
      return false;
    }
    auto str_at = [&](const char* k) -> std::optional<std::string> {
      auto it = complete.find(k);
      if (it == complete.end() || !it->is_string()) return std::nullopt;
      return it->get<std::string>();
    };
    if (str_at(keys::schema_version) != std::string(kRawSchemaVersion)) {
      reason = "COMPLETE: missing or unknown schema_version";
      return false;
    }
    if (str_at(keys::episode_id) != dir_id) {
      reason = "COMPLETE: episode_id does not match the directory name '" + dir_id + "'";
      return false;
    }
    auto sc = complete.find(keys::step_count);
    if (sc == complete.end() || !sc->is_number_integer() || sc->get<std::int64_t>() < 0) {
      reason = "COMPLETE: missing or invalid step_count";
      return false;
    }
    const auto step_count = sc->get<std::int64_t>();
    auto cs = complete.find(kChecksumsKey);
    if (cs == complete.end() || !cs->is_object()) {
      reason = "COMPLETE: missing checksums";
      return false;
    }

    // Every file in the directory must be listed (or be COMPLETE itself): an unlisted file means
    // something wrote into a published episode.
    std::set<std::string> present;
    for (const auto& f : std::filesystem::directory_iterator(dir, ec)) present.insert(f.path().filename().string());
    for (const auto& name : present) {
      if (name != kCompleteFile && !cs->contains(name)) {
        reason = "file '" + name + "' is not listed in COMPLETE";
        return false;
      }
    }
    std::string manifest_text;
    std::string steps_name;  // the file that is not episode.json / result.json
    detail::ByteBuffer& bytes = scratch.file;
    detail::ByteBuffer other;  // episode.json / result.json (small)
    for (auto it = cs->begin(); it != cs->end(); ++it) {
      const std::string& name = it.key();
      if (name.empty() || name.find('/') != std::string::npos || name == "." || name == ".." || name == kCompleteFile) {
        reason = "COMPLETE lists an invalid file name '" + name + "'";
        return false;
      }
      const Json& entry = it.value();
      if (!entry.is_object() || !entry.contains(keys::sha256) || !entry[keys::sha256].is_string() ||
          !entry.contains(kSizeBytesKey) || !entry[kSizeBytesKey].is_number_integer()) {
        reason = "COMPLETE: malformed checksum entry for '" + name + "'";
        return false;
      }
      if (!present.count(name)) {
        reason = "listed file '" + name + "' is missing";
        return false;
      }
      // A second steps-like file is still verified; the listing check below refuses the episode.
      const bool is_steps = name != kEpisodeManifestFile && name != kInlineResultFile && steps_name.empty();
      detail::ByteBuffer& buf = is_steps ? bytes : other;
      detail::read_file_into(dir / name, buf);
      if (static_cast<std::int64_t>(buf.size()) != entry[kSizeBytesKey].get<std::int64_t>()) {
        reason = "size mismatch for '" + name + "': " + std::to_string(buf.size()) + " bytes on disk, COMPLETE says " +
                 std::to_string(entry[kSizeBytesKey].get<std::int64_t>());
        return false;
      }
      if (sha256_hex(buf.view()) != entry[keys::sha256].get_ref<const std::string&>()) {
        reason = "sha256 mismatch for '" + name + "'";
        return false;
      }
      if (name == kEpisodeManifestFile) manifest_text.assign(buf.data(), buf.size());
      else if (is_steps) steps_name = name;  // the steps file (name from episode.json, checked below)
    }
    if (!cs->contains(kEpisodeManifestFile)) {
      reason = "COMPLETE does not list episode.json";
      return false;
    }
    const ErrorSite msite{(dir / kEpisodeManifestFile).string(), dir_id, ""};
    ep.manifest = parse_episode_raw(Json::parse(manifest_text), msite);
    if (ep.manifest.episode_id != dir_id) {
      reason = "episode.json: episode_id does not match the directory name";
      return false;
    }
    if (!cs->contains(ep.manifest.steps_file) || cs->size() > 3 ||
        (cs->size() == 3 && !cs->contains(kInlineResultFile))) {
      reason = "COMPLETE must list exactly episode.json, " + ep.manifest.steps_file + " and optionally result.json";
      return false;
    }
    if (ep.manifest.step_count != step_count) {
      reason = "step_count in episode.json (" + std::to_string(ep.manifest.step_count) + ") differs from COMPLETE (" +
               std::to_string(step_count) + ")";
      return false;
    }
    // The steps buffer holds the steps file iff it was listed (checked above).
    const std::string_view steps_text = steps_name.empty() ? std::string_view{} : bytes.view();

    // Line count: every line ends with '\n' (memchr: the lines are ~6 KB).
    std::vector<std::size_t>& ends = scratch.line_ends;
    ends.clear();
    {
      const char* b = steps_text.data();
      const char* e = b + steps_text.size();
      for (const char* q = b; q < e;) {
        const void* nl = std::memchr(q, '\n', static_cast<std::size_t>(e - q));
        if (!nl) break;
        const char* at = static_cast<const char*>(nl);
        ends.push_back(static_cast<std::size_t>(at - b));
        q = at + 1;
      }
    }
    const std::size_t lines = ends.size();
    if (!steps_text.empty() && steps_text.back() != '\n') {
      reason = "raw_steps.jsonl does not end with a newline (truncated?)";
      return false;
    }
    if (static_cast<std::int64_t>(lines) != step_count) {
      reason = "raw_steps.jsonl has " + std::to_string(lines) + " lines, step_count is " + std::to_string(step_count);
      return false;
    }
    steps_text_out = steps_text;
    ep.complete = std::move(complete);
    return true;
  }

  /// Hash of a blob digest for the per-episode seen-set: its first 16 hex characters already
  /// spread uniformly (they are SHA-256 output).
  struct ShaPrefixHash {
    std::size_t operator()(const std::string& s) const noexcept {
      return std::hash<std::string_view>{}(std::string_view(s).substr(0, 16));
    }
  };
  /// (sha, nbytes) pairs already checked in this episode; a step reuses its episode's few blobs.
  using BlobsSeen = std::unordered_map<std::string, std::int64_t, ShaPrefixHash>;

  /// Reference spans of this episode already verified, by their bytes (views into the episode's
  /// verified raw_steps.jsonl, alive while its lines are checked).
  using SpansSeen = std::unordered_set<std::string_view>;

  /// verify_span_blobs, skipped for a span whose exact bytes already passed in this episode:
  /// steps between two policy calls repeat the call's model_input_refs and action-chunk
  /// reference byte for byte, and equal bytes are equal references. On bench_admit_pass's store
  /// (4 blob sets per episode) it cut the check's own instructions from 62.3 M to 15.0 M per
  /// 3,600 steps (callgrind; benchmarks/admit/RESULTS.md).
  std::string verify_span_once(std::string_view span, std::string_view field, bool is_map, BlobsSeen& seen,
                               SpansSeen& spans_ok) {
    if (span.size() < 16) return verify_span_blobs(span, field, is_map, seen);  // null / {}: nothing to remember
    if (spans_ok.count(span)) return {};
    std::string why = verify_span_blobs(span, field, is_map, seen);
    if (why.empty()) spans_ok.insert(span);
    return why;
  }

  /// The blob references in one canonical span of a fast-path view (a blob map {"key":{ref},…},
  /// one ref object, or null), checked as verify_step_blobs checks them. The view parser proved
  /// the span canonical (sorted keys, no whitespace, strings without '"'), so each ref object
  /// reads …"nbytes":N,"path":"…","shape":[…],"sha256":"…"} in this order.
  std::string verify_span_blobs(std::string_view span, std::string_view field, bool is_map, BlobsSeen& seen) {
    constexpr std::string_view kNbytes = "\"nbytes\":", kPath = "\"path\":\"", kSha = "\"sha256\":\"";
    std::size_t pos = 0;
    thread_local BlobRef r;  // keeps its strings' capacity: no allocation per reference
    for (;;) {
      const std::size_t nb = span.find(kNbytes, pos);
      if (nb == std::string_view::npos) return {};
      std::size_t p = nb + kNbytes.size();
      if (p >= span.size() || !(span[p] == '-' || (span[p] >= '0' && span[p] <= '9'))) {  // a map key "nbytes"
        pos = p;
        continue;
      }
      const bool neg = span[p] == '-';
      if (neg) ++p;
      std::int64_t n = 0;
      for (; p < span.size() && span[p] >= '0' && span[p] <= '9'; ++p) n = n * 10 + (span[p] - '0');
      const std::size_t pa = span.find(kPath, p);
      const std::size_t pe = pa == std::string_view::npos ? pa : span.find('"', pa + kPath.size());
      const std::size_t sh = pe == std::string_view::npos ? pe : span.find(kSha, pe);
      const std::size_t se = sh == std::string_view::npos ? sh : span.find('"', sh + kSha.size());
      if (se == std::string_view::npos) return std::string(field) + ": malformed blob reference";
      r.nbytes = neg ? -n : n;
      r.path.assign(span.substr(pa + kPath.size(), pe - pa - kPath.size()));
      r.sha256.assign(span.substr(sh + kSha.size(), se - sh - kSha.size()));
      if (std::string why = check_ref(r, seen); !why.empty()) {
        std::string where(field);
        const std::size_t obj = span.rfind('{', nb);
        if (is_map && obj != std::string_view::npos && obj >= 3 && span[obj - 1] == ':' && span[obj - 2] == '"') {
          const std::size_t kq = span.rfind('"', obj - 3);
          if (kq != std::string_view::npos) {
            where += '.';
            where += span.substr(kq + 1, obj - 3 - kq);
          }
        }
        where += ": ";
        where += why;
        return where;
      }
      pos = se + 1;
    }
  }

  std::string check_ref(const BlobRef& r, BlobsSeen& seen) {
    if (auto it = seen.find(r.sha256); it != seen.end() && it->second == r.nbytes && detail::blob_path_matches(r.path, r.sha256))
      return {};
    // The reference's own form first (as BlobStore::check), then the store-wide cache of
    // hashed blobs, then the file itself.
    if (!is_lower_hex(r.sha256, 64)) return "blob reference has a malformed sha256 '" + r.sha256 + "'";
    if (!detail::blob_path_matches(r.path, r.sha256)) return "blob path '" + r.path + "' does not match its sha256";
    if (const auto sizes = verified_.find(r.sha256)) {
      if (!sizes->fits(r.nbytes))
        return "blob " + (blobs_.dir() / r.path).string() + " has " + std::to_string(sizes->data) + " data bytes (" +
               std::to_string(sizes->file) + " file bytes), reference nbytes says " + std::to_string(r.nbytes);
    } else {
      detail::VerifiedBlobs::Sizes got;
      std::string why = blobs_.check(r, &got.file, &got.data);
      if (!why.empty()) return why;
      verified_.insert(r.sha256, got);
    }
    seen.insert_or_assign(r.sha256, r.nbytes);
    return {};
  }

  std::string verify_step_blobs(const RawStep& s, BlobsSeen& seen) {
    auto check = [&](const BlobRef& r) { return check_ref(r, seen); };
    for (const auto& [k, r] : s.raw_observation_refs)
      if (auto w = check(r); !w.empty()) return "raw_observation_refs." + k + ": " + w;
    for (const auto& [k, r] : s.model_input_refs)
      if (auto w = check(r); !w.empty()) return "model_input_refs." + k + ": " + w;
    if (s.nominal_action_chunk_ref)
      if (auto w = check(*s.nominal_action_chunk_ref); !w.empty()) return "nominal_action_chunk_ref: " + w;
    return {};
  }

  StoreLayout layout_;
  ReaderOptions options_;
  BlobStore blobs_;
  detail::VerifiedBlobs verified_;
};

#if FAILBANK_DEFINITIONS
FAILBANK_DECL StoreScan StoreReader::for_each_present(const std::function<void(LoadedEpisode&&)>& visit) {
  const std::vector<std::filesystem::path> dirs = episode_dirs();
  StoreScan scan;
  auto take = [&](EpisodeLoad&& l) {
    if (l.refusal) {
      scan.refusals.push_back(std::move(*l.refusal));
      return;
    }
    ++scan.episodes_loaded;
    scan.steps_loaded += l.episode->steps.size();
    if (!options_.parse_steps) scan.steps_loaded += static_cast<std::size_t>(l.episode->manifest.step_count);
    visit(std::move(*l.episode));
  };
  unsigned nt = options_.threads;
  if (nt == 0) nt = 1;
  if (nt > dirs.size()) nt = static_cast<unsigned>(dirs.size());
  if (nt <= 1) {
    ReaderScratch scratch;
    for (const auto& dir : dirs) take(load(dir, scratch));
    return scan;
  }

  // Loaders claim episode indices in order and park results in a ring of `window` slots;
  // index i may only be claimed once i - window has been visited, which bounds memory. After
  // the visit, what is left of an episode goes back to the thread that loaded it to be freed
  // there: glibc frees of another thread's allocations take the arena lock and measured ~40%
  // more CPU for the whole read than a single thread.
  const std::size_t window = 2 * static_cast<std::size_t>(nt) + 2;
  struct Slot {
    EpisodeLoad load;
    unsigned owner = 0;
  };
  std::vector<std::optional<Slot>> slots(window);
  std::vector<std::vector<LoadedEpisode>> graves(nt);  // per loader, guarded by m
  std::mutex m;
  std::condition_variable ready, space;
  std::size_t next_claim = 0, next_visit = 0;
  bool stop = false;
  auto loader = [&](unsigned self) {
    ReaderScratch scratch;
    std::vector<LoadedEpisode> dead;
    for (;;) {
      std::size_t i = 0;
      {
        std::unique_lock<std::mutex> lk(m);
        space.wait(lk, [&] { return stop || next_claim >= dirs.size() || next_claim < next_visit + window; });
        dead.swap(graves[self]);
        if (stop || next_claim >= dirs.size()) break;
        i = next_claim++;
      }
      dead.clear();
      EpisodeLoad l = load(dirs[i], scratch);
      {
        std::lock_guard<std::mutex> lk(m);
        slots[i % window] = Slot{std::move(l), self};
      }
      ready.notify_all();
    }
    dead.clear();
  };
  std::vector<std::thread> pool;
  auto shutdown = [&] {
    {
      std::lock_guard<std::mutex> lk(m);
      stop = true;
    }
    space.notify_all();
    for (auto& t : pool) t.join();
    pool.clear();
  };
  try {
    for (unsigned t = 0; t < nt; ++t) pool.emplace_back(loader, t);
    for (std::size_t i = 0; i < dirs.size(); ++i) {
      Slot slot;
      {
        std::unique_lock<std::mutex> lk(m);
        ready.wait(lk, [&] { return slots[i % window].has_value(); });
        slot = std::move(*slots[i % window]);
        slots[i % window].reset();
        next_visit = i + 1;
      }
      const bool good = slot.load.episode.has_value();
      take(std::move(slot.load));
      {
        std::lock_guard<std::mutex> lk(m);
        if (good) graves[slot.owner].push_back(std::move(*slot.load.episode));
      }
      space.notify_all();
    }
  } catch (...) {
    shutdown();
    throw;
  }
  shutdown();
  return scan;
}

FAILBANK_DECL LoadedEpisode StoreReader::load_checked(const std::filesystem::path& dir, ReaderScratch& scratch,
                                                    std::string& reason) {
  LoadedEpisode ep;
  std::string_view steps_text;
  if (!verify_files(dir, scratch, reason, ep, steps_text)) return ep;
  const std::string dir_id = dir.filename().string();
  const std::vector<std::size_t>& ends = scratch.line_ends;
  const std::size_t lines = ends.size();
  const bool parse = options_.parse_steps || options_.verify_blobs;
  if (options_.parse_steps) ep.steps.reserve(lines);
  if (options_.keep_lines) ep.step_lines.reserve(lines);
  BlobsSeen seen;
  std::size_t start = 0;
  for (std::size_t row = 0; row < lines; ++row) {
    const std::string_view line(steps_text.data() + start, ends[row] - start);
    if (parse) {
      RawStep& s = options_.parse_steps ? ep.steps.emplace_back() : scratch.step;
      // Fast path for canonical lines; the general parser for anything else, whose
      // format_error (file, row, field) becomes the refusal reason in load().
      if (!try_parse_canonical_raw_step(line, s))
        s = parse_raw_step_line_general(line, ErrorSite{(dir / ep.manifest.steps_file).string(), "row " + std::to_string(row), ""});
      if (s.episode_id != dir_id) {
        reason = "row " + std::to_string(row) + ": episode_id '" + s.episode_id + "' of another episode";
        return ep;
      }
      if (options_.verify_blobs) {
        std::string why = verify_step_blobs(s, seen);
        if (!why.empty()) {
          reason = "row " + std::to_string(row) + ": " + why;
          return ep;
        }
      }
    }
    if (options_.keep_lines) ep.step_lines.emplace_back(line);
    start = ends[row] + 1;
  }
  return ep;
}
#endif

}  // namespace failbank::records

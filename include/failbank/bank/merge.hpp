#pragma once
// Stage 3: accumulate rounds into one bank (release `failbank-merge-bank`,
// reference-implementation.md §5 "Merge").
//
// For split ∈ (train.jsonl, validation.jsonl), then for each round in the given order: a record
// whose record_id was already seen is skipped (first round wins), else it is tagged
// `bank_round = <tag>` and appended. As in the release, ONE seen-set is shared by both splits, so
// a record can never sit in the bank's train and validation at once; `DedupScope::per_split`
// keeps one set per split instead. The output is the concatenation in round order.
//
// Also, as in the release: the blob stores are unioned (hard links, no clobber; content
// addressing means equal names are equal bytes, which `verify_blobs` checks), `episodes/<tag>` is
// a symlink to each round's episodes/ (provenance only), and derived/* top-level files are copied
// from round 1. Asserts: every round has the fold's train.jsonl and contributed ≥ 1 train record,
// and the merged train set has ≥ 1 triggered S1_early record. Added here (with `verify_blobs`):
// every blob a bank record references must come from some round's blobs/, else the merge fails
// naming the first missing blob, never a bank with records but no observations.
//
// Added here: `bank_manifest.json`, the provenance of the merge (rounds in order with their
// source paths and the sha256/size of every fold file read, records in/added/duplicate per
// split, counts per stage and triggered/quiet per split and per round, blob counts). It has no
// timestamps, so merging the same rounds twice gives the same bank byte for byte. The bank is
// built in a sibling temp directory and published with one rename (records/output_guard.hpp), so
// a crash never leaves half a bank; `out` may not overlap a round, and an existing `out` is
// replaced only if merge wrote it (its `.failbank-writer` marker) or it is empty.
//
// Lines are written canonically (sorted keys, compact); the release rewrites them with Python's
// default json.dumps (insertion order, spaces). Both parse to the same records. With
// `MergeOptions::release_json` (`failbank merge --release-compat`) the lines are the release's
// bytes: each source line re-spelled by records::append_python_dumps with bank_round set as
// `r["bank_round"] = tag` sets it (in place when present, else appended last).
#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstdint>
#include <exception>
#include <filesystem>
#include <map>
#include <optional>
#include <set>
#include <string>
#include <string_view>
#include <thread>
#include <unordered_set>
#include <vector>

#include <nlohmann/json.hpp>

// thresholds.hpp first: it calls `detail::throw_invalid` unqualified, which breaks once
// admit::detail exists (derived_json.hpp declares it), so it must be parsed before that.
#include "failbank/admit/thresholds.hpp"
#include "failbank/admit/derived_io.hpp"
#include "failbank/admit/derived_json.hpp"
#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"
#include "failbank/records/canonical_json.hpp"
#include "failbank/records/file_io.hpp"
#include "failbank/records/episode_path.hpp"
#include "failbank/records/output_guard.hpp"
#include "failbank/records/python_dumps.hpp"
#include "failbank/records/schema.hpp"
#include "failbank/records/sha256.hpp"

namespace failbank::bank {

namespace fs = std::filesystem;

inline constexpr const char* kBankManifestFile = "bank_manifest.json";
inline constexpr std::string_view kBankManifestSchema = "failbank_bank_manifest/v1";
inline constexpr std::array<const char*, 2> kSplits{"train.jsonl", "validation.jsonl"};

/// One round to merge: its tag (e.g. "r1") and its root (holding derived/folds/<fold>/ and,
/// usually, blobs/ and episodes/).
struct RoundSource {
  std::string tag;
  fs::path root;
};

enum class DedupScope {
  shared_across_splits,  ///< the release: one seen-set for train and validation (default)
  per_split,             ///< one seen-set per split
};

struct MergeOptions {
  std::string fold = "offset_0";
  DedupScope dedup = DedupScope::shared_across_splits;
  bool require_round_train = true;     ///< release assert: each round adds ≥ 1 train record
  bool require_triggered_s1 = true;    ///< release assert: the bank has a triggered S1_early record
  /// Hash every blob while unioning (refuse a misnamed one) and refuse a bank record that
  /// references a blob no round provides (the error names the first such blob).
  bool verify_blobs = true;
  /// Replace an existing bank. Only a directory this function wrote (its `.failbank-writer`
  /// marker) or an empty one is ever replaced; any other existing `out` is refused (the release
  /// wipes whatever is there).
  bool replace_existing = true;
  /// Also replace an existing `out` that carries no merge marker (a bank written before markers
  /// existed; `failbank merge --force`). An `out` overlapping a round is still refused.
  bool replace_unmarked = false;
  bool release_json = false;           ///< lines spelled as the release's json.dumps(r) (see above)
  bool durable = false;                ///< fsync the written files before the final rename
  /// Threads that parse and re-serialise lines (0 = hardware concurrency); the bank's bytes do
  /// not depend on it.
  unsigned threads = 0;
};

/// Counts over one split of the bank (or one round's contribution to it).
struct SplitCounts {
  std::size_t records = 0;
  std::size_t triggered = 0;
  std::size_t quiet = 0;
  std::size_t triggered_s1 = 0;  ///< triggered S1_early records (the release's merge assert)
  std::map<std::string, std::size_t> stages;  ///< curriculum_stage -> count
  void add(const records::DerivedRecord& d) {
    ++records;
    triggered += d.triggered;
    quiet += d.quiet;
    triggered_s1 += d.triggered && d.curriculum_stage == "S1_early";
    ++stages[d.curriculum_stage];
  }
};

struct RoundReport {
  std::string tag;
  fs::path root;
  struct Split {
    std::size_t records_in = 0;
    std::size_t added = 0;
    std::size_t duplicates = 0;
    std::string sha256;   ///< of the source file bytes
    std::size_t size_bytes = 0;
    SplitCounts added_counts;
  };
  std::array<Split, 2> splits;  ///< train, validation
  std::size_t blobs_linked = 0;   ///< new in the bank
  std::size_t blobs_present = 0;  ///< already there (same content from an earlier round)
};

struct MergeReport {
  fs::path bank;
  std::vector<RoundReport> rounds;
  std::array<SplitCounts, 2> splits;  ///< train, validation
  std::size_t blobs = 0;
};

namespace detail {

/// Read a JSONL file in blocks, hashing every byte and visiting every line (1-based numbers;
/// blank lines skipped). A final line without '\n' is still a line (the bytes are hashed as is).
inline void for_each_line_hashed(const fs::path& p, records::Sha256& h, std::size_t& size,
                                 const std::function<void(std::string_view, std::size_t)>& visit) {
  const int fd = ::open(p.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) records::detail::throw_io(p, "cannot open for reading", errno);
  std::string buf, carry;
  buf.resize(1 << 20);
  std::size_t line_no = 0;
  size = 0;
  for (;;) {
    const ssize_t n = ::read(fd, buf.data(), buf.size());
    if (n < 0) {
      if (errno == EINTR) continue;
      const int e = errno;
      ::close(fd);
      records::detail::throw_io(p, "read failed", e);
    }
    if (n == 0) break;
    const std::string_view chunk(buf.data(), static_cast<std::size_t>(n));
    h.update(chunk);
    size += chunk.size();
    std::size_t start = 0;
    for (;;) {
      const std::size_t nl = chunk.find('\n', start);
      if (nl == std::string_view::npos) {
        carry.append(chunk.substr(start));
        break;
      }
      ++line_no;
      if (carry.empty()) {
        if (nl > start) visit(chunk.substr(start, nl - start), line_no);
      } else {
        carry.append(chunk.substr(start, nl - start));
        visit(carry, line_no);
        carry.clear();
      }
      start = nl + 1;
    }
  }
  ::close(fd);
  if (!carry.empty()) visit(carry, ++line_no);
}

/// One line of a round parsed (fail-closed, admit::parse_derived_line) and re-serialised with
/// its bank_round tag; `error` holds the parse error of a bad line, rethrown in file order.
struct ParsedLine {
  records::DerivedRecord record;
  /// The record's bank_round as the source line had it (a merged bank given as a round names
  /// its own rounds there), before this merge's tag replaced it.
  std::optional<std::string> source_round;
  std::string line;
  std::exception_ptr error;
};

/// A batch of lines of one source file, parsed and re-serialised on up to `threads` threads.
class LineBatch {
 public:
  static constexpr std::size_t kLines = 2048;
  void add(std::string_view line, std::size_t n) {
    starts_.push_back(text_.size());
    text_.append(line);
    numbers_.push_back(n);
  }
  bool full() const { return numbers_.size() >= kLines; }
  std::size_t size() const { return numbers_.size(); }
  ParsedLine& parsed(std::size_t k) { return parsed_[k]; }
  void clear() {
    text_.clear();
    starts_.clear();
    numbers_.clear();
  }
  void process(const fs::path& src, const std::string& tag, unsigned threads, bool release_json = false) {
    std::string tag_json;
    records::detail::append_python_string(tag_json, tag);
    const records::PythonDumpsSet set{records::keys::bank_round, tag_json};
    const std::size_t n = numbers_.size();
    if (parsed_.size() < n) parsed_.resize(n);
    auto run = [&](std::size_t lo, std::size_t hi) {
      for (std::size_t k = lo; k < hi; ++k) {
        ParsedLine& pl = parsed_[k];
        pl.error = nullptr;
        pl.line.clear();
        try {
          const std::size_t end = k + 1 < n ? starts_[k + 1] : text_.size();
          admit::parse_derived_line_into(std::string_view(text_).substr(starts_[k], end - starts_[k]), src, numbers_[k],
                                         pl.record);
          pl.source_round = std::move(pl.record.bank_round);
          pl.record.bank_round = tag;
          if (release_json)
            records::append_python_dumps(pl.line, std::string_view(text_).substr(starts_[k], end - starts_[k]),
                                         std::span<const records::PythonDumpsSet>(&set, 1),
                                         ErrorSite{src.string(), "line " + std::to_string(numbers_[k]), ""});
          else
            admit::append_derived_json(pl.line, pl.record);
        } catch (...) {
          pl.error = std::current_exception();
        }
      }
    };
    const unsigned t = threads ? threads : std::max(1u, std::thread::hardware_concurrency());
    if (t < 2 || n < 64) {
      run(0, n);
      return;
    }
    std::vector<std::thread> helpers;
    const std::size_t per = (n + t - 1) / t;
    for (unsigned w = 1; w < t; ++w) {
      const std::size_t lo = std::min(n, per * w), hi = std::min(n, per * (w + 1));
      helpers.emplace_back(run, lo, hi);
    }
    run(0, std::min(n, per));
    for (auto& h : helpers) h.join();
  }

 private:
  std::string text_;
  std::vector<std::size_t> starts_, numbers_;
  std::vector<ParsedLine> parsed_;
};

inline nlohmann::json counts_json(const SplitCounts& c) {
  nlohmann::json stages = nlohmann::json::object();
  for (const auto& [k, v] : c.stages) stages[k] = v;
  return nlohmann::json{{"records", c.records}, {"triggered", c.triggered}, {"quiet", c.quiet}, {"stage_counts", stages}};
}

/// Hard-link (or copy) every blob of `src` into `dst` without overwriting; the sha256 of every
/// blob now in `dst` from `src` is added to `names`.
inline void union_blobs(const fs::path& src, const fs::path& dst, bool verify, RoundReport& rep,
                        std::unordered_set<std::string>& names) {
  std::error_code ec;
  if (!fs::is_directory(src, ec)) return;
  std::vector<fs::path> files;
  for (auto it = fs::recursive_directory_iterator(src, fs::directory_options::follow_directory_symlink, ec);
       it != fs::recursive_directory_iterator(); it.increment(ec)) {
    if (ec) break;
    if (it->is_regular_file() && it->path().extension() == ".npy" && it->path().filename().string().rfind(".tmp-", 0) != 0)
      files.push_back(it->path());
  }
  if (ec) throw io_error(ErrorSite{src.string(), "", ""}, "cannot list blobs: " + ec.message());
  std::sort(files.begin(), files.end());
  for (const auto& f : files) {
    const std::string sha = f.stem().string();
    if (!records::is_lower_hex(sha, 64) || f.parent_path().filename() != sha.substr(0, 2))
      throw format_error(ErrorSite{f.string(), "", ""}, "not a content-addressed blob name (blobs/<sha[:2]>/<sha256>.npy)");
    if (verify && records::sha256_hex(records::detail::read_file(f)) != sha)
      throw format_error(ErrorSite{f.string(), "", ""}, "blob content does not match its sha256 name (corrupt round)");
    const fs::path target = dst / sha.substr(0, 2) / (sha + ".npy");
    names.insert(sha);
    if (fs::exists(target, ec)) {
      ++rep.blobs_present;
      continue;
    }
    records::detail::make_dirs(target.parent_path());
    if (::link(f.c_str(), target.c_str()) != 0) {
      const int e = errno;
      if (e == EEXIST) {
        ++rep.blobs_present;
        continue;
      }
      // Another filesystem (EXDEV) or no hard links allowed: copy through a temp file + link.
      const fs::path tmp = target.parent_path() / (".tmp-" + records::detail::unique_suffix());
      records::detail::write_new_file(tmp, records::detail::read_file(f), false);
      const int rc = ::link(tmp.c_str(), target.c_str());
      const int e2 = errno;
      ::unlink(tmp.c_str());
      if (rc != 0 && e2 != EEXIST) records::detail::throw_io(target, "cannot place blob", e2);
    }
    ++rep.blobs_linked;
  }
}

/// With verify_blobs: every blob a bank record references must be one the rounds provided, or
/// the bank would silently lose its observations and chunks. A reference with an empty sha256
/// and path is "no blob" (a record of an env that stores none) and is not checked. Throws
/// naming the source file, the record, the field and the blob.
inline void check_blob_refs(const records::DerivedRecord& d, const std::unordered_set<std::string>& names,
                            const fs::path& src) {
  auto check = [&](const records::BlobRef& r, const std::string& field) {
    if (r.sha256.empty() && r.path.empty()) return;
    if (names.count(r.sha256)) return;
    throw format_error(ErrorSite{src.string(), d.record_id, field},
                       "references blob " + (r.path.empty() ? r.sha256 : r.path) + " (sha256 " + r.sha256 +
                           "), which no round's blobs/ provides (the first missing blob; link or copy the store's "
                           "blobs/ into the round root, e.g. admit::link_store_data)");
  };
  // The field name is appended in place: GCC 12 at -O2 reports a false -Warray-bounds for
  // std::string(literal) + "." + k (its known basic_string operator+ false positive).
  auto member = [](std::string_view map, const std::string& key) {
    std::string field(map);
    field += '.';
    field += key;
    return field;
  };
  for (const auto& [k, r] : d.observation_refs) check(r, member(records::keys::observation_refs, k));
  for (const auto& [k, r] : d.raw_observation_refs) check(r, member(records::keys::raw_observation_refs, k));
  if (d.nominal_action_chunk_ref) check(*d.nominal_action_chunk_ref, records::keys::nominal_action_chunk_ref);
}

/// With verify_blobs: a record's episode must still be in its round's episodes/ (when the round
/// has one) as a finished episode directory (episodes/<id[:2]>/<id>/COMPLETE, the store layout of
/// records/episode_store.hpp), or the bank would name provenance that is gone. `source_round` is
/// the record's bank_round in the round's own file: a merged bank given as a round keeps its
/// rounds' episodes as episodes/<that tag>/ (a symlink to the round's episodes/), and the record
/// is looked up there; a tag without such an entry is a round that had no episodes/ (nothing to
/// check), a dangling one is a round whose episodes are gone.
inline void check_episode(const records::DerivedRecord& d, const std::optional<std::string>& source_round,
                          const fs::path& round_root, std::unordered_set<std::string>& seen, const fs::path& src) {
  std::string key = round_root.string();
  key += '\n';
  key += source_round.value_or("");
  key += '/';
  key += d.episode_id;
  if (seen.count(key)) return;
  std::error_code ec;
  std::optional<fs::path> dir;
  if (fs::is_regular_file(round_root / kBankManifestFile, ec)) {
    if (!source_round || source_round->empty() || source_round->find('/') != std::string::npos ||
        *source_round == "." || *source_round == "..")
      throw format_error(ErrorSite{src.string(), d.record_id, std::string(records::keys::bank_round)},
                         "a record of the merged bank " + round_root.string() +
                             " has no valid bank_round naming the round it came from");
    const fs::path entry = round_root / "episodes" / *source_round;
    if (!fs::exists(fs::symlink_status(entry, ec))) {
      seen.insert(std::move(key));
      return;  // that round had no episodes/ (merge_bank links only the ones it has)
    }
    if (d.episode_id.size() < 2) return;
    dir = entry / d.episode_id.substr(0, 2) / d.episode_id;
  } else {
    dir = records::source_episode_dir(round_root, d.episode_id, source_round);
  }
  if (!dir) return;
  if (!fs::is_regular_file(*dir / "COMPLETE", ec))
    throw format_error(ErrorSite{src.string(), d.record_id, std::string(records::keys::episode_id)},
                       "the record's episode " + dir->string() + " is gone (no " +
                           (fs::is_directory(*dir, ec) ? "COMPLETE" : "episode directory") + ")");
  seen.insert(std::move(key));
}

}  // namespace detail

inline fs::path bank_fold_dir(const fs::path& bank, const std::string& fold) { return bank / "derived" / "folds" / fold; }

/// Merge `rounds` (in round order) into the bank directory `out`. Throws invalid_argument on
/// misuse (no rounds, duplicate tags, a release assert failing), format_error/io_error naming
/// the file and line of bad input. On any error the existing `out` is left as it was.
FAILBANK_DECL MergeReport merge_bank(const std::vector<RoundSource>& rounds, const fs::path& out, const MergeOptions& opt = {})
#if FAILBANK_DEFINITIONS
{
  if (rounds.empty()) throw invalid_argument(ErrorSite{out.string(), "", "rounds"}, "merge_bank: no rounds given");
  records::require_plain_name("fold", opt.fold);
  {
    std::set<std::string> tags;
    for (const auto& r : rounds) {
      if (r.tag.empty() || r.tag.find('/') != std::string::npos || r.tag == "." || r.tag == "..")
        throw invalid_argument(ErrorSite{r.root.string(), "", "tag"}, "merge_bank: round tag '" + r.tag + "' is not a plain name");
      if (!tags.insert(r.tag).second)
        throw invalid_argument(ErrorSite{r.root.string(), "", "tag"}, "merge_bank: round tag '" + r.tag + "' given twice");
      const fs::path train = bank_fold_dir(r.root, opt.fold) / kSplits[0];
      if (!fs::is_regular_file(train))
        throw io_error(ErrorSite{train.string(), "", ""}, "merge_bank: round '" + r.tag + "' has no " + opt.fold + "/train.jsonl");
    }
  }
  // Fail closed on the output (records/output_guard.hpp): never one of the inputs, inside one or
  // containing one (a round root, its blobs/ or episodes/, symlinks resolved), and never a
  // directory that merge did not write itself (its marker), which it would otherwise replace.
  {
    std::vector<fs::path> inputs;
    for (const auto& r : rounds) {
      inputs.push_back(r.root);
      for (const char* sub : {"blobs", "episodes"})
        if (fs::exists(r.root / sub)) inputs.push_back(r.root / sub);
    }
    records::refuse_overlap("merge", out, inputs);
    records::check_output_dir("merge", out, opt.replace_unmarked);
    std::error_code ec;
    if (!opt.replace_existing && fs::exists(out, ec) && !fs::is_empty(out, ec))
      throw invalid_argument(ErrorSite{out.string(), "", ""}, "merge_bank: the bank exists");
  }

  const fs::path work = records::make_work_dir(out);
  records::WorkDirGuard cleanup{work};

  MergeReport rep;
  rep.bank = out;
  for (const auto& r : rounds) rep.rounds.push_back(RoundReport{r.tag, fs::absolute(r.root), {}, 0, 0});

  // Blobs and provenance links.
  const fs::path blobs = work / "blobs";
  records::detail::make_dirs(blobs);
  records::detail::make_dirs(work / "episodes");
  std::unordered_set<std::string> blob_names;
  for (std::size_t i = 0; i < rounds.size(); ++i) {
    detail::union_blobs(rounds[i].root / "blobs", blobs, opt.verify_blobs, rep.rounds[i], blob_names);
    std::error_code ec;
    if (fs::exists(rounds[i].root / "episodes", ec)) {
      fs::create_directory_symlink(fs::absolute(rounds[i].root / "episodes"), work / "episodes" / rounds[i].tag, ec);
      if (ec) throw io_error(ErrorSite{(work / "episodes" / rounds[i].tag).string(), "", ""}, "cannot symlink: " + ec.message());
    }
  }
  rep.blobs = 0;
  for (const auto& rr : rep.rounds) rep.blobs += rr.blobs_linked;

  // derived/* top-level files from round 1 (schema_version.txt …).
  {
    std::error_code ec;
    const fs::path d1 = rounds.front().root / "derived";
    if (fs::is_directory(d1, ec))
      for (const auto& e : fs::directory_iterator(d1))
        if (e.is_regular_file()) admit::copy_file_atomic(e.path(), work / "derived" / e.path().filename());
  }

  // Records.
  const fs::path fold_out = bank_fold_dir(work, opt.fold);
  records::detail::make_dirs(fold_out);
  std::unordered_set<std::string> episodes_seen;  // "<round>\n<episode_id>" already checked
  std::unordered_set<std::string> seen_shared;
  std::array<std::unordered_set<std::string>, 2> seen_split;
  for (std::size_t s = 0; s < kSplits.size(); ++s) {
    admit::AtomicLineWriter w(fold_out / kSplits[s]);
    auto& seen = opt.dedup == DedupScope::shared_across_splits ? seen_shared : seen_split[s];
    detail::LineBatch batch;
    for (std::size_t i = 0; i < rounds.size(); ++i) {
      const fs::path src = bank_fold_dir(rounds[i].root, opt.fold) / kSplits[s];
      auto& split = rep.rounds[i].splits[s];
      if (!fs::is_regular_file(src)) continue;  // a round without validation contributes none
      // Lines are parsed and re-serialised (with the bank_round tag) in batches on two threads;
      // the first-wins dedup and the writes stay in file order.
      auto drain = [&] {
        batch.process(src, rounds[i].tag, opt.threads, opt.release_json);
        for (std::size_t k = 0; k < batch.size(); ++k) {
          detail::ParsedLine& pl = batch.parsed(k);
          if (pl.error) std::rethrow_exception(pl.error);
          ++split.records_in;
          if (!seen.insert(pl.record.record_id).second) {
            ++split.duplicates;
            continue;
          }
          if (opt.verify_blobs) {
            detail::check_blob_refs(pl.record, blob_names, src);
            detail::check_episode(pl.record, pl.source_round, rounds[i].root, episodes_seen, src);
          }
          split.added_counts.add(pl.record);
          rep.splits[s].add(pl.record);
          ++split.added;
          w.line(pl.line);
        }
        batch.clear();
      };
      records::Sha256 h;
      detail::for_each_line_hashed(src, h, split.size_bytes, [&](std::string_view line, std::size_t n) {
        batch.add(line, n);
        if (batch.full()) drain();
      });
      drain();
      split.sha256 = h.hex_digest();
    }
    w.commit(opt.durable);
  }

  // The release's asserts.
  if (opt.require_round_train)
    for (const auto& rr : rep.rounds)
      if (rr.splits[0].added == 0)
        throw invalid_argument(ErrorSite{(bank_fold_dir(rr.root, opt.fold) / kSplits[0]).string(), "", ""},
                               "merge_bank: round '" + rr.tag + "' contributed no train record (" +
                                   std::to_string(rr.splits[0].records_in) + " read, all duplicates or empty)");
  if (opt.require_triggered_s1) {
    if (rep.splits[0].triggered_s1 == 0)
      throw invalid_argument(ErrorSite{out.string(), "", "curriculum_stage"},
                             "merge_bank: the merged train set has no triggered S1_early record");
  }

  // Provenance manifest.
  nlohmann::json jr = nlohmann::json::array();
  for (const auto& rr : rep.rounds) {
    nlohmann::json splits = nlohmann::json::object();
    for (std::size_t s = 0; s < kSplits.size(); ++s) {
      const auto& sp = rr.splits[s];
      splits[kSplits[s]] = nlohmann::json{{"records_in", sp.records_in},
                                          {"added", sp.added},
                                          {"duplicates", sp.duplicates},
                                          {"source_sha256", sp.sha256},
                                          {"source_size_bytes", sp.size_bytes},
                                          {"added_counts", detail::counts_json(sp.added_counts)}};
    }
    jr.push_back(nlohmann::json{{"tag", rr.tag},
                                {"root", rr.root.string()},
                                {"splits", splits},
                                {"blobs_linked", rr.blobs_linked},
                                {"blobs_already_present", rr.blobs_present}});
  }
  const nlohmann::json manifest{
      {"schema_version", std::string(kBankManifestSchema)},
      {"record_schema_version", std::string(records::kDerivedSchemaVersion)},
      {"fold", opt.fold},
      {"dedup", opt.dedup == DedupScope::shared_across_splits ? "record_id, first round wins, shared across splits"
                                                             : "record_id, first round wins, per split"},
      {"rounds", jr},
      {"train", detail::counts_json(rep.splits[0])},
      {"validation", detail::counts_json(rep.splits[1])},
      {"blobs", rep.blobs}};
  records::detail::atomic_write_file(work / kBankManifestFile, records::canonical_json(manifest) + "\n", opt.durable);
  if (opt.durable) records::detail::fsync_dir(work);

  // Publish: the complete bank replaces the old one (if any) in one rename (exchange).
  records::write_marker(work, "merge", opt.durable);
  records::publish_dir(work, out, opt.durable);
  cleanup.armed = false;
  return rep;
}
#else
;
#endif

}  // namespace failbank::bank

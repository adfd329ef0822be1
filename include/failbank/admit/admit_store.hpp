#pragma once
// Stage 2b on disk (release `failbank-build-round`, reference-implementation.md §4.5): gate the
// train fold of a derived (or merged) root into a destination root. Only train.jsonl is
// rewritten; validation.jsonl and every other file of the fold are copied byte for byte; the
// other derived/ files are copied; blobs/ and episodes/ of the source are symlinked. Every admitted
// record is self-checked (verify_round: the release's read-back check of the written round) as it
// is written. The release's `--seed` is unused there and has no counterpart here.
//
// The fold files are mapped and read in chunks by cfg.threads workers (admit/line_chunks.hpp),
// the results taken in file order, so the bytes, the counts and the first refusal (file, line,
// field) are the serial pass's for any thread count. A canonical line (what derive writes) is
// scanned once (admit/admit_scan.hpp: the fields Stage 2b reads, as views; a written line's
// numbers checked for json.dumps only then); any other line, and every refusal, goes through
// the full parsers. A blob-reference member whose bytes a worker's scan already accepted
// (admit_scan.hpp BlobSpanMemo) is neither scanned, nor source-checked, nor json.dumps-copied
// again: its references and its json.dumps bytes are those of the first time.
//
// With cfg.thresholds.release_json_types (`failbank admit --release-compat`) the fold is written
// as the release writes it (pipeline/build_round_records.py): every .jsonl file of the fold, train
// and validation alike, is rewritten line by line with Python's default json.dumps spelling
// (records/python_dumps.hpp: ", " / ": " separators, the line's own key order), an anchored
// target replaces executed_action in place, the fold's other files are copied, and no
// admission.json is added. Same records and values as the default mode.
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <mutex>
#include <condition_variable>
#include <thread>
#include <unordered_set>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/admit/admit_scan.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/admit/derived_io.hpp"
#include "failbank/admit/line_chunks.hpp"
#include "failbank/admit/round.hpp"
#include "failbank/core/compilation.hpp"
#include "failbank/records/episode_path.hpp"
#include "failbank/records/output_guard.hpp"
#include "failbank/records/python_dumps.hpp"

namespace failbank::admit {

struct AdmitStoreSummary {
  AdmitStats stats;
  BankCounts train_counts;   ///< counts of the written train fold (quiet weight 0)
  std::size_t validation_records = 0;
  /// Stage 2 diagnostics that do not stop the admission (the η-histogram warning).
  std::vector<std::string> warnings;
};

namespace detail {
inline fs::path fold_path(const fs::path& root, const std::string& fold) { return root / "derived" / "folds" / fold; }

/// records::python_dumps_plain of `line` into `buf` (grown when needed, never shrunk); nullopt
/// where it stops (the caller then takes append_python_dumps).
inline std::optional<std::string_view> plain_dumps(std::string& buf, std::string_view line) {
  const std::size_t need = line.size() + line.size() / 2 + 16;
  if (buf.size() < need) buf.resize(std::max(need, 2 * buf.size()));
  const std::size_t n = records::python_dumps_plain(buf.data(), line);
  if (n == static_cast<std::size_t>(-1)) return std::nullopt;
  return std::string_view(buf.data(), n);
}

/// A reused per-line error site's record: "line <n>" (short: no allocation).
inline void set_line_record(ErrorSite& site, std::size_t n) {
  site.record.assign("line ");
  site.record += std::to_string(n);
}
}  // namespace detail

/// Add one record's (or bank's) counts to a running total.
inline void add_counts(BankCounts& to, const BankCounts& c) {
  to.records += c.records;
  for (std::size_t i = 0; i < c.by_stage.size(); ++i) to.by_stage[i] += c.by_stage[i];
  to.triggered += c.triggered;
  to.quiet += c.quiet;
  to.corrected_targets += c.corrected_targets;
  to.from_failed_episodes += c.from_failed_episodes;
  to.triggered_weight_mass += c.triggered_weight_mass;
  to.weight_mass += c.weight_mass;
}

namespace detail {

/// A set of blob digests (lower-case hex, uniformly random) looked up by view: the hash is the
/// digest's first 16 characters, not a pass over all 64.
struct DigestHash {
  using is_transparent = void;
  std::size_t operator()(std::string_view s) const noexcept {
    if (s.size() < 16) return std::hash<std::string_view>{}(s);
    std::uint64_t a = 0, b = 0;
    std::memcpy(&a, s.data(), 8);
    std::memcpy(&b, s.data() + 8, 8);
    return static_cast<std::size_t>((a ^ (b * 0x9E3779B97F4A7C15ULL)) * 0xBF58476D1CE4E5B9ULL ^ s.size());
  }
};
using DigestSet = std::unordered_set<std::string, DigestHash, std::equal_to<>>;

/// Thrown by a worker whose chunk took a blob's verdict from another worker's claim and the
/// blob did not pass: the consumer then computes the chunk again serially (line_chunks.hpp),
/// which checks the blob itself and refuses the first line that needs it, naming it.
struct DeferredBlobFailed {};

/// Blobs that passed their check, shared by admit's workers: each worker first asks its own
/// set (no lock), then this one, and hashes a blob only when neither has it and no other worker
/// is hashing it (a claim). An episode's lines span two chunks, which the two workers read at
/// the same time: without the claims a third of the store's blobs were opened and hashed twice.
class SharedBlobsOk {
 public:
  enum class Claim {
    passed,    ///< it passed before
    deferred,  ///< another worker is checking it; its verdict is taken later (settle)
    check      ///< the caller holds the claim: it checks the blob, then release()s it
  };
  /// What a worker that meets `sha` does. With `may_defer` false (the consumer's serial re-run
  /// of a chunk) it waits for another worker's verdict instead of deferring, and claims the
  /// blob itself if that verdict was not a pass.
  Claim claim(std::string_view sha, bool may_defer) {
    std::unique_lock<std::mutex> lock(mu_);
    if (ok_.find(sha) != ok_.end()) return Claim::passed;
    if (claimed_.find(sha) != claimed_.end()) {
      if (may_defer) return Claim::deferred;
      if (wait_verdict(lock, sha)) return Claim::passed;
    }
    claimed_.emplace(sha);
    return Claim::check;
  }
  /// The end of a claim: the blob's verdict, for the workers that deferred or wait.
  void release(std::string_view sha, bool good) {
    {
      std::lock_guard<std::mutex> lock(mu_);
      claimed_.erase(claimed_.find(sha));
      if (good) ok_.emplace(sha);
    }
    done_.notify_all();
  }
  /// Whether `sha` passed, once no worker holds a claim on it.
  bool verdict(std::string_view sha) {
    std::unique_lock<std::mutex> lock(mu_);
    return wait_verdict(lock, sha);
  }
  /// A pass found without a claim (the full path's own check).
  void add(std::string_view sha) {
    std::lock_guard<std::mutex> lock(mu_);
    ok_.emplace(sha);
  }
  bool has(std::string_view sha) {
    std::lock_guard<std::mutex> lock(mu_);
    return ok_.find(sha) != ok_.end();
  }
  /// The verdicts a chunk deferred, taken at its end: each passed blob joins `own`; one that
  /// did not throws DeferredBlobFailed (the chunk's lines then stand for nothing).
  void settle(std::vector<std::string>& deferred, DigestSet& own) {
    for (const std::string& sha : deferred) {
      if (!verdict(sha)) throw DeferredBlobFailed{};
      own.emplace(sha);
    }
    deferred.clear();
  }

 private:
  bool wait_verdict(std::unique_lock<std::mutex>& lock, std::string_view sha) {
    done_.wait(lock, [&] { return claimed_.find(sha) == claimed_.end(); });
    return ok_.find(sha) != ok_.end();
  }
  std::mutex mu_;
  std::condition_variable done_;
  DigestSet ok_, claimed_;
};

/// One chunk of a fold file's lines, computed by a worker of admit_store: the lines it writes
/// (each ending in '\n') and, for the train file, the counts of its records. The weight sums
/// are kept as the per-record terms, added by the consumer in file order (the serial pass's
/// sums, bit for bit).
/// A growable byte buffer whose spare room is written in place (a std::string would zero-fill it).
struct LineBytes {
  std::unique_ptr<char[]> data;
  std::size_t size = 0, cap = 0;
  char* room(std::size_t n) {
    if (size + n > cap) {
      const std::size_t c = std::max(size + n, 2 * cap + 4096);
      std::unique_ptr<char[]> d(new char[c]);
      if (size) std::memcpy(d.get(), data.get(), size);
      data = std::move(d);
      cap = c;
    }
    return data.get() + size;
  }
  void append(std::string_view t) {
    std::memcpy(room(t.size()), t.data(), t.size());
    size += t.size();
  }
  std::string_view view() const { return {data.get(), size}; }
};

struct AdmitChunk {
  LineBytes out;
  std::size_t written = 0;
  std::size_t line_numbers = 0;
  AdmitStats stats;
  BankCounts counts;  ///< its weight sums stay 0 (see mass)
  std::vector<std::pair<double, double>> mass;  ///< (triggered_weight_mass, weight_mass) of each kept record
  void clear() {
    out.size = 0;
    written = line_numbers = 0;
    stats = {};
    counts = {};
    mass.clear();
    readable_end = nullptr;
  }
  void line(std::string_view text) {
    char* o = out.room(text.size() + 1);
    std::memcpy(o, text.data(), text.size());
    o[text.size()] = '\n';
    out.size += text.size() + 1;
    ++written;
  }
  /// A member value of a written line replaced by other bytes (already in json.dumps spelling):
  /// the anchored target in place of executed_action (`r["executed_action"] = new`).
  struct Replace {
    std::size_t begin = 0, size = 0;  ///< the old value's bytes in the line
    std::string_view bytes;
  };
  /// Where the scanned line may be read past its end (the end of its chunk's bytes): the parts'
  /// python_dumps_plain then runs its 64-byte blocks to each part's end.
  const char* readable_end = nullptr;
  /// plain_line of a scanned line whose blob-reference members are kept by the scan's memo:
  /// the parts between the members through python_dumps_plain, each member's json.dumps bytes
  /// from its memo entry (computed once per entry). The same bytes as plain_line(line): the
  /// parts are cut outside strings, and json.dumps by copying spells each part on its own.
  /// With `replace`, that member's value is written as its bytes (what append_python_dumps with
  /// the same PythonDumpsSet writes; the caller checked the rest of the line as for plain_line).
  bool plain_line(std::string_view line, const ScannedDerived& s, const Replace* replace = nullptr) {
    constexpr std::size_t npos = static_cast<std::size_t>(-1);
    struct Cut {
      std::size_t begin, size;
      std::string_view bytes;
    };
    std::array<Cut, 4> cuts{};
    std::size_t n_cuts = 0, extra = 0;
    for (std::size_t k = 0; k < s.span_count; ++k) {
      const ScannedSpan& sp = s.spans[k];
      BlobSpanEntry* e = sp.memo;
      if (!e) continue;
      if (e->dumps_state == 0) {
        e->dumps.resize(e->bytes.size() + e->bytes.size() / 2 + 16);
        const std::size_t n = records::python_dumps_plain(e->dumps.data(), e->bytes);
        if (n == npos) {
          e->dumps_state = 2;
        } else {
          e->dumps.resize(n);
          e->dumps_state = 1;
        }
      }
      if (e->dumps_state != 1) return false;
      cuts[n_cuts++] = Cut{sp.begin, sp.size, e->dumps};
    }
    if (replace) {
      // Into its place in line order (the members do not overlap it: each is a value of its own).
      std::size_t at = n_cuts;
      while (at > 0 && cuts[at - 1].begin > replace->begin) {
        cuts[at] = cuts[at - 1];
        --at;
      }
      cuts[at] = Cut{replace->begin, replace->size, replace->bytes};
      ++n_cuts;
      extra = replace->bytes.size();
    }
    char* const o = out.room(line.size() + line.size() / 2 + 48 * (n_cuts + 1) + extra + 17);
    char* w = o;
    std::size_t pos = 0;
    const char* const readable = readable_end ? readable_end : line.data() + line.size();
    for (std::size_t k = 0; k < n_cuts; ++k) {
      const Cut& cut = cuts[k];
      const std::size_t n = records::python_dumps_plain(w, line.substr(pos, cut.begin - pos), readable);
      if (n == npos) return false;
      w += n;
      std::memcpy(w, cut.bytes.data(), cut.bytes.size());
      w += cut.bytes.size();
      pos = cut.begin + cut.size;
    }
    const std::size_t n = records::python_dumps_plain(w, line.substr(pos), readable);
    if (n == npos) return false;
    w += n;
    *w++ = '\n';
    out.size += static_cast<std::size_t>(w - o);
    ++written;
    return true;
  }
  /// records::python_dumps_plain of `line` written in place as the next line; false (nothing
  /// written) where it stops.
  bool plain_line(std::string_view line) {
    char* o = out.room(line.size() + line.size() / 2 + 17);
    const std::size_t n = records::python_dumps_plain(o, line);
    if (n == static_cast<std::size_t>(-1)) return false;
    o[n] = '\n';
    out.size += n + 1;
    ++written;
    return true;
  }
};

/// The scanned line's blob-reference members whose memo entry holds the writer's own spelling
/// (BlobSpanEntry::writer_spelled) as verbatim spans of `view`: append_derived_json then copies
/// them instead of writing each reference's strings again. The scan's grammar for a member is
/// the writer's layout (key order, sorted map keys, plain strings, canonical integers), so such
/// bytes are what the writer would produce from the parsed references (tests/admit/chunks.test.cpp:
/// the scanned path's round equals the general parser's).
inline void paper_member_spans(DerivedView& view, const ScannedDerived& s, std::string_view line) {
  const std::size_t first = s.span_count == 3 ? 0 : 1;  // no chunk-ref span when it is null
  for (std::size_t k = 0; k < s.span_count; ++k) {
    const ScannedSpan& sp = s.spans[k];
    if (!sp.memo || !sp.memo->writer_spelled) continue;
    const std::string_view bytes = line.substr(sp.begin, sp.size);
    switch (first + k) {
      case 0: view.text.nominal_action_chunk_ref = bytes; break;
      case 1: view.text.model_input_refs = bytes; break;
      default: view.text.raw_observation_refs = bytes; break;
    }
  }
}

/// One chunk of a file copied byte for byte (its bytes read into the slot, so the writer takes
/// them from there) and the number of its lines.
struct CopyChunk {
  records::detail::ByteBuffer bytes;
  std::string_view view;  ///< the chunk's bytes (in `bytes`)
  std::size_t lines = 0, line_numbers = 0;
};

/// A worker's scratch (reused across its chunks).
struct AdmitWorker {
  records::DerivedRecord d;
  CanonicalDerivedReader reader;
  ScannedDerived scanned;
  CanonicalAdmitReader scanner;
  std::string spelled, target_text, plain_buf;
  ErrorSite line_site;
  DigestSet blobs_ok;
  std::unordered_set<std::string> episodes_ok;
  std::string last_episode_key, episode_key;
  /// Blobs of the current chunk another worker was hashing when this one met them: their
  /// verdicts are taken at the chunk's end (settle_deferred). Only a worker's own pass defers;
  /// the consumer's serial re-run of a chunk waits for the verdict instead.
  std::vector<std::string> deferred;
  bool may_defer = false;
  records::detail::ByteBuffer input;  ///< the chunk being computed (LineChunkFile::chunk)
  records::BlobRef blob_ref;              ///< scratch of the scanned path's blob check
  records::detail::ByteBuffer blob_bytes;
};

/// The lines of `text`, numbered as visit_lines numbers them: a line the scan accepts is cut by
/// the scan itself (CanonicalAdmitReader::scan_line; no separate search for its '\n'), and goes
/// to scanned(line, n, true); any other line, cut at its '\n', to scanned(line, n, false).
template <class Visit>
std::size_t scan_lines(std::string_view text, std::size_t first_line, AdmitWorker& me, Visit&& visit) {
  std::size_t n = first_line, pos = 0;
  while (pos < text.size()) {
    if (text[pos] == '\n') {
      ++n;
      ++pos;
      continue;
    }
    const std::string_view rest = text.substr(pos);
    std::size_t len = 0;
    if (me.scanner.scan_line(rest, me.scanned, len)) {
      visit(rest.substr(0, len), n, true);
    } else {
      const void* hit = std::memchr(rest.data(), '\n', rest.size());
      len = hit ? static_cast<std::size_t>(static_cast<const char*>(hit) - rest.data()) : rest.size();
      visit(rest.substr(0, len), n, false);
    }
    ++n;
    pos += len + 1;
  }
  return n - first_line;
}
}  // namespace detail

/// `fold` is a directory name under derived/folds/ ("offset_0").
FAILBANK_DECL AdmitStoreSummary admit_store(const fs::path& src, const fs::path& dst, const std::string& fold = "offset_0",
                                            const AdmitConfig& cfg = {})
#if FAILBANK_DEFINITIONS
{
  cfg.thresholds.validate();
  records::require_plain_name("fold", fold);
  const fs::path in_dir = detail::fold_path(src, fold);
  const fs::path train_in = in_dir / "train.jsonl";
  if (!fs::is_regular_file(train_in)) throw io_error(ErrorSite{train_in.string(), "", ""}, "no train fold to admit");
  // Fail closed on the output (records/output_guard.hpp): never the source, inside it or around
  // it (nor its blobs/ or episodes/, symlinks resolved), and an existing destination or fold is
  // replaced only if admit wrote it.
  {
    std::vector<fs::path> inputs{src};
    for (const char* sub : {"blobs", "episodes"})
      if (fs::exists(src / sub)) inputs.push_back(src / sub);
    records::refuse_overlap("admit", dst, inputs);
  }
  const fs::path out_dir = detail::fold_path(dst, fold);
  records::check_output_dir("admit", dst, cfg.replace_unmarked);
  records::check_output_dir("admit", out_dir, cfg.replace_unmarked);
  records::detail::make_dirs(dst);
  records::write_marker(dst, "admit");
  // The fold is built in a sibling work directory and published whole by one rename.
  records::WorkDirGuard work{records::make_work_dir(out_dir)};
  const fs::path& wdir = work.path;

  const bool release = cfg.thresholds.release_json_types;
  const unsigned threads = cfg.threads ? cfg.threads : std::max(1u, std::thread::hardware_concurrency());
  const std::size_t chunk_bytes = std::max<std::size_t>(cfg.chunk_bytes, 1);
  // Workers 0 .. threads-1, and the consumer's serial re-run of a failed chunk (line_chunks.hpp).
  std::vector<detail::AdmitWorker> workers(threads + 1);
  AdmitStoreSummary out;
  // Top-level derived/ files (schema_version.txt …) and the other folds' files, byte for byte
  // (the release re-spells every .jsonl file of the fold instead).
  for (const auto& e : fs::directory_iterator(src / "derived"))
    if (e.is_regular_file()) copy_file_atomic(e.path(), dst / "derived" / e.path().filename());
  for (const auto& e : fs::directory_iterator(in_dir)) {
    if (!e.is_regular_file() || e.path().filename() == "train.jsonl" || e.path().filename() == records::kWriterMarkerFile)
      continue;
    const bool is_validation = e.path().filename() == "validation.jsonl";
    if (release && e.path().extension() == ".jsonl") {
      const LineChunkFile in(e.path());
      const std::string file = e.path().string();
      AtomicLineWriter w(wdir / e.path().filename());
      ordered_chunks<detail::AdmitChunk>(
          line_chunk_count(in.size(), chunk_bytes), threads,
          [&](unsigned wk, std::size_t i, detail::AdmitChunk& c, std::size_t first_line) {
            detail::AdmitWorker& me = workers[wk];
            c.clear();
            me.line_site = ErrorSite{file, "", ""};  // one site for every line (no allocation per line)
            const std::string_view text = in.chunk(chunk_bytes, i, me.input);
            c.readable_end = text.data() + text.size();
            c.line_numbers = detail::scan_lines(text, first_line ? first_line : 1, me, [&](std::string_view line, std::size_t n, bool scanned) {
              // A canonical derived line whose numbers json.dumps keeps: copied with its separators.
              if (scanned && me.scanner.python_spelled() && c.plain_line(line, me.scanned)) return;
              me.spelled.clear();
              detail::set_line_record(me.line_site, n);
              records::append_python_dumps(me.spelled, line, {}, me.line_site);
              c.line(me.spelled);
            });
          },
          [&](std::size_t, const detail::AdmitChunk& c) {
            w.lines_block(c.out.view(), c.written);
            if (is_validation) out.validation_records += c.written;
            return c.line_numbers;
          });
      w.commit();
    } else if (is_validation) {
      // Copied byte for byte and counted in the same pass: workers read and count chunks, this
      // thread writes them in file order (it read the whole file into one fresh string, wrote
      // it, then counted it again: ~0.2-0.7 s on one core before the train pass began).
      const LineChunkFile in(e.path());
      AtomicLineWriter w(wdir / e.path().filename());
      ordered_chunks<detail::CopyChunk>(
          line_chunk_count(in.size(), chunk_bytes), threads,
          [&](unsigned, std::size_t i, detail::CopyChunk& c, std::size_t) {
            c.lines = 0;
            const std::string_view text = in.chunk(chunk_bytes, i, c.bytes);
            c.view = text;
            c.line_numbers = visit_lines(text, 1, [&](std::string_view, std::size_t) { ++c.lines; });
          },
          [&](std::size_t, const detail::CopyChunk& c) {
            w.lines_block(c.view, c.lines);
            out.validation_records += c.lines;
            return c.line_numbers;
          });
      w.commit();
    } else {
      copy_file_atomic(e.path(), wdir / e.path().filename());
    }
  }
  link_store_data(src, dst);

  // Sources of the admitted records: their blobs (hashed once each) and episodes must exist.
  const records::BlobStore src_blobs(src / "blobs");
  const bool check_blobs = cfg.verify_sources && fs::exists(src / "blobs");
  const bool check_episodes = cfg.verify_sources && fs::exists(src / "episodes");
  struct DirFd {
    int fd = -1;
    ~DirFd() {
      if (fd >= 0) ::close(fd);
    }
  } blobs_fd;
  if (check_blobs) blobs_fd.fd = src_blobs.open_dir();
  detail::SharedBlobsOk shared_blobs;
  auto verify_sources = [&](detail::AdmitWorker& me, const records::DerivedRecord& d, std::size_t line_no) {
    // The field name is built only for a refusal (GCC 12 -O2 false -Warray-bounds on
    // literal + "." + k, hence appended in place).
    auto blob = [&](const records::BlobRef& r, std::string_view map, const std::string* key) {
      if (r.sha256.empty() && r.path.empty()) return;
      if (me.blobs_ok.find(std::string_view(r.sha256)) != me.blobs_ok.end()) return;
      if (shared_blobs.has(r.sha256)) {
        me.blobs_ok.insert(r.sha256);
        return;
      }
      const std::string why = src_blobs.check(r);
      if (!why.empty()) {
        std::string field(map);
        if (key) {
          field += '.';
          field += *key;
        }
        throw format_error(ErrorSite{train_in.string(), d.record_id, field},
                           "line " + std::to_string(line_no) + ": " + why);
      }
      me.blobs_ok.insert(r.sha256);
      shared_blobs.add(r.sha256);
    };
    if (check_blobs) {
      for (const auto& [k, r] : d.observation_refs) blob(r, records::keys::observation_refs, &k);
      for (const auto& [k, r] : d.raw_observation_refs) blob(r, records::keys::raw_observation_refs, &k);
      if (d.nominal_action_chunk_ref) blob(*d.nominal_action_chunk_ref, records::keys::nominal_action_chunk_ref, nullptr);
    }
    if (!check_episodes) return;
    std::string& episode_key = me.episode_key;
    episode_key.clear();
    if (d.bank_round) episode_key += *d.bank_round;
    episode_key += '/';
    episode_key += d.episode_id;
    if (episode_key == me.last_episode_key) return;
    const std::string& key = episode_key;
    if (!me.episodes_ok.count(key)) {
      const auto dir = records::source_episode_dir(src, d.episode_id, d.bank_round);
      if (!dir) return;
      const fs::path& ep = *dir;
      std::error_code ec;
      if (!fs::is_regular_file(ep / records::kCompleteFile, ec))
        throw format_error(ErrorSite{ep.string(), d.record_id, records::keys::episode_id},
                           "line " + std::to_string(line_no) + " of " + train_in.string() +
                               ": the record's episode is gone from the source (no " +
                               (fs::is_directory(ep, ec) ? "COMPLETE" : "episode directory") + ")");
      me.episodes_ok.insert(key);
    }
    me.last_episode_key = episode_key;
  };

  // The scanned line's sources (the same checks as verify_sources); false where a check fails,
  // and the caller then takes the full path, which refuses the line naming the field.
  auto sources_ok = [&](detail::AdmitWorker& me, const ScannedDerived& s) {
    if (check_blobs)
      for (std::size_t k = 0; k < s.span_count; ++k) {
        // A member whose exact bytes passed before (admit_scan.hpp BlobSpanMemo) holds the
        // same references: they were checked then.
        const ScannedSpan& sp = s.spans[k];
        if (sp.memo && sp.memo->sources_ok) continue;
        bool all_settled = true;
        for (std::size_t j = sp.first_blob; j < sp.first_blob + sp.blob_count; ++j) {
          const ScannedBlob& b = s.blobs[j];
          if (b.sha256.empty() && b.path.empty()) continue;
          if (me.blobs_ok.find(b.sha256) != me.blobs_ok.end()) continue;
          const auto state = shared_blobs.claim(b.sha256, me.may_defer);
          if (state == detail::SharedBlobsOk::Claim::passed) {
            me.blobs_ok.emplace(b.sha256);
            continue;
          }
          if (state == detail::SharedBlobsOk::Claim::deferred) {
            // Another worker is hashing it: its verdict is taken at this chunk's end.
            me.deferred.emplace_back(b.sha256);
            all_settled = false;
            continue;
          }
          struct Release {  // the claim ends whatever the check does (a throw included)
            detail::SharedBlobsOk& shared;
            std::string_view sha;
            bool good = false;
            ~Release() { shared.release(sha, good); }
          } claim{shared_blobs, b.sha256};
          me.blob_ref.sha256.assign(b.sha256);
          me.blob_ref.path.assign(b.path);
          me.blob_ref.nbytes = b.nbytes;
          if (!src_blobs.ok(me.blob_ref, blobs_fd.fd, me.blob_bytes)) return false;  // the full path names it
          claim.good = true;
          me.blobs_ok.emplace(b.sha256);
        }
        if (sp.memo && all_settled) sp.memo->sources_ok = true;
      }
    if (!check_episodes) return true;
    std::string& episode_key = me.episode_key;
    episode_key.clear();
    if (s.bank_round) episode_key += *s.bank_round;
    episode_key += '/';
    episode_key += s.episode_id;
    if (episode_key == me.last_episode_key) return true;
    if (!me.episodes_ok.count(episode_key)) {
      std::optional<std::string> round;
      if (s.bank_round) round.emplace(*s.bank_round);
      const auto dir = records::source_episode_dir(src, std::string(s.episode_id), round);
      if (!dir) return true;
      std::error_code ec;
      if (!fs::is_regular_file(*dir / records::kCompleteFile, ec)) return false;
      me.episodes_ok.insert(episode_key);
    }
    me.last_episode_key = episode_key;
    return true;
  };
  // Stage 2b on a scanned line: what the full path below does, from the scanned fields. False
  // (nothing counted, nothing written) where the full path must run: an unknown stage, a source
  // check that fails.
  auto admit_scanned = [&](detail::AdmitWorker& me, detail::AdmitChunk& c, std::string_view line,
                           const std::string& file) {
    const ScannedDerived& s = me.scanned;
    const auto stage = parse_stage(s.curriculum_stage);
    if (!stage || !sources_ok(me, s)) return false;
    ++c.stats.input;
    // keep_record's decisions that need no number (most lines): a dropped stage, a failed
    // episode's record other than a triggered S1_early one.
    if (*stage == Stage::S3_emergency || *stage == Stage::POST_crossing) {
      ++c.stats.dropped_stage;
      return true;
    }
    if (!s.eventual_success && !(*stage == Stage::S1_early && s.formal_triggered)) {
      ++c.stats.dropped_failure;
      return true;
    }
    me.scanner.values(me.scanned);
    const AdmissionInput in_rec{*stage, s.eventual_success, s.formal_triggered, s.nominal_action, s.teacher_target};
    if (!keep_record(in_rec, cfg.thresholds)) {
      if (*stage == Stage::S3_emergency || *stage == Stage::POST_crossing) ++c.stats.dropped_stage;
      else ++c.stats.dropped_failure;
      return true;
    }
    const TargetAssignment a = assign_target(in_rec, cfg.mode, cfg.thresholds);
    if (a.anchored) ++c.stats.anchored;
    if (a.real_delta) ++c.stats.real_deltas;
    if (s.triggered)
      if (const auto b = eta_bucket_index(s.bucket)) ++c.stats.eta_buckets[*b];
    ++c.stats.kept;
    // verify_round and count_bank of the record as written (its target assigned).
    detail::verify_admitted(*stage, s.eventual_success, s.triggered, s.nominal_action, a.target, cfg, file, s.record_id);
    BankCounts one;
    one.records = 1;
    one.by_stage[static_cast<std::size_t>(*stage)] += 1;
    if (s.triggered) {
      ++one.triggered;
      one.triggered_weight_mass += s.weight;
      if (residual_norm(s.nominal_action, a.target, cfg.thresholds.max_translation) > cfg.thresholds.target_identity_eps)
        ++one.corrected_targets;
    }
    if (s.quiet) ++one.quiet;
    if (!s.eventual_success) ++one.from_failed_episodes;
    one.weight_mass += s.triggered ? s.weight : 0.0;  // record_weight with λ_q = 0
    c.mass.emplace_back(one.triggered_weight_mass, one.weight_mass);
    one.triggered_weight_mass = one.weight_mass = 0.0;
    add_counts(c.counts, one);
    me.spelled.clear();
    if (!release) {
      // The paper spelling is written from the whole record (read only for the written lines),
      // its blob-reference members copied from the line where their bytes are the writer's
      // own spelling of them (detail::paper_member_spans).
      if (!me.reader.read(line, me.d)) parse_derived_record_into(line, me.line_site, me.d);
      me.d.teacher_target = a.target;
      DerivedView view = derived_view(me.d);
      detail::paper_member_spans(view, s, line);
      append_derived_json(me.spelled, view);
    } else if (a.anchored) {
      me.target_text = records::python_float_list(a.target);
      // The anchored target in place of executed_action, the rest of the line copied as for a
      // line kept as it is (it was the token-by-token re-spelling of the whole line: 8 % of
      // admit's instructions for the 5 % of its lines that are anchored).
      if (me.scanner.python_spelled()) {
        const std::string_view old = me.scanner.teacher_target_text();
        const detail::AdmitChunk::Replace r{static_cast<std::size_t>(old.data() - line.data()), old.size(), me.target_text};
        if (c.plain_line(line, me.scanned, &r)) return true;
      }
      const records::PythonDumpsSet set{records::keys::teacher_target, me.target_text};
      records::append_python_dumps(me.spelled, line, std::span<const records::PythonDumpsSet>(&set, 1), me.line_site);
    } else {
      if (me.scanner.python_spelled() && c.plain_line(line, me.scanned)) return true;
      records::append_python_dumps(me.spelled, line, {}, me.line_site);
    }
    c.line(me.spelled);
    return true;
  };

  AdmitStats& st = out.stats;
  {
    AtomicLineWriter w(wdir / "train.jsonl");
    const std::string file = train_in.string();
    const LineChunkFile in(train_in);
    ordered_chunks<detail::AdmitChunk>(
        line_chunk_count(in.size(), chunk_bytes), threads,
        [&](unsigned wk, std::size_t i, detail::AdmitChunk& c, std::size_t first_line) {
          detail::AdmitWorker& me = workers[wk];
          records::DerivedRecord& d = me.d;
          c.clear();
          me.line_site = ErrorSite{file, "", ""};  // one site for every line (no allocation per line)
          const std::string_view text = in.chunk(chunk_bytes, i, me.input);
          c.readable_end = text.data() + text.size();
          me.deferred.clear();
          me.may_defer = first_line == 0;  // a worker's own pass (not the consumer's re-run)
          c.line_numbers = detail::scan_lines(text, first_line ? first_line : 1, me, [&](std::string_view line, std::size_t line_no, bool scanned) {
            detail::set_line_record(me.line_site, line_no);
            if (scanned && admit_scanned(me, c, line, file)) return;
            // A canonical line (what derive writes) through the fast parser; any other line (and
            // every refusal, with its file, line and field) through the general one, which then
            // also checks whether json.dumps keeps the line's numbers.
            const bool canonical = me.reader.read(line, d);
            bool general_spelled = false;
            if (!canonical) parse_derived_record_into(line, me.line_site, d, release ? &general_spelled : nullptr);
            verify_sources(me, d, line_no);
            ++c.stats.input;
            const AdmissionInput in_rec = admission_input(d, file);
            if (!keep_record(in_rec, cfg.thresholds)) {
              if (in_rec.stage == Stage::S3_emergency || in_rec.stage == Stage::POST_crossing) ++c.stats.dropped_stage;
              else ++c.stats.dropped_failure;
              return;
            }
            const TargetAssignment a = assign_target(in_rec, cfg.mode, cfg.thresholds);
            d.teacher_target = a.target;
            if (a.anchored) ++c.stats.anchored;
            if (a.real_delta) ++c.stats.real_deltas;
            count_eta(c.stats, d);
            ++c.stats.kept;
            // The release's self-check of the written round (§4.5 step 6) on the record as written,
            // before it is written (the fused pass's check; reading the file back parsed every line twice).
            const records::DerivedRecord& written = d;
            verify_round(std::span<const records::DerivedRecord>(&written, 1), cfg, file);
            BankCounts one = count_bank(std::span<const records::DerivedRecord>(&written, 1), 0.0, cfg.thresholds);
            c.mass.emplace_back(one.triggered_weight_mass, one.weight_mass);
            one.triggered_weight_mass = one.weight_mass = 0.0;
            add_counts(c.counts, one);
            if (!release) {
              me.spelled.clear();
              append_derived_json(me.spelled, d);
              c.line(me.spelled);
              return;
            }
            me.spelled.clear();
            if (a.anchored) {
              me.target_text = records::python_float_list(a.target);
              const records::PythonDumpsSet set{records::keys::teacher_target, me.target_text};
              records::append_python_dumps(me.spelled, line, std::span<const records::PythonDumpsSet>(&set, 1), me.line_site);
            } else {
              // Only a written line's numbers are checked (most train lines are dropped).
              if (canonical ? me.reader.python_spelled() : general_spelled) {
                if (const auto plain = detail::plain_dumps(me.plain_buf, line)) {
                  c.line(*plain);
                  return;
                }
              }
              // Numbers or strings json.dumps re-spells: the token-by-token path.
              records::append_python_dumps(me.spelled, line, {}, me.line_site);
            }
            c.line(me.spelled);
          });
          // The verdicts this chunk took from other workers' claims: a blob that failed there
          // fails this chunk, and the consumer's serial re-run refuses its line.
          shared_blobs.settle(me.deferred, me.blobs_ok);
        },
        [&](std::size_t, const detail::AdmitChunk& c) {
          // In file order: the chunk's lines, its counts, its weight terms one by one.
          w.lines_block(c.out.view(), c.written);
          st.input += c.stats.input;
          st.kept += c.stats.kept;
          st.dropped_stage += c.stats.dropped_stage;
          st.dropped_failure += c.stats.dropped_failure;
          st.anchored += c.stats.anchored;
          st.real_deltas += c.stats.real_deltas;
          for (std::size_t k = 0; k < st.eta_buckets.size(); ++k) st.eta_buckets[k] += c.stats.eta_buckets[k];
          add_counts(out.train_counts, c.counts);
          for (const auto& [tm, wm] : c.mass) {
            out.train_counts.triggered_weight_mass += tm;
            out.train_counts.weight_mass += wm;
          }
          return c.line_numbers;
        });
    if (w.lines() != st.kept)
      throw format_error(ErrorSite{(wdir / "train.jsonl").string(), "", ""},
                         "self-check: wrote " + std::to_string(w.lines()) + " lines for " + std::to_string(st.kept) +
                             " admitted records");
    w.commit();
  }

  if (auto w = eta_histogram_warning(st)) out.warnings.push_back(*w);
  nlohmann::json eta = nlohmann::json::object();
  for (std::size_t i = 0; i < kBucketNames.size(); ++i) eta[std::string(kBucketNames[i])] = st.eta_buckets[i];
  // The release writes no admission.json (build_round_records.py); the summary still carries it all.
  if (!release)
    write_json_file(wdir / "admission.json",
                  nlohmann::json{{"mode", mode_name(cfg.mode)},
                                 {"source", fs::absolute(src).string()},
                                 {"fold", fold},
                                 {"train_input", st.input},
                                 {"train_kept", st.kept},
                                 {"dropped_stage", st.dropped_stage},
                                 {"dropped_failure", st.dropped_failure},
                                 {"anchored", st.anchored},
                                 {"real_deltas", st.real_deltas},
                                 {"triggered", out.train_counts.triggered},
                                 {"quiet", out.train_counts.quiet},
                                 {"triggered_weight_mass", out.train_counts.triggered_weight_mass},
                                 {"validation_records", out.validation_records},
                                 {"eta_buckets", eta},
                                 {"warnings", out.warnings}});
  records::write_marker(wdir, "admit");
  records::publish_dir(wdir, out_dir);
  work.armed = false;
  return out;
}
#else
;
#endif

}  // namespace failbank::admit

#pragma once
// Stage 2a over a whole episode store (release `failbank-build-derived`, reference-implementation.md
// §3.4 and §5 "Folds"): read every COMPLETE episode (records::StoreReader, fail-closed), attach its
// outcome, derive one record per step, and split episode-wise by initial-state offset BEFORE any
// admission. For each held-out offset o:
//   derived/folds/offset_<o>/validation.jsonl = the records of episodes with offset o,
//   derived/folds/offset_<o>/train.jsonl      = all other records,
//   derived/folds/offset_<o>/manifest.json    = counts;
// plus derived/schema_version.txt. Records are written in store order (episode directories
// sorted, rows in order), so the same store gives the same bytes.
#include <algorithm>
#include <array>
#include <atomic>
#include <condition_variable>
#include <cstddef>
#include <filesystem>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <span>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/admit/block_file.hpp"
#include "failbank/admit/derive.hpp"
#include "failbank/admit/derived_io.hpp"
#include "failbank/admit/derived_json.hpp"
#include "failbank/admit/outcome_attach.hpp"
#include "failbank/admit/round.hpp"
#include "failbank/admit/staging.hpp"
#include "failbank/core/compilation.hpp"
#include "failbank/records/episode_store.hpp"
#include "failbank/records/output_guard.hpp"
#include "failbank/records/python_dumps.hpp"

namespace failbank::admit {

/// The manifest's outcome-filter note (the release writes "DISABLED …": every step of every
/// COMPLETE episode is derived, success or not; §3.4).
inline constexpr const char* kOutcomeFilterNote = "DISABLED: every step of every COMPLETE episode is derived";
/// The release's wording of the same note (pipeline/build_derived.py write_folds).
inline constexpr const char* kReleaseOutcomeFilterNote = "DISABLED -- failures are the point of this collection";

struct DeriveOptions {
  Thresholds thresholds{};
  std::vector<std::string> heldout_offsets{"0"};  ///< the paper holds out offset 0 (`--folds 0`)
  /// Worker threads over episodes (0 = std::thread::hardware_concurrency()). The output bytes
  /// and the summary do not depend on it.
  unsigned threads = 0;
  /// Check every blob a step references (size and sha256, once per distinct blob;
  /// records::ReaderOptions::verify_blobs): a missing or damaged blob refuses its episode. On by
  /// default (fail closed); off only for speed on a store verified otherwise.
  bool verify_blobs = true;
  /// Throw (before anything is published) when any episode is refused (damaged, unfinished,
  /// unknown outcome, or listed in the store's committed/ index but missing), naming the store,
  /// the first refused episode and every other one. On by default (fail closed), in the API as
  /// in `failbank derive`. false = the release's behaviour (`failbank derive --allow-refused`):
  /// derive the rest and list the refused ones in DeriveSummary::refusals. Even then a store
  /// whose every episode is refused is an error, not an empty fold.
  bool fail_on_refusal = true;
  /// Replace an existing output folder (derived root or fold) that carries no derive/admit
  /// marker, e.g. one written before the marker existed or by the release (`--force`). An
  /// output that is, contains or lies inside the store's data is still refused.
  bool replace_unmarked = false;
};

struct FoldSummary {
  std::string heldout_offset;
  std::size_t train_records = 0;
  std::size_t validation_records = 0;
  std::size_t train_triggered = 0;
  std::array<std::size_t, 5> stage_counts_train{};  ///< indexed like kStages
};

struct DeriveSummary {
  std::size_t episodes = 0;
  std::size_t records = 0;
  std::vector<std::string> refusals;  ///< "<path>: <reason>" of every episode left out
  std::vector<FoldSummary> folds;
};

inline fs::path fold_dir(const fs::path& root, const std::string& offset) {
  return root / "derived" / "folds" / ("offset_" + offset);
}

inline nlohmann::json fold_manifest(const FoldSummary& f, const Thresholds& th) {
  const char* note = th.release_json_types ? kReleaseOutcomeFilterNote : kOutcomeFilterNote;
  nlohmann::json stages = nlohmann::json::object();
  for (std::size_t i = 0; i < kStages.size(); ++i)
    if (f.stage_counts_train[i] > 0) stages[std::string(stage_name(kStages[i]))] = f.stage_counts_train[i];
  return nlohmann::json{{"schema_version", records::kDerivedSchemaVersion},
                        {"heldout_offset", f.heldout_offset},
                        {"outcome_filter", note},
                        {"risk_threshold", th.risk_threshold},
                        {"stage_counts_train", stages},
                        {"train_records", f.train_records},
                        {"validation_records", f.validation_records},
                        {"train_triggered", f.train_triggered}};
}

/// The bytes of a fold's manifest.json: canonical JSON and a newline (this library), or with
/// Thresholds::release_json_types the release's `json.dumps(..., indent=2, sort_keys=True)`
/// without a final newline (nlohmann's dump(2) over its sorted object is that text for these
/// ASCII keys, integers and the one shortest-repr float).
inline std::string fold_manifest_text(const FoldSummary& f, const Thresholds& th) {
  const nlohmann::json m = fold_manifest(f, th);
  if (th.release_json_types) return m.dump(2);
  return records::canonical_json(m) + "\n";
}

/// Stage 2b fused into the derive pass (the whole read -> derive -> admit -> write pipeline):
/// the train records of every fold are also gated and written to
/// `<round_root>/derived/folds/offset_<o>/train.jsonl`, and validation is written there unchanged.
/// Each admitted record is self-checked (verify_round) before it is written; the standalone
/// admit_store additionally reads its output back, as the release does. With
/// `config.thresholds.release_json_types` the round is spelled as admit_store spells it
/// (`failbank admit --release-compat`, the release's build_round_records.py): every train and
/// validation line of the round is Python's json.dumps of the derived line just written, an
/// anchored target replacing executed_action in place; otherwise the round's lines are the
/// canonical derived lines. Either way the round's bytes are those admit_store writes from the
/// derived folds of the same pass.
struct FusedAdmission {
  AdmitConfig config{};
  fs::path round_root;
};

struct PipelineSummary {
  DeriveSummary derive;
  std::vector<AdmitStats> admit;  ///< per fold, when admission was fused in
  /// Admission's warnings, as admit_store gives them (an η histogram with one bucket above 95 %).
  std::vector<std::string> warnings;
};

namespace detail {
inline void link_if_present(const fs::path& src, const fs::path& dst) {
  std::error_code ec;
  if (!fs::exists(src, ec) || fs::exists(fs::symlink_status(dst, ec))) return;
  fs::create_directory_symlink(fs::absolute(src), dst, ec);
  if (ec) throw io_error(ErrorSite{dst.string(), "", ""}, "cannot symlink to " + src.string() + ": " + ec.message());
}
}  // namespace detail

/// Make `dst` reach the blobs/ and episodes/ of the store (or round) at `src`: each is symlinked
/// (absolute) unless `dst` already has one, and skipped when `src` has none or `dst` is `src`.
/// derive_store (with an out_root), admit_store and the loop's stages call it, so the records a
/// later stage reads always come with the blobs they reference (merge_bank refuses a record
/// whose blob no round provides).
inline void link_store_data(const fs::path& src, const fs::path& dst) {
  std::error_code ec;
  if (fs::exists(dst, ec) && fs::equivalent(src, dst, ec)) return;
  detail::link_if_present(src / "blobs", dst / "blobs");
  detail::link_if_present(src / "episodes", dst / "episodes");
}

namespace detail {

/// One episode's share of the output, computed by any worker: its derived lines (each ending
/// in '\n'; the same bytes go to a fold's train or validation file) and, with admission, its
/// admitted train lines, plus the counts the manifests need. The buffers keep their size (and
/// old bytes) across episodes, so they are never zero-filled again; lines() and admitted() are
/// the current episode's bytes (empty unless `derived`).
struct EpisodeBlocks {
  std::string lines_buf, admitted_buf;
  std::size_t lines_size = 0, admitted_size = 0;
  std::string_view lines() const { return {lines_buf.data(), lines_size}; }
  std::string_view admitted() const { return {admitted_buf.data(), admitted_size}; }
  /// The round's validation lines when they are not lines() (a release-spelled round): the
  /// json.dumps spelling of every line, one per line. Empty otherwise.
  std::string round_validation;
  std::string spelled, target_text;  ///< scratch of the release spelling
  std::string offset;
  bool derived = false;
  std::size_t records = 0;
  std::size_t triggered = 0;
  std::array<std::size_t, 5> stage_counts{};  ///< indexed like kStages
  AdmitStats admit;
  std::vector<StepSignals> signals;  ///< scratch, kept across episodes
  void clear() {
    offset.clear();
    round_validation.clear();
    lines_size = admitted_size = 0;
    derived = false;
    records = triggered = 0;
    stage_counts = {};
    admit = {};
  }
};

/// Stage 2a (and, when `admission` is set, Stage 2b) of one episode's step views straight into
/// canonical lines: the values are those of derive_episode + keep_record/assign_target +
/// verify_round, the bytes those of append_derived_json on the records, but no DerivedRecord is
/// built. Members of a view's canonical spans are copied verbatim (records/step_view.hpp proves
/// they are the writer's bytes); a view with `full` set is serialised from its RawStep.
/// `admit_it` is false when the episode is validation in every fold (it is then never gated).
inline void derive_episode_lines(const records::EpisodeRaw& manifest, std::span<const records::StepView> steps,
                                 const EpisodeOutcome& outcome, const Thresholds& th_in, const FusedAdmission* admission,
                                 bool admit_it, EpisodeBlocks& out) {
  Thresholds scratch;
  const Thresholds& th = episode_thresholds(manifest, th_in, scratch);
  auto& sig = out.signals;
  sig.clear();
  sig.reserve(steps.size());
  for (const auto& s : steps) sig.push_back(signals_of(s));
  const auto crossing = first_risk_row(sig, th);
  out.offset = outcome.offset;
  out.derived = true;
  // One output buffer per stream for the whole episode (a derived line is ~4.3 KB).
  detail::OutBuffer lines(out.lines_buf, steps.size() * 4608 + 8192, out.lines_size);
  detail::OutBuffer admitted(out.admitted_buf, admission && admit_it ? steps.size() * 2048 + 8192 : 0,
                             out.admitted_size);
  for (std::size_t t = 0; t < steps.size(); ++t) {
    const records::StepView& s = steps[t];
    const std::string rid = records::record_id(manifest.episode_id, t);
    const RowDerivation r = derive_row(sig, t, s, crossing, th);
    const Stage stage = r.stage.stage;
    DerivedView v;
    v.aftermath = &r.aftermath;
    v.curriculum_stage = stage_name(stage);
    v.episode_id = manifest.episode_id;
    v.eventual_success = outcome.eventual_success;
    v.teacher_target = &s.teacher_target;
    v.nominal_action = &s.nominal_action;
    if (s.full) {
      v.formal_projection = &s.full->formal_projection;
      v.nominal_action_chunk_ref = s.full->nominal_action_chunk_ref ? &*s.full->nominal_action_chunk_ref : nullptr;
      v.observation_refs = &s.full->model_input_refs;
      v.raw_observation_refs = &s.full->raw_observation_refs;
    } else {
      v.text = s.text;
    }
    v.infer_call_index = s.infer_call_index;
    v.offset = outcome.offset;
    v.outcomes = &r.outcomes;
    v.triggered = s.triggered;
    v.quiet = !v.triggered;
    v.record_id = rid;
    v.risk_threshold = th.risk_threshold;
    v.step_index = s.step_index;
    if (r.stage.steps_to_first_risk) v.steps_to_first_risk = *r.stage.steps_to_first_risk;
    v.teacher = teacher_view(r.teacher);
    v.release_types = th.release_json_types;
    const std::size_t begin = lines.size();
    append_derived_json(lines, v);
    lines.append("\n");
    ++out.records;
    if (v.triggered) ++out.triggered;
    out.stage_counts[static_cast<std::size_t>(stage)] += 1;
    if (!admission || !admit_it) continue;

    const AdmitConfig& cfg = admission->config;
    AdmitStats& st = out.admit;
    ++st.input;
    const AdmissionInput in{stage, outcome.eventual_success, s.triggered, s.nominal_action, s.teacher_target};
    if (!keep_record(in, cfg.thresholds)) {
      if (stage == Stage::S3_emergency || stage == Stage::POST_crossing) ++st.dropped_stage;
      else ++st.dropped_failure;
      continue;
    }
    const TargetAssignment a = assign_target(in, cfg.mode, cfg.thresholds);
    ++st.kept;
    if (a.real_delta) ++st.real_deltas;
    if (s.triggered) ++st.eta_buckets[static_cast<std::size_t>(r.teacher.bucket)];
    if (a.anchored) ++st.anchored;
    verify_admitted(stage, outcome.eventual_success, v.triggered, s.nominal_action, a.anchored ? a.target : s.teacher_target,
                    cfg, {}, rid);
    if (cfg.thresholds.release_json_types) {
      // admit_store's release spelling of the derived line just written (minus its '\n').
      const std::string_view line(lines.data() + begin, lines.size() - begin - 1);
      out.spelled.clear();
      if (a.anchored) {
        out.target_text = records::python_float_list(a.target);
        const records::PythonDumpsSet set{records::keys::teacher_target, out.target_text};
        records::append_python_dumps(out.spelled, line, std::span<const records::PythonDumpsSet>(&set, 1),
                                     ErrorSite{"", rid, ""});
      } else {
        records::append_python_dumps(out.spelled, line, {}, ErrorSite{"", rid, ""});
      }
      out.spelled += '\n';
      admitted.append(out.spelled);
      continue;
    }
    if (!a.anchored) {
      admitted.append(std::string_view(lines.data() + begin, lines.size() - begin));
      continue;
    }
    v.teacher_target = &a.target;
    v.text.executed_action = {};  // the anchored target is serialised from its value
    append_derived_json(admitted, v);
    admitted.append("\n");
  }
}

/// The same over a loaded episode (every step through the full-parse branch: the reference the
/// view fast path is tested against).
inline void derive_episode_lines(const records::LoadedEpisode& ep, const EpisodeOutcome& outcome, const Thresholds& th,
                                 const FusedAdmission* admission, bool admit_it, EpisodeBlocks& out) {
  std::vector<records::StepView> views;
  views.reserve(ep.steps.size());
  for (const auto& s : ep.steps) views.push_back(records::view_of(s));
  derive_episode_lines(ep.manifest, views, outcome, th, admission, admit_it, out);
}

/// Every line of `lines` (each ending in '\n') in Python's json.dumps spelling, appended to `out`.
inline void respell_lines(std::string_view lines, std::string& out, const fs::path& episode) {
  std::size_t start = 0, row = 0;
  while (start < lines.size()) {
    const std::size_t nl = lines.find('\n', start);
    const std::size_t end = nl == std::string_view::npos ? lines.size() : nl;
    records::append_python_dumps(out, lines.substr(start, end - start), {},
                                 ErrorSite{episode.string(), "row " + std::to_string(row), ""});
    out += '\n';
    start = end + 1;
    ++row;
  }
}

struct FoldFiles {
  std::unique_ptr<BlockFile> train, validation, round_train, round_validation;
};

inline void add_stats(AdmitStats& to, const AdmitStats& from) {
  to.input += from.input;
  to.kept += from.kept;
  to.dropped_stage += from.dropped_stage;
  to.dropped_failure += from.dropped_failure;
  to.anchored += from.anchored;
  to.real_deltas += from.real_deltas;
  for (std::size_t i = 0; i < to.eta_buckets.size(); ++i) to.eta_buckets[i] += from.eta_buckets[i];
}

/// The fail-closed rule of run_pipeline over its refusals (see there): throws format_error
/// naming the store and the first refused episode (and listing the others) when `fail` and any
/// episode was refused, or when episodes were refused and none derived.
inline void refuse_refused(const fs::path& root, const DeriveSummary& summary, bool fail) {
  if (summary.refusals.empty()) return;
  if (!fail && summary.episodes > 0) return;
  std::string msg = std::to_string(summary.refusals.size()) + " episode(s) refused";
  if (summary.episodes == 0) msg += " and none derived";
  msg += ", nothing published; the first: " + summary.refusals.front();
  for (std::size_t i = 1; i < summary.refusals.size(); ++i) msg += "\n  refused: " + summary.refusals[i];
  if (fail) msg += "\n(DeriveOptions::fail_on_refusal = false / `failbank derive --allow-refused` derives the rest)";
  throw format_error(ErrorSite{root.string(), "", ""}, msg);
}

}  // namespace detail

/// Derive `root`'s store and write the folds under `out_root` (default: `root` itself, as the
/// release does); optionally gate the train folds in the same pass. An `out_root` (or round root)
/// other than `root` gets symlinks to the store's blobs/ and episodes/ (link_store_data). A
/// refused episode (reader refusal, unknown outcome, or an episode the store's committed/ index
/// lists but whose folder is gone) fails the whole pass before anything is published, unless
/// opt.fail_on_refusal is false; then the refused episodes are listed, and only a pass that
/// derived none of the store's episodes fails.
///
/// Episodes are read (as step views), derived, gated and serialised on `opt.threads` workers,
/// a bounded ring of episodes ahead of the calling thread, which writes them in store order; so
/// the files hold the records in store order (episode directories sorted, rows in order) and the
/// bytes do not depend on the thread count. An exception (a non-finite value, a failed self-check, a write
/// error) is the one of the first such episode in store order, and no output file is published.
FAILBANK_DECL PipelineSummary run_pipeline(const fs::path& root, const DeriveOptions& opt, fs::path out_root,
                                           const FusedAdmission* admission)
#if FAILBANK_DEFINITIONS
{
  opt.thresholds.validate();
  if (opt.heldout_offsets.empty()) throw invalid_argument(ErrorSite{"", "", "heldout_offsets"}, "need at least one fold");
  if (out_root.empty()) out_root = root;
  if (!fs::is_directory(root / "episodes"))
    throw io_error(ErrorSite{(root / "episodes").string(), "", ""}, "not an episode store (no episodes/ directory)");
  if (admission) admission->config.thresholds.validate();
  for (const auto& o : opt.heldout_offsets) records::require_plain_name("heldout_offsets", o);
  // Fail closed on the outputs (records/output_guard.hpp): never inside (or containing) the
  // store's data directories, and a fold directory that exists is replaced only if derive (or,
  // for a round, admit) wrote it.
  const records::StoreLayout store{root};
  const std::vector<fs::path> store_inputs{store.episodes(), store.blobs(), store.partial(), root / "results",
                                           store.committed()};
  auto guard_root = [&](const fs::path& out, const char* command) {
    records::refuse_overlap(command, out / "derived", store_inputs);
    if (records::detail::resolved_path(out) != records::detail::resolved_path(root)) {
      records::refuse_overlap(command, out, store_inputs);
      if (records::detail::path_within(records::detail::resolved_path(root), records::detail::resolved_path(out)))
        throw invalid_argument(ErrorSite{out.string(), "", ""},
                               std::string("failbank ") + command + ": the output contains the store " + root.string());
      records::check_output_dir(command, out, opt.replace_unmarked);
    }
    for (const auto& o : opt.heldout_offsets) records::check_output_dir(command, fold_dir(out, o), opt.replace_unmarked);
  };
  // A root other than the store is marked as soon as it is known to be ours, so a run killed
  // later may be repeated.
  auto mark_root = [&](const fs::path& out, const char* command) {
    if (records::detail::resolved_path(out) == records::detail::resolved_path(root)) return;
    records::detail::make_dirs(out);
    records::write_marker(out, command);
  };
  guard_root(out_root, "derive");
  if (admission) {
    guard_root(admission->round_root, "admit");
    if (records::detail::path_within(records::detail::resolved_path(admission->round_root / "derived"),
                                     records::detail::resolved_path(out_root / "derived")) ||
        records::detail::path_within(records::detail::resolved_path(out_root / "derived"),
                                     records::detail::resolved_path(admission->round_root / "derived")))
      throw invalid_argument(ErrorSite{admission->round_root.string(), "", ""},
                             "the round root must not share derived/ with the derived root");
  }
  mark_root(out_root, "derive");
  if (admission) mark_root(admission->round_root, "admit");

  PipelineSummary result;
  DeriveSummary& summary = result.derive;
  const std::size_t nf = opt.heldout_offsets.size();
  summary.folds.resize(nf);
  result.admit.resize(admission ? nf : 0);
  // Each fold is built in a sibling work directory and published whole with one rename
  // (records::publish_dir), so a kill leaves the old fold or the new one, never train.jsonl of
  // one run beside manifest.json of another. The guards remove the work directories (ours) on
  // any exception; `files` is declared after them, so its temp files go first.
  std::vector<std::unique_ptr<records::WorkDirGuard>> work, round_work;
  for (std::size_t f = 0; f < nf; ++f) {
    work.push_back(std::make_unique<records::WorkDirGuard>(records::make_work_dir(fold_dir(out_root, opt.heldout_offsets[f]))));
    if (admission)
      round_work.push_back(std::make_unique<records::WorkDirGuard>(
          records::make_work_dir(fold_dir(admission->round_root, opt.heldout_offsets[f]))));
  }
  std::vector<detail::FoldFiles> files(nf);
  for (std::size_t f = 0; f < nf; ++f) {
    summary.folds[f].heldout_offset = opt.heldout_offsets[f];
    const fs::path& dir = work[f]->path;
    files[f].train = std::make_unique<BlockFile>(dir / "train.jsonl");
    files[f].validation = std::make_unique<BlockFile>(dir / "validation.jsonl");
    if (admission) {
      const fs::path& rdir = round_work[f]->path;
      files[f].round_train = std::make_unique<BlockFile>(rdir / "train.jsonl");
      files[f].round_validation = std::make_unique<BlockFile>(rdir / "validation.jsonl");
    }
  }

  const std::vector<fs::path> dirs = records::StoreReader(root).episode_dirs();
  const std::size_t n = dirs.size();
  std::vector<std::string> outcome_refusals(n);
  std::vector<std::optional<records::Refusal>> read_refusals(n);

  // Workers claim episodes in order and compute each into a slot of a ring; this (the calling)
  // thread takes the slots in store order, adds them to the summary and writes them. Writing
  // from one thread keeps the workers off the fold files' inode locks (two threads writing the
  // same file at once serialise in the kernel, and the loser spins), and a worker never waits for
  // another worker's episode, only for a free slot.
  unsigned threads = opt.threads ? opt.threads : std::max(1u, std::thread::hardware_concurrency());
  threads = static_cast<unsigned>(std::min<std::size_t>(threads, std::max<std::size_t>(n, 1)));
  struct Slot {
    detail::EpisodeBlocks blk;
    std::exception_ptr err;
    bool ready = false;  // guarded by mu
  };
  const std::size_t window = 2 * static_cast<std::size_t>(threads) + 2;
  std::vector<Slot> slots(window);
  std::mutex mu;
  std::condition_variable cv_ready, cv_space;
  std::size_t next_claim = 0, next_write = 0;  // guarded by mu
  bool stop = false;                           // guarded by mu
  std::vector<std::pair<std::size_t, std::exception_ptr>> errors;

  auto worker = [&] {
    records::ReaderOptions ro;
    ro.verify_blobs = opt.verify_blobs;
    records::StoreReader reader(root, ro);
    records::ViewScratch scratch;
    for (;;) {
      std::size_t i = 0;
      {
        std::unique_lock<std::mutex> lock(mu);
        // Slot i % window is free once episode i - window is written.
        cv_space.wait(lock, [&] { return stop || next_claim >= n || next_claim < next_write + window; });
        if (stop || next_claim >= n) return;
        i = next_claim++;
      }
      Slot& slot = slots[i % window];
      detail::EpisodeBlocks& blk = slot.blk;
      blk.clear();
      slot.err = nullptr;
      try {
        if (auto refusal = reader.load_view(dirs[i], scratch)) {
          read_refusals[i] = std::move(*refusal);
        } else {
          const records::EpisodeView& ep = scratch.episode;
          std::optional<EpisodeOutcome> outcome;
          try {
            outcome = resolve_outcome(ep);
          } catch (const failbank::error& e) {
            outcome_refusals[i] = ep.dir.string() + ": " + e.what();
          }
          if (outcome) {
            bool any_train = false;
            for (const auto& o : opt.heldout_offsets) any_train = any_train || o != outcome->offset;
            detail::derive_episode_lines(ep.manifest, ep.steps, *outcome, opt.thresholds, admission, any_train, blk);
            const bool any_validation = std::find(opt.heldout_offsets.begin(), opt.heldout_offsets.end(),
                                                  outcome->offset) != opt.heldout_offsets.end();
            if (admission && admission->config.thresholds.release_json_types && any_validation)
              detail::respell_lines(blk.lines(), blk.round_validation, ep.dir);
          }
        }
      } catch (...) {
        slot.err = std::current_exception();
      }
      {
        std::lock_guard<std::mutex> lock(mu);
        slot.ready = true;
      }
      cv_ready.notify_one();
    }
  };

  std::vector<std::thread> pool;
  for (unsigned k = 0; k < threads; ++k) pool.emplace_back(worker);
  auto append = [](BlockFile& f, std::string_view bytes) {
    if (!bytes.empty()) f.write_at(f.reserve(bytes.size()), bytes);
  };
  for (std::size_t i = 0; i < n; ++i) {
    Slot& slot = slots[i % window];
    {
      std::unique_lock<std::mutex> lock(mu);
      cv_ready.wait(lock, [&] { return slot.ready; });
    }
    try {
      if (slot.err) std::rethrow_exception(slot.err);
      const detail::EpisodeBlocks& blk = slot.blk;
      if (blk.derived) {
        ++summary.episodes;
        summary.records += blk.records;
        for (std::size_t f = 0; f < nf; ++f) {
          FoldSummary& fsum = summary.folds[f];
          detail::FoldFiles& ff = files[f];
          if (blk.offset == opt.heldout_offsets[f]) {
            fsum.validation_records += blk.records;
            append(*ff.validation, blk.lines());
            if (admission)
              append(*ff.round_validation,
                     admission->config.thresholds.release_json_types ? std::string_view(blk.round_validation) : blk.lines());
            continue;
          }
          fsum.train_records += blk.records;
          fsum.train_triggered += blk.triggered;
          for (std::size_t k = 0; k < kStages.size(); ++k) fsum.stage_counts_train[k] += blk.stage_counts[k];
          append(*ff.train, blk.lines());
          if (admission) {
            detail::add_stats(result.admit[f], blk.admit);
            append(*ff.round_train, blk.admitted());
          }
        }
      }
    } catch (...) {
      // The first failing episode in store order; no output file is published.
      errors.emplace_back(i, std::current_exception());
    }
    {
      std::lock_guard<std::mutex> lock(mu);
      slot.ready = false;
      next_write = i + 1;
      if (!errors.empty()) stop = true;
    }
    cv_space.notify_all();
    if (!errors.empty()) break;
  }
  for (auto& t : pool) t.join();
  if (!errors.empty()) {
    std::sort(errors.begin(), errors.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
    std::rethrow_exception(errors.front().second);
  }
  for (const auto& r : outcome_refusals)
    if (!r.empty()) summary.refusals.push_back(r);
  for (const auto& r : read_refusals)
    if (r) summary.refusals.push_back(r->message());
  // Episodes the store's committed/ index lists but that are gone (records/episode_store.hpp).
  for (const auto& r : records::StoreReader(root).missing_episodes()) summary.refusals.push_back(r.message());
  detail::refuse_refused(root, summary, opt.fail_on_refusal);

  for (std::size_t f = 0; f < nf; ++f) {
    const std::string manifest = fold_manifest_text(summary.folds[f], opt.thresholds);
    files[f].train->commit();
    files[f].validation->commit();
    records::detail::atomic_write_file(work[f]->path / "manifest.json", manifest, false);
    records::write_marker(work[f]->path, "derive");
    if (admission) {
      files[f].round_train->commit();
      files[f].round_validation->commit();
      records::detail::atomic_write_file(round_work[f]->path / "manifest.json", manifest, false);
      records::write_marker(round_work[f]->path, "admit");
    }
  }
  for (std::size_t f = 0; f < nf; ++f) {
    records::publish_dir(work[f]->path, fold_dir(out_root, opt.heldout_offsets[f]));
    work[f]->armed = false;
    if (admission) {
      records::publish_dir(round_work[f]->path, fold_dir(admission->round_root, opt.heldout_offsets[f]));
      round_work[f]->armed = false;
    }
  }
  for (const fs::path& r : {out_root, admission ? admission->round_root : fs::path{}}) {
    if (r.empty()) continue;
    records::detail::make_dirs(r / "derived");
    records::detail::atomic_write_file(r / "derived" / "schema_version.txt",
                                       std::string(records::kDerivedSchemaVersion) + "\n", false);
    // The records reference the store's blobs: a derived root outside the store links them in.
    link_store_data(root, r);
  }
  for (std::size_t f = 0; f < result.admit.size(); ++f)
    if (auto w = eta_histogram_warning(result.admit[f])) result.warnings.push_back("offset_" + result.derive.folds[f].heldout_offset + ": " + *w);
  return result;
}
#else
;
#endif

FAILBANK_DECL DeriveSummary derive_store(const fs::path& root, const DeriveOptions& opt = {}, fs::path out_root = {})
#if FAILBANK_DEFINITIONS
{
  return run_pipeline(root, opt, std::move(out_root), nullptr).derive;
}
#else
;
#endif

/// Load every good episode with its outcome, for repeated in-memory derivations (sensitivity).
struct RawEpisode {
  records::LoadedEpisode episode;
  EpisodeOutcome outcome;
};

FAILBANK_DECL std::vector<RawEpisode> load_raw_episodes(const fs::path& root, std::vector<std::string>* refusals = nullptr,
                                                        const records::ReaderOptions& reader_options = {})
#if FAILBANK_DEFINITIONS
{
  std::vector<RawEpisode> out;
  records::StoreReader reader(root, reader_options);
  const auto scan = reader.for_each([&](records::LoadedEpisode&& ep) {
    try {
      EpisodeOutcome o = resolve_outcome(ep);
      out.push_back({std::move(ep), std::move(o)});
    } catch (const failbank::error& e) {
      if (refusals) refusals->push_back(ep.dir.string() + ": " + e.what());
    }
  });
  if (refusals)
    for (const auto& r : scan.refusals) refusals->push_back(r.message());
  return out;
}
#else
;
#endif

}  // namespace failbank::admit

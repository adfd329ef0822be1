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
#include <array>
#include <cstddef>
#include <filesystem>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/admit/derive.hpp"
#include "failbank/admit/derived_io.hpp"
#include "failbank/admit/derived_json.hpp"
#include "failbank/admit/outcome_attach.hpp"
#include "failbank/admit/round.hpp"
#include "failbank/admit/staging.hpp"
#include "failbank/records/episode_store.hpp"

namespace failbank::admit {

/// The manifest's outcome-filter note (the release writes "DISABLED …": every step of every
/// COMPLETE episode is derived, success or not; §3.4).
inline constexpr const char* kOutcomeFilterNote = "DISABLED: every step of every COMPLETE episode is derived";

struct DeriveOptions {
  Thresholds thresholds{};
  std::vector<std::string> heldout_offsets{"0"};  ///< the paper holds out offset 0 (`--folds 0`)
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
  nlohmann::json stages = nlohmann::json::object();
  for (std::size_t i = 0; i < kStages.size(); ++i)
    if (f.stage_counts_train[i] > 0) stages[std::string(stage_name(kStages[i]))] = f.stage_counts_train[i];
  return nlohmann::json{{"schema_version", records::kDerivedSchemaVersion},
                        {"heldout_offset", f.heldout_offset},
                        {"outcome_filter", kOutcomeFilterNote},
                        {"risk_threshold", th.risk_threshold},
                        {"stage_counts_train", stages},
                        {"train_records", f.train_records},
                        {"validation_records", f.validation_records},
                        {"train_triggered", f.train_triggered}};
}

/// Stage 2b fused into the derive pass (the whole read -> derive -> admit -> write pipeline):
/// the train records of every fold are also gated and written to
/// `<round_root>/derived/folds/offset_<o>/train.jsonl`, and validation is written there unchanged.
/// Each admitted record is self-checked (verify_round) before it is written; the standalone
/// admit_store additionally reads its output back, as the release does.
struct FusedAdmission {
  AdmitConfig config{};
  fs::path round_root;
};

struct PipelineSummary {
  DeriveSummary derive;
  std::vector<AdmitStats> admit;  ///< per fold, when admission was fused in
};

namespace detail {
struct FoldWriters {
  std::unique_ptr<AtomicLineWriter> train, validation, round_train, round_validation;
};
}  // namespace detail

/// Derive `root`'s store and write the folds under `out_root` (default: `root` itself, as the
/// release does); optionally gate the train folds in the same pass. Refused episodes (reader
/// refusal or unknown outcome) are listed, not fatal.
inline PipelineSummary run_pipeline(const fs::path& root, const DeriveOptions& opt, fs::path out_root,
                                    const FusedAdmission* admission) {
  opt.thresholds.validate();
  if (opt.heldout_offsets.empty()) throw invalid_argument(ErrorSite{"", "", "heldout_offsets"}, "need at least one fold");
  if (out_root.empty()) out_root = root;
  if (!fs::is_directory(root / "episodes"))
    throw io_error(ErrorSite{(root / "episodes").string(), "", ""}, "not an episode store (no episodes/ directory)");
  if (admission) admission->config.thresholds.validate();

  PipelineSummary result;
  DeriveSummary& summary = result.derive;
  const std::size_t nf = opt.heldout_offsets.size();
  summary.folds.resize(nf);
  result.admit.resize(admission ? nf : 0);
  std::vector<detail::FoldWriters> w(nf);
  for (std::size_t f = 0; f < nf; ++f) {
    summary.folds[f].heldout_offset = opt.heldout_offsets[f];
    const fs::path dir = fold_dir(out_root, opt.heldout_offsets[f]);
    w[f].train = std::make_unique<AtomicLineWriter>(dir / "train.jsonl");
    w[f].validation = std::make_unique<AtomicLineWriter>(dir / "validation.jsonl");
    if (admission) {
      const fs::path rdir = fold_dir(admission->round_root, opt.heldout_offsets[f]);
      w[f].round_train = std::make_unique<AtomicLineWriter>(rdir / "train.jsonl");
      w[f].round_validation = std::make_unique<AtomicLineWriter>(rdir / "validation.jsonl");
    }
  }

  records::StoreReader reader(root);
  std::string line, gated;
  const records::StoreScan scan = reader.for_each([&](records::LoadedEpisode&& ep) {
    EpisodeOutcome outcome;
    try {
      outcome = resolve_outcome(ep);
    } catch (const failbank::error& e) {
      summary.refusals.push_back(ep.dir.string() + ": " + e.what());
      return;
    }
    auto recs = derive_episode_consuming(ep.manifest, ep.steps, outcome, opt.thresholds);
    ++summary.episodes;
    summary.records += recs.size();
    for (auto& d : recs) {
      line.clear();
      append_derived_json(line, d);
      const Stage stage = *parse_stage(d.curriculum_stage);
      for (std::size_t f = 0; f < nf; ++f) {
        FoldSummary& fsum = summary.folds[f];
        if (d.offset == opt.heldout_offsets[f]) {
          w[f].validation->line(line);
          if (admission) w[f].round_validation->line(line);
          ++fsum.validation_records;
          continue;
        }
        w[f].train->line(line);
        ++fsum.train_records;
        if (d.triggered) ++fsum.train_triggered;
        fsum.stage_counts_train[static_cast<std::size_t>(stage)] += 1;
        if (!admission) continue;
        AdmitStats& st = result.admit[f];
        ++st.input;
        const AdmissionInput in{stage, d.eventual_success, d.formal_projection.triggered, d.nominal_action,
                                d.teacher_target};
        if (!keep_record(in, admission->config.thresholds)) {
          if (stage == Stage::S3_emergency || stage == Stage::POST_crossing) ++st.dropped_stage;
          else ++st.dropped_failure;
          continue;
        }
        const TargetAssignment a = assign_target(in, admission->config.mode, admission->config.thresholds);
        ++st.kept;
        if (a.real_delta) ++st.real_deltas;
        if (!a.anchored) {
          verify_round(std::span<const records::DerivedRecord>(&d, 1), admission->config);
          w[f].round_train->line(line);
          continue;
        }
        ++st.anchored;
        records::DerivedRecord anchored = d;
        anchored.teacher_target = a.target;
        verify_round(std::span<const records::DerivedRecord>(&anchored, 1), admission->config);
        gated.clear();
        append_derived_json(gated, anchored);
        w[f].round_train->line(gated);
      }
    }
  });
  for (const auto& r : scan.refusals) summary.refusals.push_back(r.message());

  for (std::size_t f = 0; f < nf; ++f) {
    w[f].train->commit();
    w[f].validation->commit();
    const nlohmann::json manifest = fold_manifest(summary.folds[f], opt.thresholds);
    write_json_file(fold_dir(out_root, opt.heldout_offsets[f]) / "manifest.json", manifest);
    if (admission) {
      w[f].round_train->commit();
      w[f].round_validation->commit();
      write_json_file(fold_dir(admission->round_root, opt.heldout_offsets[f]) / "manifest.json", manifest);
    }
  }
  for (const fs::path& r : {out_root, admission ? admission->round_root : fs::path{}}) {
    if (r.empty()) continue;
    records::detail::make_dirs(r / "derived");
    records::detail::atomic_write_file(r / "derived" / "schema_version.txt",
                                       std::string(records::kDerivedSchemaVersion) + "\n", false);
  }
  return result;
}

inline DeriveSummary derive_store(const fs::path& root, const DeriveOptions& opt = {}, fs::path out_root = {}) {
  return run_pipeline(root, opt, std::move(out_root), nullptr).derive;
}

/// Load every good episode with its outcome, for repeated in-memory derivations (sensitivity).
struct RawEpisode {
  records::LoadedEpisode episode;
  EpisodeOutcome outcome;
};

inline std::vector<RawEpisode> load_raw_episodes(const fs::path& root, std::vector<std::string>* refusals = nullptr) {
  std::vector<RawEpisode> out;
  records::StoreReader reader(root);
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

}  // namespace failbank::admit

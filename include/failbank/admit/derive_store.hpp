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
#include "failbank/admit/outcome_attach.hpp"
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

/// Derive `root`'s store and write the folds under `out_root` (default: `root` itself, as the
/// release does). Refused episodes (reader refusal or unknown outcome) are listed, not fatal.
inline DeriveSummary derive_store(const fs::path& root, const DeriveOptions& opt = {}, fs::path out_root = {}) {
  opt.thresholds.validate();
  if (opt.heldout_offsets.empty()) throw invalid_argument(ErrorSite{"", "", "heldout_offsets"}, "need at least one fold");
  if (out_root.empty()) out_root = root;
  if (!fs::is_directory(root / "episodes"))
    throw io_error(ErrorSite{(root / "episodes").string(), "", ""}, "not an episode store (no episodes/ directory)");

  DeriveSummary summary;
  summary.folds.resize(opt.heldout_offsets.size());
  std::vector<std::unique_ptr<AtomicLineWriter>> train, validation;
  for (std::size_t f = 0; f < opt.heldout_offsets.size(); ++f) {
    summary.folds[f].heldout_offset = opt.heldout_offsets[f];
    const fs::path dir = fold_dir(out_root, opt.heldout_offsets[f]);
    train.push_back(std::make_unique<AtomicLineWriter>(dir / "train.jsonl"));
    validation.push_back(std::make_unique<AtomicLineWriter>(dir / "validation.jsonl"));
  }

  records::StoreReader reader(root);
  std::string line;
  const records::StoreScan scan = reader.for_each([&](records::LoadedEpisode&& ep) {
    EpisodeOutcome outcome;
    try {
      outcome = resolve_outcome(ep);
    } catch (const failbank::error& e) {
      summary.refusals.push_back(ep.dir.string() + ": " + e.what());
      return;
    }
    const auto recs = derive_episode(ep.manifest, ep.steps, outcome, opt.thresholds);
    ++summary.episodes;
    summary.records += recs.size();
    for (const auto& d : recs) {
      line.clear();
      records::append_canonical_json(line, records::to_json_value(d));
      for (std::size_t f = 0; f < opt.heldout_offsets.size(); ++f) {
        FoldSummary& fs_ = summary.folds[f];
        if (d.offset == opt.heldout_offsets[f]) {
          validation[f]->line(line);
          ++fs_.validation_records;
        } else {
          train[f]->line(line);
          ++fs_.train_records;
          if (d.triggered) ++fs_.train_triggered;
          fs_.stage_counts_train[static_cast<std::size_t>(*parse_stage(d.curriculum_stage))] += 1;
        }
      }
    }
  });
  for (const auto& r : scan.refusals) summary.refusals.push_back(r.message());

  for (std::size_t f = 0; f < opt.heldout_offsets.size(); ++f) {
    train[f]->commit();
    validation[f]->commit();
    write_json_file(fold_dir(out_root, opt.heldout_offsets[f]) / "manifest.json",
                    fold_manifest(summary.folds[f], opt.thresholds));
  }
  records::detail::make_dirs(out_root / "derived");
  records::detail::atomic_write_file(out_root / "derived" / "schema_version.txt",
                                     std::string(records::kDerivedSchemaVersion) + "\n", false);
  return summary;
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

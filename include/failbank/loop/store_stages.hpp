#pragma once
// Binding of the loop's Stage 2 and Stage 3 to the on-disk stages of admit/ and bank/ (release
// `failbank-build-derived`, `failbank-build-round`, `failbank-merge-bank`; reference-implementation.md
// §3.4, §4.5, §5):
//   derive:     admit::derive_store(collect dir → derive dir): one record per step, split by held-out
//               offset into derived/folds/offset_<o>/{train,validation}.jsonl; the collect dir's
//               blobs/ and episodes/ are linked in so later stages (and the bank) can reach them;
//   admit:      admit::admit_store(derive dir → admit dir, fold): gate the train fold (validation
//               passes through unchanged);
//   accumulate: bank::merge_bank(admit dirs of rounds 1..k, in round order, tags r1..rk → this
//               round's accumulate dir): first-wins dedup, so the bank of round k is the union of
//               every round's admitted records whatever the guard decided (a rejection keeps it).
// collect, update and guard stay the caller's: collect must write an episode store (records/)
// into ctx.stage_dir; update fits a fresh adapter from the base on the bank at
// ctx.dir(Stage::accumulate); guard judges ctx.candidate().
// Stage order: the release derives, merges, then gates (§10 "Stage order"); here each round is
// gated before the merge, which the digest notes is equivalent per record.
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

// thresholds.hpp first: its unqualified `detail::throw_invalid` only resolves while no
// failbank::admit::detail exists yet (include-order bug in admit/, reported).
#include "failbank/admit/thresholds.hpp"
#include "failbank/admit/admit_store.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/bank/merge.hpp"
#include "failbank/core/compilation.hpp"
#include "failbank/loop/loop.hpp"
#include "failbank/loop/stages.hpp"

namespace failbank::loop {

struct StoreStageOptions {
  admit::DeriveOptions derive{};   ///< thresholds and held-out offsets (paper: offset 0)
  admit::AdmitConfig admit{};      ///< admission mode (paper: s1s2) and thresholds
  std::string fold = "offset_0";   ///< the fold whose train split is admitted and merged
  bank::MergeOptions merge{};      ///< dedup scope and the release's asserts (fold is taken from `fold`)
};

/// The bank counts of the round manifest from a merge report (train split = the bank proper).
FAILBANK_DECL BankCounts bank_counts_of(const bank::MergeReport& rep)
#if FAILBANK_DEFINITIONS
{
  BankCounts b;
  const auto& train = rep.splits[0];
  b.records = train.records;
  b.added = rep.rounds.empty() ? 0 : rep.rounds.back().splits[0].added;
  b.corrections = train.triggered;
  b.anchors = train.quiet;
  b.validation = rep.splits[1].records;
  nlohmann::json per_round = nlohmann::json::array();
  for (const auto& r : rep.rounds)
    per_round.push_back({{"tag", r.tag},
                         {"train_added", r.splits[0].added},
                         {"train_duplicates", r.splits[0].duplicates},
                         {"validation_added", r.splits[1].added}});
  b.extra = {{"train_stages", train.stages}, {"rounds", per_round}, {"blobs", rep.blobs}};
  return b;
}
#else
;
#endif

FAILBANK_DECL nlohmann::json derive_summary_json(const admit::DeriveSummary& s)
#if FAILBANK_DEFINITIONS
{
  nlohmann::json folds = nlohmann::json::array();
  for (const auto& f : s.folds)
    folds.push_back({{"heldout_offset", f.heldout_offset},
                     {"train_records", f.train_records},
                     {"validation_records", f.validation_records},
                     {"train_triggered", f.train_triggered},
                     {"stage_counts_train", f.stage_counts_train}});
  return {{"episodes", s.episodes}, {"records", s.records}, {"refusals", s.refusals}, {"folds", folds}};
}
#else
;
#endif

FAILBANK_DECL nlohmann::json admit_summary_json(const admit::AdmitStoreSummary& s)
#if FAILBANK_DEFINITIONS
{
  const auto& st = s.stats;
  const auto& c = s.train_counts;
  nlohmann::json eta = nlohmann::json::object();
  for (std::size_t i = 0; i < admit::kBucketNames.size(); ++i) eta[std::string(admit::kBucketNames[i])] = st.eta_buckets[i];
  return {{"input", st.input},
          {"eta_buckets", eta},
          {"warnings", s.warnings},
          {"kept", st.kept},
          {"dropped_stage", st.dropped_stage},
          {"dropped_failure", st.dropped_failure},
          {"anchored", st.anchored},
          {"real_deltas", st.real_deltas},
          {"validation_records", s.validation_records},
          {"train", {{"records", c.records},
                     {"by_stage", c.by_stage},
                     {"triggered", c.triggered},
                     {"quiet", c.quiet},
                     {"corrected_targets", c.corrected_targets},
                     {"from_failed_episodes", c.from_failed_episodes}}}};
}
#else
;
#endif

template <class Collect, class Update, class Guard>
struct StoreStages {
  Collect collect_fn;
  Update update_fn;
  Guard guard_fn;
  StoreStageOptions options;

  nlohmann::json collect(const StageContext& c) { return collect_fn(c); }
  nlohmann::json derive(const StageContext& c) {
    // derive_store links the collect dir's blobs/ and episodes/ into the stage dir.
    return derive_summary_json(admit::derive_store(c.dir(Stage::collect), options.derive, c.stage_dir));
  }
  nlohmann::json admit(const StageContext& c) {
    return admit_summary_json(admit::admit_store(c.dir(Stage::derive), c.stage_dir, options.fold, options.admit));
  }
  BankCounts accumulate(const StageContext& c) {
    std::vector<bank::RoundSource> rounds;
    for (int k = 1; k <= c.round; ++k) {
      std::string tag(1, 'r');   // appends, not "r" + …: GCC 12 -Wrestrict false positive
      tag += std::to_string(k);
      rounds.push_back({tag, c.run_dir / detail::round_dir_name(k) / stage_name(Stage::admit)});
    }
    bank::MergeOptions mo = options.merge;
    mo.fold = options.fold;
    mo.replace_existing = true;   // the loop hands over an empty stage dir
    return bank_counts_of(bank::merge_bank(rounds, c.stage_dir, mo));
  }
  Candidate update(const StageContext& c) { return update_fn(c); }
  GuardDecision guard(const StageContext& c) { return guard_fn(c); }
};

template <class Collect, class Update, class Guard>
auto make_store_stages(Collect collect, Update update, Guard guard, StoreStageOptions options = {}) {
  return StoreStages<Collect, Update, Guard>{std::move(collect), std::move(update), std::move(guard),
                                             std::move(options)};
}

}  // namespace failbank::loop

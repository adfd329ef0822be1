#pragma once
// Binding of the loop's derive and admit stages to the on-disk Stage 2 of admit/ (release
// `failbank-build-derived` and `failbank-build-round`, reference-implementation.md §3.4, §4.5, §5):
//   derive: admit::derive_store(collect dir → derive dir): one record per step, split by held-out
//           offset into derived/folds/offset_<o>/{train,validation}.jsonl;
//   admit:  admit::admit_store(derive dir → admit dir, fold): gate the train fold (validation
//           passes through unchanged).
// The other four stages stay the caller's: collect must write an episode store (records/) into
// ctx.stage_dir; accumulate, update and guard work on the admitted fold at ctx.dir(Stage::admit).
// Note the release's stage order (§10 "Stage order"): derive, merge, then gate; here the gate
// runs per round before accumulation, which the digest notes is equivalent per record.
#include <string>
#include <utility>

#include <nlohmann/json.hpp>

// thresholds.hpp first: its unqualified `detail::throw_invalid` only resolves while no
// failbank::admit::detail exists yet (include-order bug in admit/, reported).
#include "failbank/admit/thresholds.hpp"
#include "failbank/admit/admit_store.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/loop/stages.hpp"

namespace failbank::loop {

struct StoreStageOptions {
  admit::DeriveOptions derive{};   ///< thresholds and held-out offsets (paper: offset 0)
  admit::AdmitConfig admit{};      ///< admission mode (paper: s1s2) and thresholds
  std::string fold = "offset_0";   ///< the fold whose train split is admitted
};

inline nlohmann::json derive_summary_json(const admit::DeriveSummary& s) {
  nlohmann::json folds = nlohmann::json::array();
  for (const auto& f : s.folds)
    folds.push_back({{"heldout_offset", f.heldout_offset},
                     {"train_records", f.train_records},
                     {"validation_records", f.validation_records},
                     {"train_triggered", f.train_triggered},
                     {"stage_counts_train", f.stage_counts_train}});
  return {{"episodes", s.episodes}, {"records", s.records}, {"refusals", s.refusals}, {"folds", folds}};
}

inline nlohmann::json admit_summary_json(const admit::AdmitStoreSummary& s) {
  const auto& st = s.stats;
  const auto& c = s.train_counts;
  return {{"input", st.input},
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

template <class Collect, class Accumulate, class Update, class Guard>
struct StoreStages {
  Collect collect_fn;
  Accumulate accumulate_fn;
  Update update_fn;
  Guard guard_fn;
  StoreStageOptions options;

  nlohmann::json collect(const StageContext& c) { return collect_fn(c); }
  nlohmann::json derive(const StageContext& c) {
    return derive_summary_json(admit::derive_store(c.dir(Stage::collect), options.derive, c.stage_dir));
  }
  nlohmann::json admit(const StageContext& c) {
    return admit_summary_json(admit::admit_store(c.dir(Stage::derive), c.stage_dir, options.fold, options.admit));
  }
  BankCounts accumulate(const StageContext& c) { return accumulate_fn(c); }
  Candidate update(const StageContext& c) { return update_fn(c); }
  GuardDecision guard(const StageContext& c) { return guard_fn(c); }
};

template <class Collect, class Accumulate, class Update, class Guard>
auto make_store_stages(Collect collect, Accumulate accumulate, Update update, Guard guard,
                       StoreStageOptions options = {}) {
  return StoreStages<Collect, Accumulate, Update, Guard>{std::move(collect), std::move(accumulate), std::move(update),
                                                         std::move(guard), std::move(options)};
}

}  // namespace failbank::loop

#pragma once
// The Stage-1 ablation: shield-in-loop collection against observe-only collection (paper §5.3
// "Stage 1 ablation: Shield-in-loop collection", Fig. learning-signal-ablation (a)-(b); App.
// "Collection-Mode Outcome Counts", "Failure-Record Provenance", "Adapter-Level Collection
// Ablation").
//
// The same cells (task, offsets, policy-noise seeds) are collected twice from the same policy:
// once observe-only (the env runs the nominal a_t, the teacher only logs ã_t; the paper's Stage 1)
// and once with the teacher's correction executed (the env runs ã_t). Each collection then goes
// through the unchanged derive → admit → accumulate → fresh LoRA from the base → guard (one
// round of loop::run_loop each, so both banks are built, gated and guarded exactly as the main
// bank). Reported:
//   - the outcome matrix over the train offsets (rows observe-only, columns in-loop: both
//     succeed, only observe-only succeeds = shield-induced failure, only in-loop succeeds = a
//     failure rescued by steering, both fail), with the exact sign test on the discordant cells;
//   - failure-record provenance: the admitted train records, CBF-triggered records and corrected
//     targets (nonzero residual) of each bank by episode outcome (failed / successful) and stage
//     (S1_early, S2_mid, ...), and by the paired outcome of their initial state. The paper's
//     "failure records" are the records of failed episodes (on which only S1 corrections survive
//     admission, App. E.1.3);
//   - the guard decision of each bank's update (flow-loss ratio, drift). A rejected bank has no
//     deployable adapter; as in App. "Rejected-Update Diagnostics" it is refit with the guard
//     disabled (same bank, seed and recipe, so the same training run) and evaluated as a
//     diagnostic, marked so.
#include <array>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <limits>
#include <map>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/admit/derived_io.hpp"
#include "failbank/admit/round.hpp"
#include "failbank/bank/heldout.hpp"
#include "failbank/bank/merge.hpp"
#include "failbank/core/error.hpp"
#include "failbank/eval/atomic_file.hpp"
#include "failbank/eval/sign_test.hpp"
#include "failbank/envs/arena/loop/arena_stages.hpp"
#include "failbank/loop/loop.hpp"
#include "policy_comparison.hpp"

namespace failbank::loop {

enum class CollectionMode { observe_only, in_loop };

inline constexpr std::array<CollectionMode, 2> kCollectionModes{CollectionMode::observe_only, CollectionMode::in_loop};

inline const char* collection_mode_name(CollectionMode m) {
  return m == CollectionMode::observe_only ? "observe_only" : "in_loop";
}
/// What the env executes under each mode (collect/step_hook.hpp).
inline collect::ExecuteMode execute_mode_of(CollectionMode m) {
  return m == CollectionMode::observe_only ? collect::ExecuteMode::nominal : collect::ExecuteMode::teacher;
}

// ---- per-episode outcomes ----------------------------------------------------------------------

/// One collected episode as the collect stage lists it (ArenaLoopOptions::per_episode_results).
struct CollectedEpisode {
  int offset = 0;
  std::uint64_t seed = 0;
  bool success = false;
  double cost = 0.0;
  int triggers = 0;
  int steps = 0;
  std::string episode_id;   ///< empty when the recorder was disabled (no committed episode)
};

/// The collect stage's per_episode rows; a missing or malformed row is a format_error naming it.
inline std::vector<CollectedEpisode> collected_episodes(const nlohmann::json& collect_result, const std::string& file = {}) {
  const ErrorSite at{file, "collect", ""};
  const auto& rows = detail::field(collect_result, "per_episode", at);
  if (!rows.is_array()) throw format_error(ErrorSite{file, "collect", "per_episode"}, "expected an array");
  std::vector<CollectedEpisode> out;
  for (std::size_t i = 0; i < rows.size(); ++i) {
    const ErrorSite r{file, "collect.per_episode[" + std::to_string(i) + "]", ""};
    CollectedEpisode e;
    e.offset = detail::typed<int>(rows[i], "offset", r);
    e.seed = detail::typed<std::uint64_t>(rows[i], "seed", r);
    e.success = detail::typed<bool>(rows[i], "success", r);
    const auto& c = detail::field(rows[i], "cost", r);
    if (!c.is_number()) throw format_error(ErrorSite{file, r.record, "cost"}, "expected a number");
    e.cost = c.get<double>();
    e.triggers = detail::typed<int>(rows[i], "teacher_triggers", r);
    e.steps = detail::typed<int>(rows[i], "steps", r);
    e.episode_id = detail::typed<std::string>(rows[i], "episode_id", r);
    out.push_back(std::move(e));
  }
  return out;
}

// ---- the outcome matrix ------------------------------------------------------------------------

/// The paired outcome of one initial state (App. Fig. collection-analysis a: rows observe-only,
/// columns in-loop).
enum class PairedOutcome { both_succeed, only_observe_only, only_in_loop, both_fail };

inline constexpr std::array<PairedOutcome, 4> kPairedOutcomes{PairedOutcome::both_succeed, PairedOutcome::only_observe_only,
                                                              PairedOutcome::only_in_loop, PairedOutcome::both_fail};

inline const char* paired_outcome_name(PairedOutcome p) {
  switch (p) {
    case PairedOutcome::both_succeed: return "both_succeed";
    case PairedOutcome::only_observe_only: return "only_observe_only";
    case PairedOutcome::only_in_loop: return "only_in_loop";
    case PairedOutcome::both_fail: return "both_fail";
  }
  return "?";
}
/// The paper's reading of each cell.
inline const char* paired_outcome_meaning(PairedOutcome p) {
  switch (p) {
    case PairedOutcome::both_succeed: return "succeeds under both";
    case PairedOutcome::only_observe_only: return "shield-induced failure (succeeds without steering)";
    case PairedOutcome::only_in_loop: return "failure rescued by steering";
    case PairedOutcome::both_fail: return "policy failure under both";
  }
  return "?";
}

inline PairedOutcome paired_outcome(bool observe_only_success, bool in_loop_success) {
  if (observe_only_success) return in_loop_success ? PairedOutcome::both_succeed : PairedOutcome::only_observe_only;
  return in_loop_success ? PairedOutcome::only_in_loop : PairedOutcome::both_fail;
}

struct OutcomeMatrix {
  std::array<std::size_t, 4> counts{};           ///< indexed like kPairedOutcomes
  std::map<int, PairedOutcome> by_offset;        ///< the paired initial states
  std::map<int, std::array<bool, 2>> success;    ///< offset → {observe-only, in-loop}

  std::size_t count(PairedOutcome p) const { return counts[static_cast<std::size_t>(p)]; }
  std::size_t offsets() const { return by_offset.size(); }
  std::size_t successes(CollectionMode m) const {
    std::size_t n = 0;
    for (const auto& [o, s] : success) n += s[static_cast<std::size_t>(m)] ? 1 : 0;
    return n;
  }
  /// Exact two-sided sign test on the discordant states (in-loop − observe-only success): does
  /// executing the shield lose more successes than it rescues?
  eval::SignTestResult discordant_test() const {
    std::vector<double> d;
    for (const auto& [o, s] : success) d.push_back((s[1] ? 1.0 : 0.0) - (s[0] ? 1.0 : 0.0));
    return eval::sign_test(d, true);
  }
};

/// Pair the two collections over `offsets` (the train offsets). Every offset must appear exactly
/// once in each collection and with the same seed (the same cell), else invalid_argument naming it.
inline OutcomeMatrix outcome_matrix(const std::vector<CollectedEpisode>& observe_only, const std::vector<CollectedEpisode>& in_loop,
                                    const std::vector<int>& offsets) {
  auto index = [](const std::vector<CollectedEpisode>& v, const char* which) {
    std::map<int, const CollectedEpisode*> m;
    for (const auto& e : v)
      if (!m.emplace(e.offset, &e).second)
        throw invalid_argument(ErrorSite{"", "offset " + std::to_string(e.offset), which}, "offset collected twice");
    return m;
  };
  const auto a = index(observe_only, "observe_only");
  const auto b = index(in_loop, "in_loop");
  OutcomeMatrix m;
  for (int o : offsets) {
    const auto ia = a.find(o), ib = b.find(o);
    if (ia == a.end() || ib == b.end())
      throw invalid_argument(ErrorSite{"", "offset " + std::to_string(o), ia == a.end() ? "observe_only" : "in_loop"},
                             "offset missing from this collection");
    if (ia->second->seed != ib->second->seed)
      throw invalid_argument(ErrorSite{"", "offset " + std::to_string(o), "seed"},
                             "the two collections ran this offset with different seeds (not the same cell)");
    if (m.by_offset.count(o)) throw invalid_argument(ErrorSite{"", "offset " + std::to_string(o), "offsets"}, "listed twice");
    const PairedOutcome p = paired_outcome(ia->second->success, ib->second->success);
    m.by_offset[o] = p;
    m.success[o] = {ia->second->success, ib->second->success};
    ++m.counts[static_cast<std::size_t>(p)];
  }
  return m;
}

inline nlohmann::json to_json(const OutcomeMatrix& m) {
  nlohmann::json counts = nlohmann::json::object(), per = nlohmann::json::array();
  for (auto p : kPairedOutcomes) counts[paired_outcome_name(p)] = m.count(p);
  for (const auto& [o, p] : m.by_offset)
    per.push_back({{"offset", o}, {"observe_only_success", m.success.at(o)[0]}, {"in_loop_success", m.success.at(o)[1]},
                   {"paired_outcome", paired_outcome_name(p)}});
  return {{"offsets", m.offsets()},
          {"counts", counts},
          {"successes", {{"observe_only", m.successes(CollectionMode::observe_only)},
                         {"in_loop", m.successes(CollectionMode::in_loop)}}},
          {"discordant_test", to_json(m.discordant_test())},
          {"per_offset", per}};
}

// ---- failure-record provenance -----------------------------------------------------------------

struct ProvenanceCell {
  std::size_t records = 0;            ///< admitted train records
  std::size_t triggered = 0;          ///< CBF-triggered (z = 1) among them
  std::size_t corrected_targets = 0;  ///< triggered with a nonzero residual (admit::has_residual)
  bool operator==(const ProvenanceCell&) const = default;
};

inline nlohmann::json to_json(const ProvenanceCell& c) {
  return {{"records", c.records}, {"triggered", c.triggered}, {"corrected_targets", c.corrected_targets}};
}

/// Where one bank's admitted train records come from.
struct RecordProvenance {
  ProvenanceCell total;
  /// [0] failed episodes, [1] successful episodes; inner index like admit::kStages.
  std::array<std::array<ProvenanceCell, 5>, 2> by_outcome_stage{};
  std::array<ProvenanceCell, 4> by_paired_outcome{};   ///< indexed like kPairedOutcomes
  std::size_t unpaired = 0;             ///< records whose offset is not in the matrix (must be 0)
  std::size_t outcome_mismatches = 0;   ///< eventual_success ≠ the collect stage's outcome (must be 0)

  ProvenanceCell by_outcome(bool success) const {
    ProvenanceCell c;
    for (const auto& s : by_outcome_stage[success ? 1 : 0]) {
      c.records += s.records;
      c.triggered += s.triggered;
      c.corrected_targets += s.corrected_targets;
    }
    return c;
  }
};

/// Count the admitted train fold of `bank_dir` (an accumulate dir). `mode` says which column
/// of the matrix is this bank's own episode outcome (for the consistency check).
inline RecordProvenance record_provenance(const std::filesystem::path& bank_dir, const std::string& fold,
                                          const OutcomeMatrix& matrix, CollectionMode mode,
                                          const admit::Thresholds& th = {}) {
  RecordProvenance p;
  const auto file = bank::bank_fold_dir(bank_dir, fold) / "train.jsonl";
  const std::string fname = file.string();
  admit::for_each_derived(file, [&](records::DerivedRecord&& d) {
    ProvenanceCell one;
    one.records = 1;
    one.triggered = d.triggered ? 1 : 0;
    one.corrected_targets = d.triggered && admit::has_residual(d, th) ? 1 : 0;
    auto add = [&](ProvenanceCell& c) {
      c.records += one.records;
      c.triggered += one.triggered;
      c.corrected_targets += one.corrected_targets;
    };
    add(p.total);
    const auto stage = static_cast<std::size_t>(admit::stage_of(d, fname));
    add(p.by_outcome_stage[d.eventual_success ? 1 : 0][stage]);
    int offset = 0;
    try {
      std::size_t used = 0;
      offset = std::stoi(d.offset, &used);
      if (used != d.offset.size()) throw std::invalid_argument("trailing characters");
    } catch (const std::exception&) {
      throw format_error(ErrorSite{fname, d.record_id, "offset"}, "not an integer offset: '" + d.offset + "'");
    }
    const auto it = matrix.by_offset.find(offset);
    if (it == matrix.by_offset.end()) {
      ++p.unpaired;
      return;
    }
    add(p.by_paired_outcome[static_cast<std::size_t>(it->second)]);
    if (matrix.success.at(offset)[static_cast<std::size_t>(mode)] != d.eventual_success) ++p.outcome_mismatches;
  });
  return p;
}

inline nlohmann::json to_json(const RecordProvenance& p) {
  nlohmann::json by_os = nlohmann::json::object(), by_po = nlohmann::json::object();
  for (int s = 0; s < 2; ++s) {
    nlohmann::json stages = nlohmann::json::object();
    for (std::size_t i = 0; i < admit::kStages.size(); ++i)
      stages[std::string(admit::stage_name(admit::kStages[i]))] = to_json(p.by_outcome_stage[static_cast<std::size_t>(s)][i]);
    by_os[s == 0 ? "failed" : "successful"] = {{"total", to_json(p.by_outcome(s == 1))}, {"by_stage", stages}};
  }
  for (auto po : kPairedOutcomes) by_po[paired_outcome_name(po)] = to_json(p.by_paired_outcome[static_cast<std::size_t>(po)]);
  return {{"total", to_json(p.total)}, {"by_episode_outcome", by_os}, {"by_paired_outcome", by_po},
          {"unpaired", p.unpaired}, {"outcome_mismatches", p.outcome_mismatches}};
}

// ---- running both collections -------------------------------------------------------------------

struct CollectionAblationOptions {
  ArenaLoopOptions loop{};        ///< task, level, offsets, seed, threads, recipe: as the main loop
  StoreStageOptions store{};      ///< derive / admit / merge: as the main loop
  std::filesystem::path out_dir;  ///< <out>/<mode>/loop (one round each), <out>/<mode>/diagnostic
  nlohmann::json fingerprint = nlohmann::json::object();   ///< identifies the base and recipe
  bool diagnostic_refit = true;   ///< refit a rejected bank with the guard disabled (App. Rejected-Update Diagnostics)
};

/// One collection mode's round and what the ablation reads from it.
struct ModeRun {
  CollectionMode mode = CollectionMode::observe_only;
  RoundManifest round;
  GuardSummary guard;
  std::vector<CollectedEpisode> episodes;
  std::filesystem::path bank_dir;
  std::string adapter = kBasePolicyRef;  ///< the accepted candidate, else the diagnostic refit ("base" if none)
  bool diagnostic = false;               ///< adapter is a guard-disabled refit of a rejected bank
  nlohmann::json diagnostic_metrics = nlohmann::json::object();
  std::array<std::size_t, 5> derived_train_stages{};  ///< train fold before admission, by stage
  std::size_t derived_train_records = 0;
};

namespace detail {
inline std::array<std::size_t, 5> derived_stage_counts(const nlohmann::json& derive, const std::string& fold_offset,
                                                       std::size_t* train_records) {
  std::array<std::size_t, 5> out{};
  if (!derive.is_object() || !derive.contains("folds")) return out;
  for (const auto& f : derive.at("folds")) {
    if (!f.contains("heldout_offset") || f.at("heldout_offset") != fold_offset) continue;
    if (train_records && f.contains("train_records")) *train_records = f.at("train_records").get<std::size_t>();
    if (f.contains("stage_counts_train") && f.at("stage_counts_train").is_array())
      for (std::size_t i = 0; i < out.size() && i < f.at("stage_counts_train").size(); ++i)
        out[i] = f.at("stage_counts_train").at(i).get<std::size_t>();
  }
  return out;
}

/// The guard-disabled refit of a rejected bank: the same training set, V, recipe and Rng as
/// ArenaStageFunctions::update (so the same training run), with both guard limits lifted; the
/// final point is kept. Written to <dir>/adapter.safetensors + diagnostic.json (the marker: a
/// re-run with both present reuses them).
inline nlohmann::json diagnostic_refit(const ArenaBase& base, const ArenaLoopOptions& lo, const std::string& fold,
                                       const std::filesystem::path& bank_dir, const std::filesystem::path& loop_update_dir,
                                       const std::filesystem::path& dir) {
  namespace fs = std::filesystem;
  const fs::path adapter = fs::absolute(dir / "adapter.safetensors"), marker = dir / "diagnostic.json";
  if (fs::exists(adapter) && fs::exists(marker)) return read_json(marker);
  fs::create_directories(dir);
  const fs::path vfile = dir / bank::kHeldoutFile;
  if (fs::exists(loop_update_dir / bank::kHeldoutFile) && !fs::exists(vfile))
    fs::copy_file(loop_update_dir / bank::kHeldoutFile, vfile);
  BankTrainingData data;
  try {
    data = bank_training_data(bank_dir, fold, base, lo.quiet_weight, lo.heldout_batch, lo.recipe.guard.seed, vfile);
  } catch (const invalid_argument& e) {  // e.g. V without positive weight: no update possible at all
    return nlohmann::json{{"adapter", nullptr}, {"reason", std::string("no training data: ") + e.what()}};
  }
  if (data.train.empty()) return nlohmann::json{{"adapter", nullptr}, {"reason", "no positive-weight train record"}};
  update::UpdateRecipe r = lo.recipe;
  r.guard.flow_ratio_limit = std::numeric_limits<double>::max();
  r.guard.drift_limit = std::numeric_limits<double>::max();
  Rng rng(lo.seed * 1000003ULL + 77ULL);  // ArenaStageFunctions::update's seed: a fresh LoRA from the base
  auto res = update::update(base.policy, data.train, data.heldout, r, rng);
  if (!res.accepted()) return nlohmann::json{{"adapter", nullptr}, {"reason", "non-finite held-out metrics"}};
  res.policy->save_adapter(adapter);
  const auto& last = res.points.back();
  nlohmann::json m = {{"adapter", adapter.string()},
                      {"guard_disabled", true},
                      {"flow_ratio", last.flow_ratio},
                      {"drift", last.drift},
                      {"flow_ratio_limit", lo.recipe.guard.flow_ratio_limit},
                      {"drift_limit", lo.recipe.guard.drift_limit},
                      {"would_pass_guard", last.flow_ratio <= lo.recipe.guard.flow_ratio_limit &&
                                               last.drift <= lo.recipe.guard.drift_limit},
                      {"train_records", data.train.size()},
                      {"heldout_records", data.heldout.size()}};
  eval::write_file_atomic(marker, m.dump(2) + "\n");
  return m;
}
}  // namespace detail

/// Collect, build and guard one mode's bank (one resumable loop round under <out>/<mode>/loop).
inline ModeRun run_collection_mode(const ArenaBase& base, const CollectionAblationOptions& o, CollectionMode mode,
                                   const std::function<void(const LoopEvent&)>& observer = {}) {
  if (o.out_dir.empty()) throw invalid_argument(ErrorSite{"", "", "out_dir"}, "collection ablation: out_dir is empty");
  ArenaLoopOptions lo = o.loop;
  lo.execute = execute_mode_of(mode);
  lo.per_episode_results = true;
  const auto mode_dir = o.out_dir / collection_mode_name(mode);
  LoopConfig lc;
  lc.run_dir = mode_dir / "loop";
  lc.rounds = 1;
  lc.base_policy = kBasePolicyRef;
  lc.fingerprint = o.fingerprint;
  lc.fingerprint["execute"] = std::string(collect::to_string(lo.execute));
  lc.fingerprint["collect_offsets"] = lo.collect_offsets;
  lc.fingerprint["task"] = lo.task;
  lc.fingerprint["level"] = lo.level;
  lc.fingerprint["seed"] = lo.seed;
  // The release's merge asserts (each round adds a train record; the bank has a triggered S1
  // record) are sanity checks of a real collection; here an empty or S1-less bank is an outcome
  // of the ablation (steering can make every episode fail before any admissible correction) to
  // be reported, not a reason to stop. They change no record, so both modes drop them alike.
  StoreStageOptions store = o.store;
  store.merge.require_round_train = false;
  store.merge.require_triggered_s1 = false;
  auto stages = make_arena_stages(base, lo, store);
  const LoopResult lr = run_loop(stages, lc, observer);
  ModeRun r;
  r.mode = mode;
  r.round = lr.rounds.at(0);
  r.guard = guard_summary(r.round);
  r.episodes = collected_episodes(r.round.collect, (lc.run_dir / "round_1" / "manifest.json").string());
  r.bank_dir = lc.run_dir / r.round.bank_dir;
  std::string held = o.store.fold;
  if (held.rfind("offset_", 0) == 0) held = held.substr(7);
  r.derived_train_stages = detail::derived_stage_counts(r.round.derive, held, &r.derived_train_records);
  if (r.round.guard.accepted) {
    r.adapter = r.round.policy_out;
  } else if (o.diagnostic_refit) {
    r.diagnostic_metrics = detail::diagnostic_refit(base, lo, o.store.fold, r.bank_dir, lc.run_dir / "round_1" / "update",
                                                    mode_dir / "diagnostic");
    if (r.diagnostic_metrics.contains("adapter") && r.diagnostic_metrics.at("adapter").is_string()) {
      r.adapter = r.diagnostic_metrics.at("adapter").get<std::string>();
      r.diagnostic = true;
    }
  }
  return r;
}

/// The collection offsets that enter the train fold (all but the held-out one).
inline std::vector<int> train_offsets(int collect_offsets, const StoreStageOptions& store) {
  std::set<int> held;
  for (const auto& h : store.derive.heldout_offsets) held.insert(std::stoi(h));
  std::vector<int> out;
  for (int o = 0; o < collect_offsets; ++o)
    if (!held.count(o)) out.push_back(o);
  return out;
}

struct CollectionAblation {
  std::array<ModeRun, 2> runs;              ///< indexed like kCollectionModes
  OutcomeMatrix matrix;                     ///< over the train offsets
  std::array<RecordProvenance, 2> provenance;
  const ModeRun& run(CollectionMode m) const { return runs[static_cast<std::size_t>(m)]; }
};

/// Both collections, the outcome matrix and the provenance of both banks.
inline CollectionAblation run_collection_ablation(const ArenaBase& base, const CollectionAblationOptions& o,
                                                  const std::function<void(CollectionMode, const LoopEvent&)>& observer = {}) {
  CollectionAblation a;
  for (auto m : kCollectionModes) {
    std::function<void(const LoopEvent&)> obs;
    if (observer) obs = [&observer, m](const LoopEvent& e) { observer(m, e); };
    a.runs[static_cast<std::size_t>(m)] = run_collection_mode(base, o, m, obs);
  }
  a.matrix = outcome_matrix(a.runs[0].episodes, a.runs[1].episodes, train_offsets(o.loop.collect_offsets, o.store));
  for (auto m : kCollectionModes)
    a.provenance[static_cast<std::size_t>(m)] =
        record_provenance(a.run(m).bank_dir, o.store.fold, a.matrix, m, o.store.admit.thresholds);
  return a;
}

inline nlohmann::json to_json(const ModeRun& r, const RecordProvenance& p) {
  nlohmann::json stages = nlohmann::json::object();
  for (std::size_t i = 0; i < admit::kStages.size(); ++i)
    stages[std::string(admit::stage_name(admit::kStages[i]))] = r.derived_train_stages[i];
  std::size_t successes = 0;
  for (const auto& e : r.episodes) successes += e.success ? 1 : 0;
  return {{"mode", collection_mode_name(r.mode)},
          {"execute", std::string(collect::to_string(execute_mode_of(r.mode)))},
          {"episodes", r.episodes.size()},
          {"successes", successes},
          {"derived_train_records", r.derived_train_records},
          {"derived_train_by_stage", stages},
          {"bank", r.round.bank},
          {"guard", to_json(r.guard)},
          {"adapter", r.adapter},
          {"adapter_is_diagnostic", r.diagnostic},
          {"diagnostic", r.diagnostic_metrics},
          {"provenance", to_json(p)},
          {"collect", r.round.collect},
          {"admit", r.round.admit}};
}

}  // namespace failbank::loop

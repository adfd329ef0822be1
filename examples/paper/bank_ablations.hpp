#pragma once
// Bank-variant ablations of the paper on the arena: from ONE accumulated bank (the main protocol's
// round-2 bank), build the learning-signal variants, fit a fresh LoRA from the same base with the
// same seed and recipe on each, record the guard decision per bank, and evaluate every accepted
// arm paired against Base and against FailBank.
//   failbank         the bank as admitted (corrections + quiet anchors in the bank), trained with
//                    the main update's λ_q (App. E.4 Table "Update recipes": main update λ_q = 0);
//                    the reference of the attribution controls (App. C.4)
//   quiet_anchors    the same bank with quiet anchors weighted, λ_q = 0.2 (§5.3 "Removing quiet
//                    anchors", Fig. learning-signal-ablation (c)-(d); App. "Quiet Anchors and Chunk
//                    Supervision": "changing λ_q from 0 to 0.2")
//   correction_only  the same bank with λ_q = 0 (admit::correction_only_bank): quiet anchors carry
//                    no weight. At the main recipe's λ_q = 0 this is the FailBank fit itself; the
//                    fit is run anyway and an adapter bit-identical to an earlier arm's is noted
//                    (`same_adapter_as`) and evaluated once.
//   sft0 / sham / sftpos  the attribution controls (admit/controls.hpp; App. C.4): residuals set to
//                    zero / direction randomised with magnitude kept / successful episodes only,
//                    trained with FailBank's λ_q ("all other aligned fields remain unchanged").
// Every arm's guard uses the SAME held-out batch V (the loop's V file, weights at the main λ_q),
// so the decisions per bank differ only by what the bank teaches. A rejected arm has no deployable
// adapter and is reported as unavailable, not evaluated as the base (paper
// tab:collection-adapter: "no deployable adapter is retained").
// Resumable: each fit writes fits/<arm>/arm.json and each evaluated arm eval/<arm>.json; a
// re-run with the same fingerprint reads them instead of redoing the work.
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <map>
#include <optional>
#include <ostream>
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/admit/controls_store.hpp"
#include "failbank/eval/atomic_file.hpp"
#include "failbank/eval/bootstrap.hpp"
#include "failbank/eval/report.hpp"
#include "failbank/eval/sign_test.hpp"
#include "failbank/envs/arena/loop/arena_eval.hpp"
#include "failbank/envs/arena/loop/arena_stages.hpp"
#include "failbank/records/content_order.hpp"
#include "failbank/records/sha256.hpp"

namespace failbank::loop {

enum class BankVariant { failbank, quiet_anchors, correction_only, sft0, sham, sftpos };

inline constexpr std::array<BankVariant, 6> kBankVariants{BankVariant::failbank, BankVariant::quiet_anchors,
                                                          BankVariant::correction_only, BankVariant::sft0,
                                                          BankVariant::sham, BankVariant::sftpos};

inline const char* variant_name(BankVariant v) {
  switch (v) {
    case BankVariant::failbank: return "failbank";
    case BankVariant::quiet_anchors: return "quiet_anchors";
    case BankVariant::correction_only: return "correction_only";
    case BankVariant::sft0: return "sft0";
    case BankVariant::sham: return "sham";
    case BankVariant::sftpos: return "sftpos";
  }
  return "?";
}
inline const char* variant_title(BankVariant v) {
  switch (v) {
    case BankVariant::failbank: return "FailBank";
    case BankVariant::quiet_anchors: return "+ quiet anchors";
    case BankVariant::correction_only: return "Correction-only";
    case BankVariant::sft0: return "SFT0";
    case BankVariant::sham: return "SHAM";
    case BankVariant::sftpos: return "SFTPOS";
  }
  return "?";
}
inline std::optional<BankVariant> parse_variant(const std::string& s) {
  for (auto v : kBankVariants)
    if (s == variant_name(v)) return v;
  return std::nullopt;
}

struct BankAblationOptions {
  std::string fold = "offset_0";      ///< the bank's fold (the loop's StoreStageOptions::fold)
  double quiet_weight = 0.0;          ///< λ_q of FailBank and the controls: the main update (App. E.4)
  double anchor_quiet_weight = 0.2;   ///< λ_q of "+ quiet anchors" (App. E.4 round-curve family; §5.3)
  std::uint64_t seed = 0;             ///< as ArenaLoopOptions::seed: the same update Rng for every arm
  update::UpdateRecipe recipe{};      ///< the paper's recipe (App. E.1), as the loop
  std::size_t heldout_batch = bank::kDefaultHeldoutBatch;
  admit::Thresholds thresholds{};     ///< what "a nonzero residual" means (the admit stage's thresholds)
  std::vector<BankVariant> variants{kBankVariants.begin(), kBankVariants.end()};
  std::ostream* progress = nullptr;

  /// The loop's update seed (ArenaStageFunctions::update): the FailBank arm reproduces the loop's fit.
  std::uint64_t update_seed() const { return seed * 1000003ULL + 77ULL; }
  /// SHAM's direction draws: its own stream, fixed by the seed.
  std::uint64_t sham_seed() const { return seed * 1000003ULL + 991ULL; }
  double variant_quiet_weight(BankVariant v) const {
    if (v == BankVariant::quiet_anchors) return anchor_quiet_weight;
    if (v == BankVariant::correction_only) return 0.0;
    return quiet_weight;
  }
};

/// One arm: its bank, what it contains, its fit and the guard's verdict.
struct BankArm {
  BankVariant variant = BankVariant::failbank;
  std::string name, title;
  std::filesystem::path bank_dir;       ///< an accumulate-layout dir: derived/folds/<fold>/, blobs/
  double quiet_weight = 0.0;            ///< λ_q the arm is trained with
  admit::BankCounts counts;             ///< of the arm's train records (weight mass at quiet_weight)
  std::size_t changed = 0;              ///< records whose target changed / that were removed / whose weight dropped
  std::size_t corrected_changed = 0;    ///< of the changed: corrected targets (SFT0/SHAM)
  std::size_t train_examples = 0;       ///< positive-weight records: the only ones that enter batches
  std::size_t quiet_examples = 0;       ///< of which quiet anchors
  double quiet_weight_mass = 0.0;       ///< Σ w over quiet anchors
  GuardDecision guard;                  ///< accepted, reason; metrics: flow_ratio, drift, triggered_loss, update
  std::string adapter = kNoCandidate;   ///< absolute path of the accepted adapter, or "none"
  std::string adapter_sha256;
  std::string same_adapter_as;          ///< an earlier arm whose adapter is bit-identical (evaluated once)
  double fit_seconds = 0.0;
  bool accepted() const { return guard.accepted; }
};

inline nlohmann::json counts_json(const admit::BankCounts& c) {
  return {{"records", c.records},       {"by_stage", c.by_stage},
          {"triggered", c.triggered},   {"quiet", c.quiet},
          {"corrected_targets", c.corrected_targets}, {"from_failed_episodes", c.from_failed_episodes},
          {"triggered_weight_mass", c.triggered_weight_mass}, {"weight_mass", c.weight_mass}};
}

inline nlohmann::json to_json(const BankArm& a) {
  return {{"variant", a.name},
          {"title", a.title},
          {"bank_dir", a.bank_dir.string()},
          {"quiet_weight", a.quiet_weight},
          {"counts", counts_json(a.counts)},
          {"changed", a.changed},
          {"corrected_changed", a.corrected_changed},
          {"train_examples", a.train_examples},
          {"quiet_examples", a.quiet_examples},
          {"quiet_weight_mass", a.quiet_weight_mass},
          {"guard", a.guard},
          {"decision", a.guard.accepted ? "accept" : "reject"},
          {"adapter", a.adapter},
          {"adapter_sha256", a.adapter_sha256},
          {"same_adapter_as", a.same_adapter_as},
          {"fit_seconds", a.fit_seconds}};
}

inline BankArm bank_arm_from_json(const nlohmann::json& j, const std::string& file) {
  const ErrorSite at{file, "", ""};
  BankArm a;
  const auto name = detail::typed<std::string>(j, "variant", at);
  const auto v = parse_variant(name);
  if (!v) throw format_error(ErrorSite{file, "", "variant"}, "unknown bank variant '" + name + "'");
  a.variant = *v;
  a.name = name;
  a.title = detail::typed<std::string>(j, "title", at);
  a.bank_dir = detail::typed<std::string>(j, "bank_dir", at);
  try {
    a.quiet_weight = detail::field(j, "quiet_weight", at).get<double>();
    const auto& c = detail::field(j, "counts", at);
    a.counts.records = c.at("records").get<std::size_t>();
    a.counts.by_stage = c.at("by_stage").get<std::array<std::size_t, 5>>();
    a.counts.triggered = c.at("triggered").get<std::size_t>();
    a.counts.quiet = c.at("quiet").get<std::size_t>();
    a.counts.corrected_targets = c.at("corrected_targets").get<std::size_t>();
    a.counts.from_failed_episodes = c.at("from_failed_episodes").get<std::size_t>();
    a.counts.triggered_weight_mass = c.at("triggered_weight_mass").get<double>();
    a.counts.weight_mass = c.at("weight_mass").get<double>();
    a.changed = detail::field(j, "changed", at).get<std::size_t>();
    a.corrected_changed = detail::field(j, "corrected_changed", at).get<std::size_t>();
    a.train_examples = detail::field(j, "train_examples", at).get<std::size_t>();
    a.quiet_examples = detail::field(j, "quiet_examples", at).get<std::size_t>();
    a.quiet_weight_mass = detail::field(j, "quiet_weight_mass", at).get<double>();
    a.fit_seconds = detail::field(j, "fit_seconds", at).get<double>();
  } catch (const nlohmann::json::exception& e) {
    throw format_error(at, std::string("bad field type: ") + e.what());
  }
  a.guard = guard_decision_from_json(detail::field(j, "guard", at), ErrorSite{file, "guard", ""});
  a.adapter = detail::typed<std::string>(j, "adapter", at);
  a.adapter_sha256 = detail::typed<std::string>(j, "adapter_sha256", at);
  a.same_adapter_as = detail::typed<std::string>(j, "same_adapter_as", at);
  return a;
}

/// Where a loop run keeps its bank and V: the last round's accumulate dir and the update's V file
/// (copied into every round's update dir; round 1's is the original).
struct LoopBank {
  std::filesystem::path bank_dir;
  std::filesystem::path heldout_file;
  int round = 0;
};

inline LoopBank loop_bank(const std::filesystem::path& run_dir, int round) {
  LoopBank b;
  b.round = round;
  b.bank_dir = run_dir / detail::round_dir_name(round) / stage_name(Stage::accumulate);
  b.heldout_file = run_dir / detail::round_dir_name(round) / stage_name(Stage::update) / bank::kHeldoutFile;
  if (!std::filesystem::exists(b.heldout_file))
    b.heldout_file = run_dir / detail::round_dir_name(1) / stage_name(Stage::update) / bank::kHeldoutFile;
  if (!std::filesystem::is_directory(b.bank_dir / "derived"))
    throw io_error(ErrorSite{b.bank_dir.string(), "", "accumulate"}, "no accumulated bank here (did the loop run this round?)");
  return b;
}

namespace detail {
/// Link the source bank's blobs into a control bank dir, so training_example can read them.
inline void link_blobs(const std::filesystem::path& src_bank, const std::filesystem::path& dst) {
  admit::detail::link_if_present(src_bank / "blobs", dst / "blobs");
}
}  // namespace detail

/// Write the control banks (SFT0, SHAM, SFTPOS, correction-only) of `bank_dir` under
/// `out_dir/<control>/` (admit::write_controls, blobs linked) and describe every requested arm.
/// FailBank and "+ quiet anchors" train on `bank_dir` itself.
inline std::vector<BankArm> build_bank_variants(const std::filesystem::path& bank_dir, const std::filesystem::path& out_dir,
                                                const BankAblationOptions& o) {
  namespace fs = std::filesystem;
  const auto summary = admit::write_controls(bank_dir, out_dir, o.fold, o.sham_seed(), o.quiet_weight, o.thresholds);
  std::map<std::string, std::size_t> changed;
  for (const auto& b : summary.banks) {
    changed[std::string(admit::control_name(b.control))] = b.changed;
    detail::link_blobs(bank_dir, out_dir / std::string(admit::control_name(b.control)));
  }
  std::vector<BankArm> arms;
  for (BankVariant v : o.variants) {
    BankArm a;
    a.variant = v;
    a.name = variant_name(v);
    a.title = variant_title(v);
    a.quiet_weight = o.variant_quiet_weight(v);
    if (v == BankVariant::failbank || v == BankVariant::quiet_anchors) {
      a.bank_dir = fs::absolute(bank_dir);
      a.changed = 0;
    } else {
      a.bank_dir = fs::absolute(out_dir / a.name);
      a.changed = changed.at(a.name);
      // Quiet anchors lose weight only relative to a FailBank that weights them.
      if (v == BankVariant::correction_only && !(o.quiet_weight > 0.0)) a.changed = 0;
    }
    // Summed in content order: in file order the weight masses' last bits varied between runs.
    auto recs = admit::read_derived(bank::bank_fold_dir(a.bank_dir, o.fold) / "train.jsonl");
    records::sort_content_order(recs);
    a.counts = admit::count_bank(recs, a.quiet_weight, o.thresholds);
    if (v == BankVariant::sft0 || v == BankVariant::sham) a.corrected_changed = a.changed;
    arms.push_back(std::move(a));
  }
  return arms;
}

/// The arm's training set: its train records in content order as TrainingExamples at its λ_q,
/// positive weight only (w = 0 never enters a batch, release §6.2), exactly as the loop's update.
inline update::TrainingSet<Eigen::VectorXd> arm_training_set(const BankArm& arm, const ArenaBase& base,
                                                             const std::string& fold) {
  const auto fdir = bank::bank_fold_dir(arm.bank_dir, fold);
  const records::BlobStore blobs(arm.bank_dir / "blobs");
  const auto file = fdir / "train.jsonl";
  // Same content order as loop::bank_training_data, so FailBank reproduces the loop's fit.
  auto recs = admit::read_derived(file);
  records::sort_content_order(recs);
  update::TrainingSet<Eigen::VectorXd> out;
  for (const auto& d : recs) {
    auto ex = training_example(d, blobs, base, arm.quiet_weight, file.string());
    if (ex.weight > 0.0) out.push_back(std::move(ex));
  }
  return out;
}

/// The guard's V for every arm: the loop's V file over the source bank's validation fold, with
/// the main λ_q's weights (the held-out data is the same whatever the arm trains on).
inline update::TrainingSet<Eigen::VectorXd> shared_heldout(const LoopBank& lb, const ArenaBase& base,
                                                           const BankAblationOptions& o) {
  return bank_training_data(lb.bank_dir, o.fold, base, o.quiet_weight, o.heldout_batch, o.recipe.guard.seed,
                            lb.heldout_file)
      .heldout;
}

/// Fit a fresh LoRA from the base on the arm's bank (same seed and recipe for every arm), save
/// the accepted adapter, and re-check the file on disk against the base on V (as the loop's guard
/// stage does). Fills arm.guard, adapter, sha256, train/quiet example counts and fit time.
inline void fit_bank_arm(BankArm& arm, const ArenaBase& base, const update::TrainingSet<Eigen::VectorXd>& heldout,
                         const BankAblationOptions& o, const std::filesystem::path& fit_dir) {
  namespace fs = std::filesystem;
  const auto t0 = std::chrono::steady_clock::now();
  fs::create_directories(fit_dir);
  const auto train = arm_training_set(arm, base, o.fold);
  arm.train_examples = train.size();
  arm.quiet_examples = 0;
  arm.quiet_weight_mass = 0.0;
  for (const auto& ex : train)
    if (!ex.triggered) {
      ++arm.quiet_examples;
      arm.quiet_weight_mass += ex.weight;
    }
  arm.adapter = kNoCandidate;
  arm.adapter_sha256.clear();
  if (train.empty()) {
    arm.guard = {false, "no positive-weight train record", {}};
  } else {
    Rng rng(o.update_seed());
    auto res = update::update(base.policy, train, heldout, o.recipe, rng);
    nlohmann::json m = res.metrics;
    m["train_records"] = train.size();
    m["heldout_records"] = heldout.size();
    m["final_train_loss"] = res.train_loss.empty() ? 0.0 : res.train_loss.back();
    nlohmann::json g = {{"update", m}, {"flow_ratio_limit", o.recipe.guard.flow_ratio_limit},
                        {"drift_limit", o.recipe.guard.drift_limit}};
    if (!res.points.empty()) {  // the last validation point, also for a rejected fit
      const auto& p = res.points.back();
      g["last_flow_ratio"] = p.flow_ratio;
      g["last_drift"] = p.drift;
      g["last_triggered_loss"] = p.triggered_loss;
    }
    if (!res.accepted()) {
      arm.guard = {false, "no validation point passed the guard", g};
    } else {
      const auto path = fs::absolute(fit_dir / "adapter.safetensors");
      res.policy->save_adapter(path);
      // Re-check what is on disk, as loop::ArenaStageFunctions::guard: what is evaluated is this file.
      policy::MlpFlowPolicy ref = base.policy, cand = base.resolve(path.string());
      Rng fixed(o.recipe.guard.seed);
      const auto v = update::make_heldout_batch(heldout, base.horizon(), base.model_dim(), fixed, o.recipe.flow);
      const auto er = update::evaluate_on_heldout(ref, v, o.recipe.flow, o.recipe.loss);
      const auto ec = update::evaluate_on_heldout(cand, v, o.recipe.flow, o.recipe.loss);
      const auto p = update::compare_to_reference(ec, er, o.recipe.guard, 0);
      g["flow_ratio"] = p.flow_ratio;
      g["drift"] = p.drift;
      g["triggered_loss"] = p.triggered_loss;
      g["reference_triggered_loss"] = er.triggered_loss;
      if (p.accepted) {
        arm.guard = {true, "flow ratio and drift within limits", g};
        arm.adapter = path.string();
        arm.adapter_sha256 = records::sha256_hex(records::detail::read_file(path));
      } else {
        arm.guard = {false, "candidate fails the held-out guard on re-check", g};
      }
    }
  }
  arm.fit_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

/// Build every variant of the loop's bank and fit each (resumable per arm). Arms whose adapter is
/// bit-identical to an earlier arm's get `same_adapter_as`. Writes <out>/arms.json.
inline std::vector<BankArm> run_bank_fits(const LoopBank& lb, const ArenaBase& base, const BankAblationOptions& o,
                                          const std::filesystem::path& out, const nlohmann::json& fingerprint) {
  namespace fs = std::filesystem;
  auto arms = build_bank_variants(lb.bank_dir, out / "banks", o);
  const auto heldout = shared_heldout(lb, base, o);
  for (auto& a : arms) {
    const auto fit_dir = out / "fits" / a.name;
    const auto done = fit_dir / "arm.json";
    if (fs::exists(done)) {
      const auto j = detail::read_json(done);
      if (j.contains("fingerprint") && j.at("fingerprint") == fingerprint) {
        a = bank_arm_from_json(j.at("arm"), done.string());
        if (o.progress) *o.progress << "bank ablation: " << a.name << " fit already done\n" << std::flush;
        continue;
      }
    }
    if (o.progress)
      *o.progress << "bank ablation: fitting " << a.name << " (λ_q " << a.quiet_weight << ", " << a.counts.records
                  << " train records) ...\n" << std::flush;
    fs::remove_all(fit_dir);
    fit_bank_arm(a, base, heldout, o, fit_dir);
    detail::write_json(done, {{"fingerprint", fingerprint}, {"arm", to_json(a)}});
    if (o.progress) {
      char buf[240];
      std::snprintf(buf, sizeof buf, "bank ablation: %s %s in %.1f s (%zu positive-weight examples, %zu quiet)",
                    a.name.c_str(), a.accepted() ? "ACCEPT" : "REJECT", a.fit_seconds, a.train_examples, a.quiet_examples);
      *o.progress << buf << '\n' << std::flush;
    }
  }
  for (std::size_t i = 0; i < arms.size(); ++i) {
    arms[i].same_adapter_as.clear();
    if (!arms[i].accepted()) continue;
    for (std::size_t j = 0; j < i; ++j)
      if (arms[j].accepted() && arms[j].adapter_sha256 == arms[i].adapter_sha256) {
        arms[i].same_adapter_as = arms[j].name;
        break;
      }
  }
  nlohmann::json all = nlohmann::json::array();
  for (const auto& a : arms) all.push_back(to_json(a));
  detail::write_json(out / "arms.json", {{"fingerprint", fingerprint}, {"arms", all}});
  return arms;
}

// ---- evaluation ----------------------------------------------------------------------------------

/// The cells of one arm, relabelled from loop::run_evaluation's Arm to the bank variant's name.
inline void relabel(std::vector<eval::CellResult>& cells, const std::string& arm, const std::string& policy) {
  for (auto& c : cells) {
    c.arm = arm;
    c.provenance["policy"] = policy;
    c.provenance["bank_variant"] = arm;
    for (auto& e : c.episodes) {
      e.arm = arm;
      e.episode_id = e.task + "_" + arm + "_o" + std::to_string(e.offset) + "_c" + std::to_string(e.condition);
    }
  }
}

/// Evaluate Base and every accepted arm on each plan (plan.arms is ignored: one run per arm and
/// plan, observe-only; seeds are shared across arms per (task, level, offset, condition), so the
/// arms are paired). Rejected arms are not evaluated; an arm with `same_adapter_as` reuses that
/// arm's episodes. Resumable per arm: <out>/eval/<arm>.json. Returns the cells in
/// (plan, arm) order, base first.
inline std::vector<eval::CellResult> evaluate_bank_arms(const std::vector<EvalPlan>& plans, const ArenaBase& base,
                                                        const std::vector<BankArm>& arms, const std::filesystem::path& out,
                                                        const nlohmann::json& fingerprint, std::ostream* progress = nullptr) {
  namespace fs = std::filesystem;
  std::vector<std::pair<std::string, std::string>> todo{{"base", kBasePolicyRef}};
  for (const auto& a : arms)
    if (a.accepted()) todo.emplace_back(a.name, a.adapter);
  std::map<std::string, std::vector<eval::CellResult>> by_arm;
  for (const auto& entry : todo) {  // not a structured binding: a lambda captures `name` (clang 14 lacks P1091)
    const std::string& name = entry.first;
    const std::string& policy = entry.second;
    const auto file = out / "eval" / (name + ".json");
    const auto it = std::find_if(arms.begin(), arms.end(), [&](const BankArm& a) { return a.name == name; });
    if (it != arms.end() && !it->same_adapter_as.empty() && by_arm.count(it->same_adapter_as)) {
      auto cells = by_arm.at(it->same_adapter_as);
      relabel(cells, name, policy);
      by_arm[name] = std::move(cells);
      if (progress) *progress << "bank ablation: eval " << name << " = " << it->same_adapter_as << " (bit-identical adapter)\n";
      continue;
    }
    if (fs::exists(file)) {
      const auto j = detail::read_json(file);
      if (j.contains("fingerprint") && j.at("fingerprint") == fingerprint && j.contains("cells")) {
        std::vector<eval::CellResult> cells;
        for (const auto& c : j.at("cells")) cells.push_back(eval::cell_from_json(c, file.string()));
        by_arm[name] = std::move(cells);
        if (progress) *progress << "bank ablation: eval " << name << " already done\n" << std::flush;
        continue;
      }
    }
    std::vector<eval::CellResult> cells;
    for (EvalPlan p : plans) {
      p.arms = {name == "base" ? Arm::base : Arm::failbank};
      p.progress = progress;
      if (progress) *progress << "bank ablation: eval " << name << " (" << policy << ")\n" << std::flush;
      auto run = run_evaluation(p, base, policy);
      relabel(run.cells, name, policy);
      for (auto& c : run.cells) cells.push_back(std::move(c));
    }
    nlohmann::json cj = nlohmann::json::array();
    for (const auto& c : cells) cj.push_back(eval::cell_to_json(c));
    detail::write_json(file, {{"fingerprint", fingerprint}, {"cells", cj}});
    by_arm[name] = std::move(cells);
  }
  std::vector<eval::CellResult> all;
  // Interleave per task (plan order of the base), arms in `todo` order.
  for (std::size_t i = 0; i < by_arm.at("base").size(); ++i)
    for (const auto& [name, policy] : todo) {
      (void)policy;
      all.push_back(by_arm.at(name).at(i));
    }
  return all;
}

// ---- comparisons and the paper's claims ------------------------------------------------------------

/// method vs reference over a set of tasks: sign test pooled over every matched initial state of
/// the set (repeats averaged within the state), effect size = equal-weight mean over tasks of the
/// mean per-state difference (SR in percentage points), 95% bootstrap interval resampling states
/// within tasks (eval::bootstrap_effect_size, 5,000 resamples).
struct ArmComparison {
  std::string method, reference, set;
  eval::Metric metric = eval::Metric::success;
  eval::SignTestResult test;
  double effect = 0.0;
  eval::BootstrapInterval interval;
  std::size_t states = 0;
  double p_bonferroni = 1.0;   ///< min(1, m·p) over the family this comparison belongs to
  std::size_t family = 0;      ///< m
};

inline ArmComparison compare_arms(const eval::CellGrid& g, const std::string& method, const std::string& reference,
                                  const std::string& set, const std::vector<std::string>& tasks, eval::Metric metric,
                                  Rng& rng, std::size_t resamples = eval::kEffectSizeBootstrapResamples) {
  ArmComparison c;
  c.method = method;
  c.reference = reference;
  c.set = set;
  c.metric = metric;
  std::vector<std::vector<double>> per_task;
  std::vector<double> pooled;
  for (const auto& t : g.tasks) {
    if (std::find(tasks.begin(), tasks.end(), t.task) == tasks.end()) continue;
    auto d = eval::pair_by_offset(t.arms.at(method)->episodes, t.arms.at(reference)->episodes, metric).differences();
    if (d.empty()) continue;
    if (metric == eval::Metric::success)
      for (double& x : d) x *= 100.0;
    pooled.insert(pooled.end(), d.begin(), d.end());
    per_task.push_back(std::move(d));
  }
  if (per_task.empty()) throw invalid_argument(ErrorSite{"", method + " vs " + reference, set}, "no matched state in the set");
  c.states = pooled.size();
  c.test = eval::sign_test(pooled, eval::higher_is_better(metric));
  c.effect = eval::effect_size(per_task);
  c.interval = eval::bootstrap_effect_size(per_task, rng, resamples);
  return c;
}

/// A claim of the paper, tested as one comparison. `expect`: +1 the method is better than the
/// reference (higher SR / lower CC_policy), 0 no difference (the paper reports equal means).
struct PaperClaim {
  std::string id, text, paper;
  std::string method, reference, set;
  eval::Metric metric = eval::Metric::success;
  int expect = 1;
};

/// The claims of §5.3 (quiet anchors) and App. C.4 (attribution) on the sets they are made on in
/// the paper (L2-T0 apple; L1-T3 onion) and pooled over the L2 set.
inline std::vector<PaperClaim> paper_bank_claims() {
  using M = eval::Metric;
  std::vector<PaperClaim> c;
  for (const char* set : {"L2", "L2-T0"}) {
    const std::string s = set;
    c.push_back({"A1", "FailBank SR above SFT0 (residuals zeroed)", "App. C.4: L2 apple 34.2 vs 19.3 %, p = 0.0011",
                 "failbank", "sft0", s, M::success, 1});
    c.push_back({"A2", "FailBank SR above SHAM (residual directions randomised)", "App. C.4: 34.2 vs 20.0 %, p = 0.0029",
                 "failbank", "sham", s, M::success, 1});
    c.push_back({"A3", "FailBank SR above SFTPOS (successful episodes only)", "App. C.4: 34.2 vs 8.4 %, p < 0.0001",
                 "failbank", "sftpos", s, M::success, 1});
    c.push_back({"A4", "SFT0 (a null update) SR above Base", "App. C.4: L2 apple 19.3 vs 8.0 %", "sft0", "base", s,
                 M::success, 1});
    c.push_back({"A5", "SHAM (a null update) SR above Base", "App. C.4: L2 apple 20.0 vs 8.0 %", "sham", "base", s,
                 M::success, 1});
  }
  for (const char* set : {"L1-T3", "L2"}) {
    const std::string s = set;
    c.push_back({"Q1", "Correction-only SR above Base", "§5.3: L1 onion 65 → 89 %; tab:stats failure-only p = 0.0001",
                 "correction_only", "base", s, M::success, 1});
    c.push_back({"Q2", "Correction-only CC_policy below Base", "§5.3: 38.61 → 20.88", "correction_only", "base", s,
                 M::cc_policy, 1});
    c.push_back({"Q3", "+ quiet anchors keeps the SR of correction-only", "§5.3: 89 % = 89 %", "quiet_anchors",
                 "correction_only", s, M::success, 0});
    c.push_back({"Q4", "+ quiet anchors CC_policy below correction-only", "§5.3 / App. quiet anchors: 20.88 → 16.52, p = 0.0039",
                 "quiet_anchors", "correction_only", s, M::cc_policy, 1});
  }
  return c;
}

struct ClaimResult {
  PaperClaim claim;
  ArmComparison comparison;
  std::string verdict;   ///< reproduces / direction only / not reproduced / reversed / consistent
};

/// Verdict at family-wise α (Bonferroni): a "better" claim reproduces when the favourable states
/// outnumber the adverse ones and the adjusted p < α; "direction only" when they do but p does
/// not pass; "reversed" when the adverse side is significant; "not reproduced" otherwise. A
/// "no difference" claim is "consistent" when the adjusted p ≥ α (no detectable difference).
inline std::string claim_verdict(const PaperClaim& c, const ArmComparison& r, double alpha) {
  const bool sig = r.p_bonferroni < alpha;
  const bool fav = r.test.favourable > r.test.adverse;
  const bool adv = r.test.adverse > r.test.favourable;
  if (c.expect == 0)
    return sig ? (fav ? "not reproduced (method significantly better)" : "not reproduced (method significantly worse)")
               : "consistent (no detectable difference)";
  if (sig && fav) return "reproduces";
  if (sig && adv) return "reversed (significant)";
  if (fav) return "direction only (not significant)";
  if (adv) return "not reproduced (opposite direction, not significant)";
  return "not reproduced (no difference)";
}

/// Evaluate every claim whose arms and set are available. Bonferroni over the claims evaluated.
inline std::vector<ClaimResult> test_claims(const eval::CellGrid& g, const std::vector<PaperClaim>& claims,
                                            const std::map<std::string, std::vector<std::string>>& sets, Rng& rng,
                                            double alpha = 0.05) {
  std::vector<ClaimResult> out;
  auto has_arm = [&](const std::string& a) { return !g.tasks.empty() && g.tasks.front().arms.count(a) > 0; };
  for (const auto& c : claims) {
    const auto it = sets.find(c.set);
    if (it == sets.end() || it->second.empty() || !has_arm(c.method) || !has_arm(c.reference)) continue;
    out.push_back({c, compare_arms(g, c.method, c.reference, c.set, it->second, c.metric, rng), ""});
  }
  for (auto& r : out) {
    r.comparison.family = out.size();
    r.comparison.p_bonferroni = eval::bonferroni_adjust(r.comparison.test.p, out.size());
    r.verdict = claim_verdict(r.claim, r.comparison, alpha);
  }
  return out;
}

inline nlohmann::json to_json(const ArmComparison& c) {
  auto opt = [](const std::optional<double>& x) { return x ? nlohmann::json(*x) : nlohmann::json(nullptr); };
  return {{"method", c.method}, {"reference", c.reference}, {"set", c.set}, {"metric", eval::to_string(c.metric)},
          {"states", c.states}, {"higher", c.test.higher}, {"lower", c.test.lower}, {"equal", c.test.equal},
          {"favourable", c.test.favourable}, {"adverse", c.test.adverse}, {"p", c.test.p},
          {"p_bonferroni", c.p_bonferroni}, {"family", c.family}, {"effect", c.effect},
          {"ci_lower", opt(c.interval.lower)}, {"ci_upper", opt(c.interval.upper)},
          {"undefined_resamples", c.interval.undefined}};
}

// ---- report ---------------------------------------------------------------------------------------

struct BankAblationReport {
  std::string title = "Bank-variant ablations on the arena";
  std::string protocol;          ///< a sentence on what was run (sets, offsets, conditions)
  std::string command;
  nlohmann::json loop_rounds = nlohmann::json::array();   ///< the loop's manifests (bank counts, guard)
  std::map<std::string, std::vector<std::string>> sets;   ///< set name → tasks ("L2" → L2-T0..T4)
  std::uint64_t seed = 0;
  double alpha = 0.05;
  nlohmann::json timing = nlohmann::json::object();
};

namespace detail {
inline std::string f3(double x) { return eval::detail::fmt("%.3f", x); }
inline std::string arm_title_of(const std::vector<BankArm>& arms, const std::string& name) {
  if (name == "base") return "Base";
  for (const auto& a : arms)
    if (a.name == name) return a.title;
  return name;
}
inline std::string json_num(const nlohmann::json& j, const char* key, const char* f = "%.4f") {
  if (!j.contains(key) || !j.at(key).is_number()) return "–";
  return eval::detail::fmt(f, j.at(key).get<double>());
}
}  // namespace detail

/// The Markdown report: banks and guard decisions, Table 1 + paired tests against Base
/// (eval::report_markdown), comparisons against FailBank / correction-only, the paper's claims.
/// Also writes <dir>/comparisons.json and the eval report files (cells/, summary.json, report.md).
inline std::string write_bank_ablation_report(const std::filesystem::path& dir, const std::vector<eval::CellResult>& cells,
                                              const std::vector<BankArm>& arms, const BankAblationReport& r) {
  using eval::detail::append;
  using eval::detail::fmt;
  eval::ReportOptions ro;
  ro.arms.push_back("base");
  ro.display["base"] = "Base";
  for (const auto& a : arms)
    if (a.accepted()) {
      ro.arms.push_back(a.name);
      ro.display[a.name] = a.title;
    }
  ro.seed = r.seed;
  ro.alpha = r.alpha;
  ro.title = r.title + ": evaluation against Base";
  const std::string eval_md = eval::write_report(dir, cells, ro);
  const eval::CellGrid g = eval::make_grid(cells, ro);

  std::string md;
  append(md, {"# ", r.title, "\n\n", r.protocol, "\n\n"});
  if (!r.command.empty()) append(md, {"Command: `", r.command, "`\n\n"});
  if (!r.timing.empty()) {
    md += "Timing:";
    for (auto it = r.timing.begin(); it != r.timing.end(); ++it) {
      md += " ";
      md += it.key();
      md += " ";
      md += it.value().is_number_float() ? fmt("%.1f", it.value().get<double>()) : it.value().dump();
      md += ";";
    }
    md += "\n\n";
  }
  if (!r.loop_rounds.empty()) {
    md += "## The source bank (the loop's rounds)\n\n| Round | Collected with | Episodes | Successes | Bank train records | "
          "corrections | anchors | validation | Guard |\n|---:|---|---:|---:|---:|---:|---:|---:|---|\n";
    for (const auto& m : r.loop_rounds) {
      const auto& b = m.at("bank");
      const std::string pin = m.at("policy_in").get<std::string>();
      append(md, {"| ", m.at("round").dump(), " | ", pin == kBasePolicyRef ? "π₀" : "π_{k−1} (adapter)", " | ",
                  m.at("collect").value("episodes", nlohmann::json(0)).dump(), " | ",
                  m.at("collect").value("successes", nlohmann::json(0)).dump(), " | ", b.at("records").dump(), " | ",
                  b.at("corrections").dump(), " | ", b.at("anchors").dump(), " | ", b.at("validation").dump(), " | ",
                  m.at("decision").get<std::string>(), " |\n"});
    }
    md += "\n";
  }
  md += "## Banks and guard decisions per bank\n\n"
        "| Arm | λ_q | Train records | CBF-triggered / quiet | Corrected targets | From failed episodes | Changed vs FailBank | "
        "Positive-weight (quiet) | Flow-loss ratio | First-action drift | Triggered loss | Decision | Adapter |\n"
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|\n";
  for (const auto& a : arms) {
    const auto& gm = a.guard.metrics;
    const bool rec = gm.contains("flow_ratio");
    std::string adapter = a.accepted() ? a.adapter_sha256.substr(0, 12) : std::string("unavailable");
    if (!a.same_adapter_as.empty()) append(adapter, {" (= ", a.same_adapter_as, ")"});
    append(md, {"| ", a.title, " | ", fmt("%.2g", a.quiet_weight), " | ", std::to_string(a.counts.records), " | ",
                std::to_string(a.counts.triggered), " / ", std::to_string(a.counts.quiet), " | ",
                std::to_string(a.counts.corrected_targets), " | ", std::to_string(a.counts.from_failed_episodes), " | ",
                std::to_string(a.changed), " | ", std::to_string(a.train_examples), " (", std::to_string(a.quiet_examples),
                ") | ", detail::json_num(gm, rec ? "flow_ratio" : "last_flow_ratio"), " | ",
                detail::json_num(gm, rec ? "drift" : "last_drift"), " | ",
                detail::json_num(gm, rec ? "triggered_loss" : "last_triggered_loss"), " | ",
                a.accepted() ? "accept" : "**reject**", " | ", adapter, " |\n"});
  }
  md += "\nGuard limits: flow-loss ratio ≤ 1.10 and first-action drift ≤ 0.05 on the same held-out batch V for every "
        "arm (App. E.7); the metrics are the accepted adapter's re-check from disk (a rejected fit shows its last "
        "validation point). \"Changed\": SFT0/SHAM corrected targets rewritten, SFTPOS records removed, "
        "correction-only quiet anchors whose weight drops to 0 (none when FailBank's λ_q is 0). Only positive-weight records enter batches.\n\n";

  // Comparisons against the references, every set, SR and CC_policy.
  Rng rng(r.seed + 101);
  std::vector<ArmComparison> comps;
  std::vector<std::pair<std::string, std::string>> pairs;
  auto have = [&](const std::string& a) { return std::find(ro.arms.begin(), ro.arms.end(), a) != ro.arms.end(); };
  // An arm evaluated as another (bit-identical adapter) is compared under that arm's name only once.
  auto canonical = [&](const std::string& n) {
    for (const auto& a : arms)
      if (a.name == n && !a.same_adapter_as.empty()) return a.same_adapter_as;
    return n;
  };
  auto add_pair = [&](const std::string& m, const std::string& ref) {
    if (!have(m) || !have(ref) || canonical(m) == canonical(ref)) return;
    for (const auto& [pm, pr] : pairs)
      if (canonical(pm) == canonical(m) && canonical(pr) == canonical(ref)) return;
    pairs.emplace_back(m, ref);
  };
  add_pair("quiet_anchors", "correction_only");
  for (const auto& a : arms)
    if (a.accepted()) add_pair(a.name, "failbank");
  for (const auto& [set, tasks] : r.sets) {
    bool any = false;
    for (const auto& t : g.tasks) any = any || std::find(tasks.begin(), tasks.end(), t.task) != tasks.end();
    if (!any) continue;
    for (const auto& [m, ref] : pairs)
      for (auto metric : {eval::Metric::success, eval::Metric::cc_policy})
        comps.push_back(compare_arms(g, m, ref, set, tasks, metric, rng));
  }
  for (auto& c : comps) {
    c.family = comps.size();
    c.p_bonferroni = eval::bonferroni_adjust(c.test.p, comps.size());
  }
  auto ci = [](const eval::BootstrapInterval& b, const char* f) {
    if (!b.lower) return std::string("–");
    std::string s = "[";
    append(s, {fmt(f, *b.lower), ", ", fmt(f, *b.upper), "]"});
    return s;
  };
  md += "## Paired comparisons against FailBank (and + quiet anchors against correction-only)\n\n"
        "| Method | Reference | Set | Metric | States | higher / lower / equal | p | Bonferroni p | Δ (method − reference) | "
        "95% CI |\n|---|---|---|---|---:|---:|---:|---:|---:|---:|\n";
  for (const auto& c : comps) {
    const bool sr = c.metric == eval::Metric::success;
    append(md, {"| ", detail::arm_title_of(arms, c.method), " | ", detail::arm_title_of(arms, c.reference), " | ", c.set,
                " | ", sr ? "SR (pp)" : "CC_policy", " | ", std::to_string(c.states), " | ", std::to_string(c.test.higher),
                " / ", std::to_string(c.test.lower), " / ", std::to_string(c.test.equal), " | ",
                eval::detail::format_p(c.test.p), " | ", eval::detail::format_p(c.p_bonferroni),
                c.p_bonferroni < r.alpha ? " †" : "", " | ", fmt(sr ? "%+.1f" : "%+.2f", c.effect), " | ",
                ci(c.interval, sr ? "%.1f" : "%.2f"), " |\n"});
  }
  if (!comps.empty())
    append(md, {"\nSign test pooled over the set's initial states (sampler conditions averaged within a state, ties "
                "|d| ≤ 1e-10 dropped); Δ is the equal-weight mean over tasks of the per-state difference, 95% percentile "
                "bootstrap over states within tasks (5,000 resamples). Bonferroni over the ",
                std::to_string(comps.size()), " comparisons of this table; † adjusted p < ", fmt("%.2f", r.alpha), ".\n\n"});

  // The paper's claims.
  const auto claims = test_claims(g, paper_bank_claims(), r.sets, rng, r.alpha);
  md += "## Which of the paper's ablation claims reproduce\n\n| Claim | Set | Paper | Here: method / reference | "
        "favourable / adverse / tie | p | Bonferroni p | Verdict |\n|---|---|---|---|---:|---:|---:|---|\n";
  for (const auto& c : claims) {
    const auto& cm = c.comparison;
    const bool sr = cm.metric == eval::Metric::success;
    // Means of the two arms over the set's tasks (equal weight), for reading the claim.
    double mv = 0.0, rv = 0.0;
    int n = 0;
    for (const auto& t : g.tasks) {
      const auto& tasks = r.sets.at(cm.set);
      if (std::find(tasks.begin(), tasks.end(), t.task) == tasks.end()) continue;
      const auto a = eval::summarize(t.arms.at(cm.method)->episodes);
      const auto b = eval::summarize(t.arms.at(cm.reference)->episodes);
      mv += sr ? 100.0 * a.sr : a.cc_policy;
      rv += sr ? 100.0 * b.sr : b.cc_policy;
      ++n;
    }
    mv /= std::max(n, 1);
    rv /= std::max(n, 1);
    append(md, {"| ", c.claim.id, ": ", c.claim.text, " | ", cm.set, " | ", c.claim.paper, " | ",
                fmt(sr ? "%.1f" : "%.2f", mv), sr ? " %" : "", " / ", fmt(sr ? "%.1f" : "%.2f", rv), sr ? " %" : "", " | ",
                std::to_string(cm.test.favourable), " / ", std::to_string(cm.test.adverse), " / ",
                std::to_string(cm.test.equal), " | ", eval::detail::format_p(cm.test.p), " | ",
                eval::detail::format_p(cm.p_bonferroni), " | ", c.verdict, " |\n"});
  }
  if (!claims.empty())
    append(md, {"\nOne paired sign test per (claim, set), pooled over the set's initial states; Bonferroni over the ",
                std::to_string(claims.size()), " claim tests (α = ", fmt("%.2f", r.alpha),
                "). \"direction only\": the favourable states outnumber the adverse ones but the adjusted p does not "
                "pass; \"consistent\" (for a no-difference claim): no significant difference.\n\n"});

  // Append the evaluation-against-Base report with its headings one level down.
  std::string sub = eval_md;
  std::string shifted;
  std::size_t pos = 0;
  while (pos < sub.size()) {
    const std::size_t e = sub.find('\n', pos);
    const std::string line = sub.substr(pos, e == std::string::npos ? std::string::npos : e - pos + 1);
    if (!line.empty() && line[0] == '#') shifted += "#";
    shifted += line;
    if (e == std::string::npos) break;
    pos = e + 1;
  }
  md += shifted;

  nlohmann::json cj = nlohmann::json::array(), kj = nlohmann::json::array(), aj = nlohmann::json::array();
  for (const auto& c : comps) cj.push_back(to_json(c));
  for (const auto& c : claims) {
    auto j = to_json(c.comparison);
    j["claim"] = c.claim.id;
    j["text"] = c.claim.text;
    j["paper"] = c.claim.paper;
    j["expect"] = c.claim.expect;
    j["verdict"] = c.verdict;
    kj.push_back(std::move(j));
  }
  for (const auto& a : arms) aj.push_back(to_json(a));
  eval::write_file_atomic(dir / "comparisons.json",
                          nlohmann::json{{"comparisons", cj}, {"claims", kj}, {"arms", aj}, {"timing", r.timing}}.dump(2) + "\n");
  eval::write_file_atomic(dir / "bank_ablations.md", md);
  return md;
}

}  // namespace failbank::loop

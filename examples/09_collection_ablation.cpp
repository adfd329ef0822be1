// Stage-1 ablation on the arena: shield-in-loop collection vs observe-only collection (paper §5.3
// "Stage 1 ablation: Shield-in-loop collection", Fig. learning-signal-ablation (a)-(b); App.
// "Collection-Mode Outcome Counts", "Failure-Record Provenance", "Adapter-Level Collection
// Ablation", "Rejected-Update Diagnostics").
//   1. the base π₀ (same cache and recipe as 00_demo);
//   2. L1-T2 (mango), the same cells (offsets, policy-noise seeds) collected twice with π₀:
//      observe-only, and with the CBF teacher's correction executed; each through derive → admit
//      → accumulate → fresh LoRA (paper recipe) → guard, one loop round each (resumable);
//   3. the outcome matrix over the train offsets and the failure-record provenance of each bank;
//   4. Base / observe-only adapter / in-loop adapter evaluated paired on the paper's adapter-level
//      tasks (L2-T0 apple, L1-T1 lemon, L1-T4 tomato: App. Table no-guard-diag) plus the
//      collection task L1-T2; a rejected bank's adapter is its guard-disabled refit, marked
//      "diagnostic" as in the paper;
//   5. collection_ablation.json + collection_ablation_report.md (+ eval/ with Table 1 layout and
//      per-cell JSON), figures from scripts/ablation_figures.py.
// Default: 20 collection offsets, evaluation 10 offsets × 1 sampler condition (a few minutes).
// --full: 50 collection offsets, evaluation 50 offsets × 2 conditions (L1) / 3 (L2).
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <string>
#include <vector>

#include "cli.hpp"
#include "failbank/eval/report.hpp"
#include "failbank/envs/arena/loop/arena_base.hpp"
#include "paper/collection_ablation.hpp"
#include "paper/policy_comparison.hpp"
#include "support.hpp"

namespace cli = failbank::examples::cli;

using namespace failbank;
using namespace failbank::loop;
using namespace failbank::examples::support;
namespace fs = std::filesystem;

namespace {
int run(int argc, char** argv) {
  cli::App app{"Shield-in-loop vs observe-only collection on the arena (paper §5.3 Stage 1 ablation)"};
  bool full = false, figures = true;
  fs::path out = "failbank_collection_ablation";
  fs::path cache = "failbank_cache";
  int threads = 2;
  std::uint64_t seed = 0;
  int collect_offsets = -1, eval_offsets = -1, base_steps = -1;
  app.add_flag("--full", full, "the paper-sized run: 50 collection offsets, 50 evaluation offsets x paper conditions");
  app.add_option("--out", out, "results directory (re-running with the same one resumes)");
  app.add_option("--cache", cache, "where the base checkpoint is kept (shared with 00_demo; trained there if missing)");
  app.add_option("--threads", threads, "worker threads")->check(cli::PositiveNumber);
  app.add_option("--seed", seed, "seed of the base, collection noise, update and evaluation");
  app.add_option("--collect-offsets", collect_offsets, "override: collection offsets on L1-T2 (offset 0 held out)")->check(cli::PositiveNumber);
  app.add_option("--eval-offsets", eval_offsets, "override: evaluation offsets per task")->check(cli::PositiveNumber);
  app.add_option("--base-steps", base_steps, "override: base training steps (if it is trained)")->check(cli::PositiveNumber);
  app.add_flag("!--no-figures", figures, "do not render the figures");
  FAILBANK_CLI_PARSE(app, argc, argv);
  const std::string command = command_line(argc, argv);

  const Stopwatch since;
  absolute_dirs(out, cache);
  nlohmann::json timing = nlohmann::json::object();

  // 1. Base (the demo's recipe and cache layout).
  const ArenaBase base = load_base(cache, seed, base_steps, since);
  timing["base_seconds"] = since();

  // 2-3. Both collections, their banks and guards.
  CollectionAblationOptions o;
  o.loop.task = 2;
  o.loop.level = 1;
  o.loop.collect_offsets = collect_offsets > 0 ? collect_offsets : (full ? 50 : 20);
  o.loop.threads = threads;
  o.loop.seed = seed;
  o.loop.progress = &std::cout;
  o.out_dir = out;
  o.fingerprint = {{"base_sha256", base.checkpoint_sha256}, {"recipe", "paper"}, {"quiet_weight", o.loop.quiet_weight}};
  std::printf("[%6.1fs] collection: L1-T2 mango, %d offsets (offset 0 held out), observe-only then in-loop\n", since(),
              o.loop.collect_offsets);
  const auto t_coll = since();
  const CollectionAblation a = run_collection_ablation(base, o, [&](CollectionMode m, const LoopEvent& e) {
    std::printf("[%6.1fs] %s: %s\n", since(), collection_mode_name(m), progress_line(e).c_str());
    std::fflush(stdout);
  });
  timing["collection_seconds"] = since() - t_coll;
  const ModeRun& obs = a.run(CollectionMode::observe_only);
  const ModeRun& inl = a.run(CollectionMode::in_loop);
  const RecordProvenance& pobs = a.provenance[0];
  const RecordProvenance& pinl = a.provenance[1];
  for (auto m : kCollectionModes) {
    const ModeRun& r = a.run(m);
    std::printf("  %-12s bank %llu train records (%llu triggered), guard %s (flow ratio %s, drift %s)%s\n",
                collection_mode_name(m), static_cast<unsigned long long>(r.round.bank.records),
                static_cast<unsigned long long>(r.round.bank.corrections), r.guard.accepted ? "ACCEPT" : "REJECT",
                opt(r.guard.flow_ratio).c_str(), opt(r.guard.drift).c_str(),
                r.diagnostic ? " -> evaluated as a guard-disabled diagnostic refit" : "");
  }

  // 4. Paired evaluation.
  ComparisonPlan plan;
  plan.tasks = {{2, 0}, {1, 1}, {1, 4}, {1, 2}};
  plan.offsets = eval_offsets > 0 ? eval_offsets : (full ? 50 : 10);
  if (!full) plan.conditions = {{1, 1}, {2, 1}};
  plan.seed = 7 + seed;
  plan.threads = threads;
  plan.progress = &std::cout;
  std::vector<NamedPolicy> policies{{"base", kBasePolicyRef}};
  for (auto m : kCollectionModes)
    if (a.run(m).adapter != kBasePolicyRef) policies.push_back({collection_mode_name(m), a.run(m).adapter});
  std::printf("[%6.1fs] eval: %zu arms x %zu tasks x %d offsets\n", since(), policies.size(), plan.tasks.size(), plan.offsets);
  const auto t_eval = since();
  const Comparison cmp = compare_policies(plan, base, policies, out / "eval_cache");
  timing["eval_seconds"] = since() - t_eval;
  timing["eval_steps_run"] = cmp.steps;
  timing["eval_cached_arms"] = cmp.cached_arms;

  eval::ReportOptions ro;
  ro.display = {{"base", "Base"}, {"observe_only", "Observe-only bank"}, {"in_loop", inl.diagnostic ? "In-loop bank (diagnostic)" : "In-loop bank"}};
  for (const auto& p : policies) ro.arms.push_back(p.arm);
  ro.seed = seed;
  ro.title = "Collection ablation: adapters fit on the observe-only and the in-loop bank";
  eval::write_report(out / "eval", cmp.cells, ro);

  auto has_arm = [&](const char* arm) {
    for (const auto& p : policies)
      if (p.arm == arm) return true;
    return false;
  };
  nlohmann::json eval_j = {{"plan", to_json(plan)}, {"arms", ro.arms}, {"in_loop_is_diagnostic", inl.diagnostic}};
  std::vector<std::pair<std::string, std::string>> pairs;
  if (has_arm("observe_only")) pairs.emplace_back("observe_only", "base");
  if (has_arm("in_loop")) pairs.emplace_back("in_loop", "base");
  if (has_arm("observe_only") && has_arm("in_loop")) pairs.emplace_back("in_loop", "observe_only");
  std::map<std::string, std::vector<ArmVersus>> vs;
  for (const auto& [m, r] : pairs) {
    const auto key = m + "_vs_" + r;
    vs[key] = versus(cmp.cells, m, r);
    nlohmann::json rows = nlohmann::json::array();
    for (const auto& v : vs[key]) rows.push_back(to_json(v));
    eval_j[key] = {{"per_task", rows},
                   {"pooled_sr", to_json(pooled_sign_test(cmp.cells, m, r, eval::Metric::success))},
                   {"pooled_cc_policy", to_json(pooled_sign_test(cmp.cells, m, r, eval::Metric::cc_policy))}};
  }

  // Numbers the claims need.
  const std::size_t n_off = a.matrix.offsets();
  const auto dt = a.matrix.discordant_test();
  const std::size_t lost = a.matrix.count(PairedOutcome::only_observe_only), rescued = a.matrix.count(PairedOutcome::only_in_loop);
  const ProvenanceCell inl_failed = pinl.by_outcome(false);
  const ProvenanceCell inl_failed_shield = pinl.by_paired_outcome[static_cast<std::size_t>(PairedOutcome::only_observe_only)];
  const double frac_shield = inl_failed.records ? static_cast<double>(inl_failed_shield.records) / static_cast<double>(inl_failed.records) : 0.0;
  std::vector<Claim> claims;
  claims.push_back({"Executing the shield loses more successes than it rescues (46 cells: 8 lost, 5 rescued; 40 → 37 successes)",
                    strf("%zu cells: %zu lost, %zu rescued; %zu → %zu successes", n_off, lost, rescued,
                         a.matrix.successes(CollectionMode::observe_only), a.matrix.successes(CollectionMode::in_loop)),
                    lost > rescued ? (dt.p < 0.05 ? "yes (significant)" : "direction only (not significant)") : "no",
                    pstr(dt.p)});
  claims.push_back({"Most failure records of the in-loop bank come from shield-induced failures (2,400 of 2,700 = 88.9%)",
                    strf("%zu of %zu = %.1f%%", inl_failed_shield.records, inl_failed.records, 100.0 * frac_shield),
                    inl_failed.records == 0 ? "not testable (no failure records)" : (frac_shield > 0.5 ? "yes" : "no"), "–"});
  claims.push_back({"The in-loop collection gives a larger training fold (7,728 vs 5,801 records before admission)",
                    strf("%zu vs %zu", inl.derived_train_records, obs.derived_train_records),
                    inl.derived_train_records > obs.derived_train_records ? "yes" : "no", "–"});
  claims.push_back({"The in-loop bank is larger after admission too (5,099 vs 3,657 train records)",
                    strf("%zu vs %zu", pinl.total.records, pobs.total.records), pinl.total.records > pobs.total.records ? "yes" : "no",
                    "–"});
  claims.push_back({"Steering reduces early pre-contact (S1) records (430 → 163, before admission)",
                    strf("%zu → %zu", obs.derived_train_stages[0], inl.derived_train_stages[0]),
                    inl.derived_train_stages[0] < obs.derived_train_stages[0] ? "yes" : "no", "–"});
  claims.push_back({"The observe-only bank passes the guard (flow ratio 0.972)",
                    strf("%s (flow ratio %s, drift %s)", obs.guard.accepted ? "accept" : "reject", opt(obs.guard.flow_ratio).c_str(),
                         opt(obs.guard.drift).c_str()),
                    obs.guard.accepted ? "yes" : "no", "–"});
  claims.push_back({"The in-loop bank is rejected by the guard (flow ratio 1.137 > 1.10)",
                    strf("%s (flow ratio %s, drift %s)", inl.guard.accepted ? "accept" : "reject", opt(inl.guard.flow_ratio).c_str(),
                         opt(inl.guard.drift).c_str()),
                    inl.guard.accepted ? "no" : "yes", "–"});
  auto task_claim = [&](const std::string& key, const std::string& task, const std::string& paper, bool want_higher) {
    if (!vs.count(key)) return;
    for (const auto& v : vs.at(key))
      if (v.task == task) {
        const bool dir = want_higher ? v.summary.sr > v.reference_summary.sr : v.summary.sr < v.reference_summary.sr;
        claims.push_back({paper,
                          strf("%s SR %.1f vs %s %.1f (%zu favourable / %zu adverse states)", v.arm.c_str(), 100.0 * v.summary.sr,
                               v.reference.c_str(), 100.0 * v.reference_summary.sr, v.sr.favourable, v.sr.adverse),
                          dir ? (v.sr.p < 0.05 ? "yes (significant)" : "direction only (not significant)") : "no", pstr(v.sr.p)});
      }
  };
  task_claim("observe_only_vs_base", "L2-T0", "The observe-only adapter raises L2 apple SR (8.0 → 34.0)", true);
  task_claim("in_loop_vs_observe_only", "L2-T0", "The in-loop adapter is worse than the observe-only one on L2 apple (18.0 vs 34.0 SR)", false);

  const nlohmann::json claims_j = claims_json(claims);
  timing["total_seconds"] = since();
  timing["cpu_seconds"] = cpu_seconds();
  timing["peak_rss_mib"] = peak_rss_mib();

  nlohmann::json j = {{"schema", "failbank_collection_ablation/v1"},
                      {"protocol", full ? "full" : "reduced"},
                      {"command", command},
                      {"base_sha256", base.checkpoint_sha256},
                      {"collection", {{"task", task_label(o.loop.level, o.loop.task)}, {"offsets", o.loop.collect_offsets},
                                      {"heldout_offsets", o.store.derive.heldout_offsets}, {"seed", seed},
                                      {"update_steps", o.loop.recipe.num_steps}, {"quiet_weight", o.loop.quiet_weight}}},
                      {"outcome_matrix", to_json(a.matrix)},
                      {"modes", {{"observe_only", to_json(obs, pobs)}, {"in_loop", to_json(inl, pinl)}}},
                      {"evaluation", eval_j},
                      {"claims", claims_j},
                      {"timing", timing}};
  eval::write_file_atomic(out / "collection_ablation.json", j.dump(2) + "\n");

  // 5. The Markdown report.
  std::string md;
  md += "# Shield-in-loop vs observe-only collection on the arena (paper §5.3, Stage 1 ablation)\n\n";
  md += strf("Protocol: **%s**. Command: `%s`.\n\n", full ? "full" : "reduced", command.c_str());
  md += strf("Collection on %s (mango), offsets 0..%d (offset 0 held out as the validation fold), the same cells "
             "(offset, policy-noise seed) under both modes, collected with π₀ (base sha256 %.16s…). Observe-only: the env "
             "executes the policy's nominal action and the CBF teacher only logs its correction; in-loop: the env executes the "
             "teacher's correction. Each bank: derive → admit (s1s2) → merge → fresh LoRA from the base (paper recipe, %d steps, "
             "λ_q = %g, the same seed) → held-out guard (flow ratio ≤ %.2f, drift ≤ %.2f).\n\n",
             task_label(o.loop.level, o.loop.task).c_str(), o.loop.collect_offsets - 1, base.checkpoint_sha256.c_str(),
             o.loop.recipe.num_steps, o.loop.quiet_weight, o.loop.recipe.guard.flow_ratio_limit, o.loop.recipe.guard.drift_limit);
  md += strf("## (a) Paired episode outcomes over the %zu train offsets\n\n", n_off);
  md += "| observe-only ↓ / in-loop → | in-loop success | in-loop failure |\n|---|---:|---:|\n";
  md += strf("| observe-only success | %zu | %zu |\n", a.matrix.count(PairedOutcome::both_succeed), lost);
  md += strf("| observe-only failure | %zu | %zu |\n\n", rescued, a.matrix.count(PairedOutcome::both_fail));
  md += strf("Successes: observe-only %zu / %zu, in-loop %zu / %zu. Discordant states: %zu shield-induced failures vs %zu "
             "rescued by steering; exact two-sided sign test p = %s. Paper (46 cells): 32 / 8 / 5 / 1, 40 → 37.\n\n",
             a.matrix.successes(CollectionMode::observe_only), n_off, a.matrix.successes(CollectionMode::in_loop), n_off, lost,
             rescued, pstr(dt.p).c_str());
  for (auto po : kPairedOutcomes) {
    std::string offs;
    for (const auto& [off, p] : a.matrix.by_offset)
      if (p == po) offs += (offs.empty() ? "" : ", ") + std::to_string(off);
    md += strf("- %s (%s): %s\n", paired_outcome_name(po), paired_outcome_meaning(po), offs.empty() ? "–" : offs.c_str());
  }
  md += "\n## (b) Banks and failure-record provenance\n\n";
  md += "\"Failure records\" are the admitted records of failed episodes (admission keeps only their S1_early corrections).\n\n";
  md += "| | observe-only | in-loop | paper (obs / in-loop) |\n|---|---:|---:|---:|\n";
  auto row = [&](const char* what, std::size_t x, std::size_t y, const char* paper) {
    md += strf("| %s | %zu | %zu | %s |\n", what, x, y, paper);
  };
  row("collection successes (all offsets)", static_cast<std::size_t>(obs.round.collect.at("successes").get<int>()),
      static_cast<std::size_t>(inl.round.collect.at("successes").get<int>()), "–");
  row("teacher triggers during collection", static_cast<std::size_t>(obs.round.collect.at("teacher_triggers").get<int>()),
      static_cast<std::size_t>(inl.round.collect.at("teacher_triggers").get<int>()), "–");
  row("train-fold records before admission", obs.derived_train_records, inl.derived_train_records, "5,801 / 7,728");
  row("S1_early records before admission", obs.derived_train_stages[0], inl.derived_train_stages[0], "430 / 163");
  row("admitted train records (the bank)", pobs.total.records, pinl.total.records, "3,657 / 5,099");
  row("CBF-triggered admitted records", pobs.total.triggered, pinl.total.triggered, "–");
  row("corrected targets (nonzero residual)", pobs.total.corrected_targets, pinl.total.corrected_targets, "–");
  row("validation records", obs.round.bank.validation, inl.round.bank.validation, "300 / 112 (V)");
  row("failure records (from failed episodes)", pobs.by_outcome(false).records, pinl.by_outcome(false).records, "– / 2,700");
  // A state's paired class says whether THIS mode failed there: only those records are failure records.
  auto failed_in = [&](CollectionMode m, PairedOutcome po) -> std::size_t {
    const bool ok = m == CollectionMode::observe_only ? (po == PairedOutcome::both_succeed || po == PairedOutcome::only_observe_only)
                                                      : (po == PairedOutcome::both_succeed || po == PairedOutcome::only_in_loop);
    return ok ? 0 : a.provenance[static_cast<std::size_t>(m)].by_paired_outcome[static_cast<std::size_t>(po)].records;
  };
  row("… from shield-induced-failure states (only observe-only succeeds)", failed_in(CollectionMode::observe_only, PairedOutcome::only_observe_only),
      failed_in(CollectionMode::in_loop, PairedOutcome::only_observe_only), "– / 2,400");
  row("… from states failing under both", failed_in(CollectionMode::observe_only, PairedOutcome::both_fail),
      failed_in(CollectionMode::in_loop, PairedOutcome::both_fail), "–");
  row("… from states rescued by steering (only in-loop succeeds)", failed_in(CollectionMode::observe_only, PairedOutcome::only_in_loop),
      failed_in(CollectionMode::in_loop, PairedOutcome::only_in_loop), "–");
  md += "\nAll admitted records by the paired class of their state, failed or not, are in the second table below.\n\n";
  md += "### By episode outcome and stage: admitted records / CBF-triggered / corrected targets\n\n";
  md += "| Mode | Episode outcome | S1_early | S2_mid | NO_RISK | total |\n|---|---|---:|---:|---:|---:|\n";
  auto cell = [](const ProvenanceCell& c) { return strf("%zu / %zu / %zu", c.records, c.triggered, c.corrected_targets); };
  for (auto m : kCollectionModes) {
    const auto& p = a.provenance[static_cast<std::size_t>(m)];
    for (int s = 0; s < 2; ++s) {
      const auto& st = p.by_outcome_stage[static_cast<std::size_t>(s)];
      md += strf("| %s | %s | %s | %s | %s | %s |\n", collection_mode_name(m), s == 0 ? "failed" : "successful",
                 cell(st[0]).c_str(), cell(st[1]).c_str(), cell(st[4]).c_str(), cell(p.by_outcome(s == 1)).c_str());
    }
  }
  md += "\n(S3_emergency and POST_crossing records are dropped by admission.)\n\n";
  md += "### By paired outcome of the initial state: admitted records / CBF-triggered / corrected targets\n\n";
  md += "| Mode | both succeed | shield-induced failure | rescued by steering | both fail |\n|---|---:|---:|---:|---:|\n";
  for (auto m : kCollectionModes) {
    const auto& p = a.provenance[static_cast<std::size_t>(m)];
    md += strf("| %s | %s | %s | %s | %s |\n", collection_mode_name(m), cell(p.by_paired_outcome[0]).c_str(),
               cell(p.by_paired_outcome[1]).c_str(), cell(p.by_paired_outcome[2]).c_str(), cell(p.by_paired_outcome[3]).c_str());
  }
  md += "\n## Guard decisions (paper Table collection-adapter: 3,657 / 300 / pass and 5,099 / 112 / reject)\n\n";
  md += "| Collection | Positive-weight train records (λ_q = 0: anchors weigh 0) | Guard records (V, drawn from the validation fold) | Flow-loss ratio | First-action drift | Decision | Adapter evaluated |\n"
        "|---|---:|---:|---:|---:|---|---|\n";
  for (auto m : kCollectionModes) {
    const ModeRun& r = a.run(m);
    md += strf("| %s | %s | %s | %s | %s | %s | %s |\n", collection_mode_name(m),
               r.guard.train_records ? std::to_string(*r.guard.train_records).c_str() : "–",
               r.guard.heldout_records ? std::to_string(*r.guard.heldout_records).c_str() : "–", opt(r.guard.flow_ratio).c_str(),
               opt(r.guard.drift).c_str(), r.guard.accepted ? "accept" : "reject",
               r.adapter == kBasePolicyRef ? "none" : (r.diagnostic ? "guard-disabled refit (diagnostic, not deployable)" : "accepted adapter"));
  }
  md += "\n## Adapter-level evaluation (paired against Base)\n\n";
  md += strf("Tasks: L2-T0 apple, L1-T1 lemon, L1-T4 tomato (the paper's adapter-level and rejected-update diagnostics, App. "
             "Table no-guard-diag) and L1-T2 mango (the collection task); %d offsets × %s sampler conditions; every arm on the "
             "same (offset, condition) seeds. Chosen because it is the paper's own evaluation of this ablation (plus the "
             "collection task) and fits the ~15 min budget: measured 458 s at 1 thread on the loaded machine at the full size. SR in %%, CC_policy; p: offset-paired exact sign test "
             "(conditions averaged within a state).\n\n",
             plan.offsets, full ? "2 (L1) / 3 (L2)" : "1");
  md += "| Task | Base SR | Base CC_pol | Obs-only SR | Obs-only CC_pol | p SR / p CC vs Base | In-loop SR | In-loop CC_pol | p SR / p CC vs Base | p SR / p CC in-loop vs obs-only |\n"
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n";
  for (const auto& [lv, tk] : plan.tasks) {
    const std::string t = task_label(lv, tk);
    const auto bs = eval::summarize(find_cell(cmp.cells, t, "base").episodes);
    std::string line = strf("| %s | %.1f | %.2f", t.c_str(), 100.0 * bs.sr, bs.cc_policy);
    for (const char* key : {"observe_only_vs_base", "in_loop_vs_base"}) {
      bool found = false;
      if (vs.count(key))
        for (const auto& v : vs.at(key))
          if (v.task == t) {
            line += strf(" | %.1f | %.2f | %s / %s", 100.0 * v.summary.sr, v.summary.cc_policy, pstr(v.sr.p).c_str(),
                         pstr(v.cc_policy.p).c_str());
            found = true;
          }
      if (!found) line += " | – | – | –";
    }
    bool found = false;
    if (vs.count("in_loop_vs_observe_only"))
      for (const auto& v : vs.at("in_loop_vs_observe_only"))
        if (v.task == t) {
          line += strf(" | %s / %s", pstr(v.sr.p).c_str(), pstr(v.cc_policy.p).c_str());
          found = true;
        }
    md += line + (found ? " |\n" : " | – |\n");
  }
  for (const auto& [m, r] : pairs) {
    const auto s = pooled_sign_test(cmp.cells, m, r, eval::Metric::success);
    const auto c = pooled_sign_test(cmp.cells, m, r, eval::Metric::cc_policy);
    md += strf("\nPooled over the %zu tasks, %s vs %s: SR %zu favourable / %zu adverse / %zu tied states, p = %s; CC_policy "
               "%zu favourable / %zu adverse, p = %s.",
               plan.tasks.size(), m.c_str(), r.c_str(), s.favourable, s.adverse, s.equal, pstr(s.p).c_str(), c.favourable,
               c.adverse, pstr(c.p).c_str());
  }
  md += "\n\nThe Table-1 layout with BRS, bootstrap intervals and all paired tests is in `eval/report.md` (per-cell JSON in "
        "`eval/cells/`).\n\n";
  md += "## The paper's claims on the arena\n\n| Paper | Arena | Reproduces | p |\n|---|---|---|---:|\n";
  for (const auto& c : claims) md += strf("| %s | %s | %s | %s |\n", c.paper.c_str(), c.arena.c_str(), c.verdict.c_str(), c.p.c_str());
  md += strf("\n## Timing\n\nWall %.0f s (base %.0f s, both collections + banks + updates %.0f s, evaluation %.0f s, %ld env "
             "steps run%s); CPU %.0f s (user + system, all threads); peak RSS %.0f MiB.\n",
             timing["total_seconds"].get<double>(), timing["base_seconds"].get<double>(),
             timing["collection_seconds"].get<double>(), timing["eval_seconds"].get<double>(), cmp.steps,
             cmp.cached_arms.empty() ? "" : ", some arms read from the cache", timing["cpu_seconds"].get<double>(),
             timing["peak_rss_mib"].get<double>());
  eval::write_file_atomic(out / "collection_ablation_report.md", md);
  std::cout << "\n" << md << "\n" << std::flush;

  if (figures) {
    render_figures("ablation_figures.py", out);
  }
  std::printf("[%6.1fs] done: %s | peak RSS %.0f MiB\n", since(), (out / "collection_ablation_report.md").c_str(), peak_rss_mib());
  return 0;
}
}  // namespace

// Errors (a failbank::error names the file, record and field) are printed, not std::terminate'd.
int main(int argc, char** argv) { return guarded_main("09_collection_ablation", run, argc, argv); }

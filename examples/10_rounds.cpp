// Accumulated self-evolution rounds on the arena (paper §5.4 "Number of Accumulated Self-Evolution
// Rounds", Fig. rounds; App. "Bank and Evaluation Ledger" row "Static R1–R5"; App. E.7 guard
// diagnostics).
//   1. the base π₀ (same cache and recipe as 00_demo);
//   2. R rounds of the loop on L1-T2 (mango), the main bank's collection task: collect
//      observe-only with π_{k−1} → derive → admit → accumulate → fresh LoRA from the base → guard
//      (loop::run_loop, resumable; a later call with more --rounds continues the run);
//   3. the round curve: π_k of every round and Base, paired, on L1-T3 (onion: the paper's round
//      curve task, not collected on) and L1-T2 (the collection task);
//   4. rounds.json + rounds_report.md (+ eval/ with the Table-1 layout and per-cell JSON), the
//      round-curve figure from scripts/ablation_figures.py.
// Default: 3 rounds × 20 collection offsets, evaluation 10 offsets × 1 condition (a few minutes).
// --full: 5 rounds × 50 offsets, evaluation 50 offsets × 2 sampler conditions.
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <string>
#include <vector>

#include "cli.hpp"
#include "failbank/eval/report.hpp"
#include "failbank/envs/arena/loop/arena_base.hpp"
#include "paper/policy_comparison.hpp"
#include "paper/rounds_ablation.hpp"
#include "support.hpp"

namespace cli = failbank::examples::cli;

using namespace failbank;
using namespace failbank::loop;
using namespace failbank::examples::support;
namespace fs = std::filesystem;

namespace {
int run(int argc, char** argv) {
  cli::App app{"Accumulated self-evolution rounds on the arena (paper §5.4, Fig. rounds)"};
  bool full = false, figures = true;
  fs::path out = "failbank_rounds";
  fs::path cache = "failbank_cache";
  int threads = 2;
  std::uint64_t seed = 0;
  int collect_offsets = -1, eval_offsets = -1, rounds = -1, base_steps = -1;
  // λ_q of the round-curve family: 0.2 (paper App. E.4 table, "Round-curve family & 800 steps,
  // λ_q = 0.2"); the main update uses 0 (00_demo).
  double quiet_weight = 0.2;
  app.add_flag("--full", full, "the paper-sized run: 5 rounds x 50 offsets, evaluation 50 offsets x 2 conditions");
  app.add_option("--out", out, "results directory (re-running with the same one resumes; more --rounds continues)");
  app.add_option("--cache", cache, "where the base checkpoint is kept (shared with 00_demo; trained there if missing)");
  app.add_option("--threads", threads, "worker threads")->check(cli::PositiveNumber);
  app.add_option("--seed", seed, "seed of the base, collection noise, update and evaluation");
  app.add_option("--rounds", rounds, "override: number of rounds")->check(cli::PositiveNumber);
  app.add_option("--collect-offsets", collect_offsets, "override: collection offsets per round on L1-T2 (offset 0 held out)")->check(cli::PositiveNumber);
  app.add_option("--eval-offsets", eval_offsets, "override: evaluation offsets per task")->check(cli::PositiveNumber);
  app.add_option("--base-steps", base_steps, "override: base training steps (if it is trained)")->check(cli::PositiveNumber);
  app.add_flag("!--no-figures", figures, "do not render the figures");
  app.add_option("--quiet-weight", quiet_weight, "λ_q, the quiet-anchor weight (paper's round-curve family: 0.2; main update: 0)")
      ->check(cli::NonNegativeNumber);
  FAILBANK_CLI_PARSE(app, argc, argv);
  const std::string command = command_line(argc, argv);

  const Stopwatch since;
  absolute_dirs(out, cache);
  nlohmann::json timing = nlohmann::json::object();

  const ArenaBase base = load_base(cache, seed, base_steps, since);
  timing["base_seconds"] = since();

  RoundsAblationOptions o;
  o.loop.task = 2;
  o.loop.level = 1;
  o.loop.collect_offsets = collect_offsets > 0 ? collect_offsets : (full ? 50 : 20);
  o.loop.threads = threads;
  o.loop.seed = seed;
  o.loop.quiet_weight = quiet_weight;
  o.loop.progress = &std::cout;
  o.rounds = rounds > 0 ? rounds : (full ? 5 : 3);
  o.out_dir = out;
  // The release's "bank has a triggered S1_early record" assert (a sanity check of a real
  // collection; it changes no record): the reduced default's 19 train offsets need not contain one.
  if (!full) o.store.merge.require_triggered_s1 = false;
  o.fingerprint = {{"base_sha256", base.checkpoint_sha256}, {"recipe", "paper"}, {"quiet_weight", o.loop.quiet_weight}};
  std::printf("[%6.1fs] loop: %d rounds on L1-T2 mango, %d collection offsets per round (offset 0 held out)\n", since(),
              o.rounds, o.loop.collect_offsets);
  const auto t_loop = since();
  const LoopResult lr = run_rounds(base, o, [&](const LoopEvent& e) {
    std::printf("[%6.1fs] %s\n", since(), progress_line(e).c_str());
    std::fflush(stdout);
  });
  timing["loop_seconds"] = since() - t_loop;
  const auto rows = round_rows(lr);
  for (const auto& r : rows)
    std::printf("  R%d: bank %llu train records (+%llu), guard %s (flow ratio %s, drift %s)\n", r.round,
                static_cast<unsigned long long>(r.bank.records), static_cast<unsigned long long>(r.bank.added),
                r.guard.accepted ? "ACCEPT" : "REJECT", opt(r.guard.flow_ratio).c_str(), opt(r.guard.drift).c_str());

  // The round curve.
  ComparisonPlan plan;
  plan.tasks = {{1, 3}, {1, 2}};
  plan.offsets = eval_offsets > 0 ? eval_offsets : (full ? 50 : 10);
  if (!full) plan.conditions = {{1, 1}};
  plan.seed = 7 + seed;
  plan.threads = threads;
  plan.progress = &std::cout;
  const RoundCurvePlan cp = round_curve_plan(rows);
  std::printf("[%6.1fs] eval: %zu distinct policies x %zu tasks x %d offsets\n", since(), cp.policies.size(), plan.tasks.size(),
              plan.offsets);
  const auto t_eval = since();
  const Comparison cmp = compare_policies(plan, base, cp.policies, out / "eval_cache");
  timing["eval_seconds"] = since() - t_eval;
  timing["eval_steps_run"] = cmp.steps;
  timing["eval_cached_arms"] = cmp.cached_arms;
  const auto curve = round_curve(cmp.cells, cp);

  eval::ReportOptions ro;
  for (const auto& p : cp.policies) {
    ro.arms.push_back(p.arm);
    ro.display[p.arm] = p.arm == "base" ? "Base" : p.arm;
  }
  ro.seed = seed;
  ro.title = "Accumulated rounds: the accepted policy of each round against Base";
  eval::write_report(out / "eval", cmp.cells, ro);

  // Claims.
  std::vector<Claim> claims;
  bool grows = true;
  for (std::size_t k = 1; k < rows.size(); ++k) grows = grows && rows[k].bank.records > rows[k - 1].bank.records;
  std::string sizes;
  for (const auto& r : rows) sizes += (sizes.empty() ? "" : " / ") + std::to_string(r.bank.records);
  claims.push_back({"The accumulated bank grows every round (3,657 / 6,535 / 15,707 / 19,051 / 22,732)", sizes, grows ? "yes" : "no", "–"});
  std::size_t accepted = 0;
  std::string ratios;
  for (const auto& r : rows) {
    accepted += r.guard.accepted ? 1 : 0;
    ratios += (ratios.empty() ? "" : ", ") + opt(r.guard.flow_ratio);
  }
  claims.push_back({"All five adapters pass the guard (flow ratio 0.965–1.036, drift 0.005–0.009)",
                    strf("%zu of %zu accepted; flow ratios %s", accepted, rows.size(), ratios.c_str()),
                    accepted == rows.size() ? "yes" : "no", "–"});
  for (const auto& [lv, tk] : plan.tasks) {
    const std::string t = task_label(lv, tk);
    std::size_t above = 0, below = 0, n = 0;
    std::string srs, ccs, ps_sr, ps_cc;
    int best_sr_round = 0, best_cc_round = 0;
    double best_sr = -1.0, best_cc = 1e300;
    for (const auto& p : curve) {
      if (p.task != t) continue;
      ++n;
      const auto& v = p.vs_base;
      above += v.summary.sr > v.reference_summary.sr ? 1 : 0;
      below += v.summary.cc_policy < v.reference_summary.cc_policy ? 1 : 0;
      srs += strf("%s%.1f", srs.empty() ? "" : " / ", 100.0 * v.summary.sr);
      ccs += strf("%s%.2f", ccs.empty() ? "" : " / ", v.summary.cc_policy);
      ps_sr += (ps_sr.empty() ? "" : ", ") + pstr(v.sr.p);
      ps_cc += (ps_cc.empty() ? "" : ", ") + pstr(v.cc_policy.p);
      if (v.summary.sr > best_sr) {
        best_sr = v.summary.sr;
        best_sr_round = p.round;
      }
      if (v.summary.cc_policy < best_cc) {
        best_cc = v.summary.cc_policy;
        best_cc_round = p.round;
      }
    }
    const auto bs = eval::summarize(find_cell(cmp.cells, t, "base").episodes);
    claims.push_back({"Every round is above Base in SR (" + t + (tk == 3 ? ", the paper's task)" : ", the collection task)"),
                      strf("Base %.1f; R1..R%zu %s", 100.0 * bs.sr, n, srs.c_str()),
                      above == n ? "yes" : (above == 0 ? "no" : strf("partly (%zu of %zu)", above, n)), ps_sr});
    claims.push_back({"Every round is below Base in CC_policy (" + t + ")",
                      strf("Base %.2f; R1..R%zu %s", bs.cc_policy, n, ccs.c_str()),
                      below == n ? "yes" : (below == 0 ? "no" : strf("partly (%zu of %zu)", below, n)), ps_cc});
    claims.push_back({"SR and CC_policy reach their best at different rounds (SR at R2, CC_policy at R3) (" + t + ")",
                      strf("best SR at R%d, lowest CC_policy at R%d", best_sr_round, best_cc_round),
                      best_sr_round != best_cc_round ? "yes (different rounds)" : "no (same round)", "–"});
  }

  timing["total_seconds"] = since();
  timing["cpu_seconds"] = cpu_seconds();
  timing["peak_rss_mib"] = peak_rss_mib();
  nlohmann::json rows_j = nlohmann::json::array(), curve_j = nlohmann::json::array();
  const nlohmann::json claims_j = claims_json(claims);
  for (const auto& r : rows) rows_j.push_back(to_json(r));
  for (const auto& p : curve) curve_j.push_back(to_json(p));
  nlohmann::json base_j = nlohmann::json::object();
  for (const auto& [lv, tk] : plan.tasks) {
    const auto bs = eval::summarize(find_cell(cmp.cells, task_label(lv, tk), "base").episodes);
    base_j[task_label(lv, tk)] = {{"sr", bs.sr}, {"cc", bs.cc}, {"cc_policy", bs.cc_policy}, {"n", bs.n}};
  }
  const nlohmann::json j = {{"schema", "failbank_rounds_ablation/v1"},
                            {"protocol", full ? "full" : "reduced"},
                            {"command", command},
                            {"base_sha256", base.checkpoint_sha256},
                            {"collection", {{"task", task_label(o.loop.level, o.loop.task)}, {"offsets", o.loop.collect_offsets},
                                            {"rounds", o.rounds}, {"seed", seed}, {"update_steps", o.loop.recipe.num_steps},
                                            {"quiet_weight", o.loop.quiet_weight}}},
                            {"rounds", rows_j},
                            {"evaluation", {{"plan", to_json(plan)}, {"base", base_j}, {"curve", curve_j}}},
                            {"claims", claims_j},
                            {"timing", timing}};
  eval::write_file_atomic(out / "rounds.json", j.dump(2) + "\n");

  std::string md;
  md += "# Accumulated self-evolution rounds on the arena (paper §5.4, Fig. rounds)\n\n";
  md += strf("Protocol: **%s**. Command: `%s`.\n\n", full ? "full" : "reduced", command.c_str());
  md += strf("%d rounds of the loop on %s (mango, the main bank's collection task; the paper's R1–R5 banks are collected there "
             "too, App. Bank ledger), %d collection offsets per round (offset 0 held out), each round collected observe-only "
             "with the previous round's policy, the bank accumulated over all rounds, a fresh LoRA from the base every round "
             "(paper recipe, %d steps, λ_q = %g, the same update seed), guard flow ratio ≤ %.2f, drift ≤ %.2f. Base sha256 %.16s….\n\n",
             o.rounds, task_label(o.loop.level, o.loop.task).c_str(), o.loop.collect_offsets, o.loop.recipe.num_steps,
             o.loop.quiet_weight, o.loop.recipe.guard.flow_ratio_limit, o.loop.recipe.guard.drift_limit,
             base.checkpoint_sha256.c_str());
  md += "## Bank and guard per round\n\n| Round | Collected with | Collection SR | Admitted this round | Bank train records | "
        "CBF-triggered / quiet | Validation | Flow-loss ratio | Drift | Decision |\n|---|---|---:|---:|---:|---:|---:|---:|---:|---|\n";
  for (const auto& r : rows) {
    std::string with = r.policy_in == kBasePolicyRef ? std::string("π₀") : r.policy_in;
    for (const auto& q : rows)
      if (q.policy_out == r.policy_in && q.guard.accepted) with = "π of R" + std::to_string(q.round);
    md += strf("| R%d | %s | %.1f | %llu | %llu | %llu / %llu | %llu | %s | %s | %s |\n", r.round, with.c_str(),
               r.episodes ? 100.0 * static_cast<double>(r.successes) / static_cast<double>(r.episodes) : 0.0,
               static_cast<unsigned long long>(r.admitted), static_cast<unsigned long long>(r.bank.records),
               static_cast<unsigned long long>(r.bank.corrections), static_cast<unsigned long long>(r.bank.anchors),
               static_cast<unsigned long long>(r.bank.validation), opt(r.guard.flow_ratio).c_str(), opt(r.guard.drift).c_str(),
               r.guard.accepted ? "accept" : "reject");
  }
  md += "\n(Paper: 3,657 / 6,535 / 15,707 / 19,051 / 22,732 records; all five accepted, flow ratio 0.965–1.036, drift 0.005–0.009.)\n\n";
  md += strf("## The round curve (SR %%, CC_policy; %d offsets × %s sampler condition(s); p: offset-paired exact sign test "
             "against Base)\n\n",
             plan.offsets, full ? "2" : "1");
  for (const auto& [lv, tk] : plan.tasks) {
    const std::string t = task_label(lv, tk);
    const auto bs = eval::summarize(find_cell(cmp.cells, t, "base").episodes);
    md += strf("### %s%s\n\n| Policy | SR | ΔSR (pp) | SR favourable / adverse | p SR | CC_policy | ΔCC_policy | CC favourable / adverse | p CC_policy |\n"
               "|---|---:|---:|---:|---:|---:|---:|---:|---:|\n",
               t.c_str(), tk == 3 ? " (onion, the paper's round-curve task)" : " (mango, the collection task)");
    md += strf("| Base | %.1f | – | – | – | %.2f | – | – | – |\n", 100.0 * bs.sr, bs.cc_policy);
    for (const auto& p : curve) {
      if (p.task != t) continue;
      const auto& v = p.vs_base;
      md += strf("| R%d%s | %.1f | %+.1f | %zu / %zu | %s | %.2f | %+.2f | %zu / %zu | %s |\n", p.round,
                 p.reused ? (" (= " + p.arm + ", rejected)").c_str() : "", 100.0 * v.summary.sr,
                 100.0 * (v.summary.sr - v.reference_summary.sr), v.sr.favourable, v.sr.adverse, pstr(v.sr.p).c_str(),
                 v.summary.cc_policy, v.summary.cc_policy - v.reference_summary.cc_policy, v.cc_policy.favourable,
                 v.cc_policy.adverse, pstr(v.cc_policy.p).c_str());
    }
    md += "\n";
  }
  md += "The Table-1 layout with BRS, bootstrap intervals and all paired tests is in `eval/report.md` (per-cell JSON in `eval/cells/`).\n\n";
  md += "## The paper's claims on the arena\n\n| Paper | Arena | Reproduces | p (per round) |\n|---|---|---|---|\n";
  for (const auto& c : claims) md += strf("| %s | %s | %s | %s |\n", c.paper.c_str(), c.arena.c_str(), c.verdict.c_str(), c.p.c_str());
  md += strf("\n## Timing\n\nWall %.0f s (base %.0f s, loop %.0f s, evaluation %.0f s, %ld env steps run%s); CPU %.0f s "
             "(user + system, all threads); peak RSS %.0f MiB.\n",
             timing["total_seconds"].get<double>(), timing["base_seconds"].get<double>(), timing["loop_seconds"].get<double>(),
             timing["eval_seconds"].get<double>(), cmp.steps, cmp.cached_arms.empty() ? "" : ", some arms read from the cache",
             timing["cpu_seconds"].get<double>(), timing["peak_rss_mib"].get<double>());
  eval::write_file_atomic(out / "rounds_report.md", md);
  std::cout << "\n" << md << "\n" << std::flush;

  if (figures) {
    render_figures("ablation_figures.py", out);
  }
  std::printf("[%6.1fs] done: %s | peak RSS %.0f MiB\n", since(), (out / "rounds_report.md").c_str(), peak_rss_mib());
  return 0;
}
}  // namespace

// Errors (a failbank::error names the file, record and field) are printed, not std::terminate'd.
int main(int argc, char** argv) { return guarded_main("10_rounds", run, argc, argv); }

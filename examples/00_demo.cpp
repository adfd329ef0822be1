// The main demo: the FailBank loop on the arena, end to end (paper §4-§5).
//   1. the base policy π₀ (MlpFlowPolicy on expert demos), loaded from --cache or trained there;
//   2. the self-evolution loop on L1-T2 (mango): observe-only collection with π_{k-1} → derive →
//      admit → accumulate → fresh LoRA from the base (paper recipe) → held-out guard;
//   3. the evaluation: arms Base / AEGIS shield / CBF teacher / FailBank / FailBank+AEGIS on L1
//      and L2, Table 1 + paired sign tests (report.md), per-cell JSON, summary.json;
//   4. figures (scripts/figures.py, matplotlib) from the results directory.
// Default: a reduced protocol (one round on 30 collection offsets; evaluation of all arms on the
// five tasks of L1 and L2 with 10 offsets and one sampler condition) that finishes in a
// few minutes on 2 cores. --full: the whole protocol (two rounds on 50 offsets, all five
// tasks of L1 and L2, 50 offsets, 2 sampler conditions on L1 and 3 on L2, all arms).
// Resumable: re-running with the same --out picks the loop up where it stopped.
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <string>

#include "cli.hpp"
#include "failbank/eval/report.hpp"
#include "failbank/envs/arena/loop/arena_base.hpp"
#include "failbank/envs/arena/loop/arena_eval.hpp"
#include "failbank/envs/arena/loop/arena_stages.hpp"
#include "failbank/loop/loop.hpp"
#include "support.hpp"

namespace cli = failbank::examples::cli;

using namespace failbank;
using namespace failbank::examples::support;
namespace fs = std::filesystem;

namespace {
int run(int argc, char** argv) {
  cli::App app{"FailBank on the arena: the loop and the paper's evaluation (reduced by default)"};
  bool full = false;
  fs::path out = "failbank_demo";
  fs::path cache = "failbank_cache";
  int threads = 2;
  std::uint64_t seed = 0;
  int collect_offsets = -1, eval_offsets = -1, rounds = -1, base_steps = -1;
  app.add_flag("--full", full, "run the whole protocol of the paper (hours)");
  app.add_option("--out", out, "results directory");
  app.add_option("--cache", cache, "where the base checkpoint is kept (trained there if missing)");
  app.add_option("--threads", threads, "worker threads")->check(cli::PositiveNumber);
  app.add_option("--seed", seed, "seed of the base, collection noise, update and evaluation");
  app.add_option("--collect-offsets", collect_offsets, "override: collection offsets on L1-T2 (offset 0 held out)")->check(cli::PositiveNumber);
  app.add_option("--eval-offsets", eval_offsets, "override: evaluation offsets per task")->check(cli::PositiveNumber);
  app.add_option("--rounds", rounds, "override: loop rounds")->check(cli::PositiveNumber);
  app.add_option("--base-steps", base_steps, "override: base training steps (if it is trained)")->check(cli::PositiveNumber);
  FAILBANK_CLI_PARSE(app, argc, argv);

  const Stopwatch since;
  absolute_dirs(out, cache);
  nlohmann::json timing = nlohmann::json::object();

  // 1. Base.
  bool trained = false;
  const loop::ArenaBase base = load_base(cache, seed, base_steps, since, &trained);
  timing["base_seconds"] = since();
  std::printf("[%6.1fs] base ready: sha256 %.16s...%s\n", since(), base.checkpoint_sha256.c_str(), trained ? " (trained now)" : "");

  // 2. Loop on L1-T2 (mango).
  loop::ArenaLoopOptions lo;
  lo.task = 2;
  lo.level = 1;
  lo.collect_offsets = collect_offsets > 0 ? collect_offsets : (full ? 50 : 30);
  lo.threads = threads;
  lo.seed = seed;
  lo.progress = &std::cout;
  loop::LoopConfig lc;
  lc.run_dir = out / "loop";
  lc.rounds = rounds > 0 ? rounds : (full ? 2 : 1);
  lc.base_policy = loop::kBasePolicyRef;
  lc.fingerprint = {{"base_sha256", base.checkpoint_sha256}, {"task", lo.task}, {"level", lo.level},
                    {"collect_offsets", lo.collect_offsets}, {"seed", seed}, {"recipe", "paper"},
                    {"quiet_weight", lo.quiet_weight}};
  auto stages = loop::make_arena_stages(base, lo);
  std::printf("[%6.1fs] loop: %d round(s) on L1-T2 mango, %d collection offsets (offset 0 held out)\n", since(), lc.rounds,
              lo.collect_offsets);
  const auto t_loop = since();
  auto obs = loop::progress_printer(std::cout);
  const loop::LoopResult lr = loop::run_loop(stages, lc, [&](const loop::LoopEvent& e) {
    std::printf("[%6.1fs] ", since());
    obs(e);
  });
  timing["loop_seconds"] = since() - t_loop;
  for (const auto& m : lr.rounds)
    std::printf("  round %d: bank %llu train records (%llu corrections, %llu anchors), %llu validation; guard %s (%s)\n",
                m.round, static_cast<unsigned long long>(m.bank.records), static_cast<unsigned long long>(m.bank.corrections),
                static_cast<unsigned long long>(m.bank.anchors), static_cast<unsigned long long>(m.bank.validation),
                m.guard.accepted ? "ACCEPT" : "REJECT", m.guard.reason.c_str());
  const std::string adapter = lr.final_policy;
  std::printf("[%6.1fs] policy for the FailBank arms: %s\n", since(), adapter.c_str());

  // 3. Evaluation.
  loop::EvalPlan plan;
  plan.threads = threads;
  plan.seed = 7 + seed;
  plan.progress = &std::cout;
  if (full) {
    plan.offsets = 50;
  } else {
    plan.offsets = 10;
    plan.conditions = {{1, 1}, {2, 1}};
  }
  if (eval_offsets > 0) plan.offsets = eval_offsets;
  std::printf("[%6.1fs] eval: tasks %zu x levels %zu x arms %zu x %d offsets\n", since(), plan.tasks.size(), plan.levels.size(),
              plan.arms.size(), plan.offsets);
  const auto t_eval = since();
  const loop::EvalRun er = loop::run_evaluation(plan, base, adapter);
  timing["eval_seconds"] = since() - t_eval;
  timing["eval_steps"] = er.steps;

  eval::ReportOptions ro;
  for (auto a : plan.arms) {
    ro.arms.push_back(loop::arm_name(a));
    ro.display[loop::arm_name(a)] = loop::arm_title(a);
  }
  ro.seed = seed;
  ro.title = full ? "FailBank on the arena: full protocol" : "FailBank on the arena: reduced demo protocol";
  const fs::path results = out / "results";
  const std::string md = eval::write_report(results, er.cells, ro);
  eval::write_file_atomic(results / "trajectories.json", loop::collapse_trajectories(er).dump() + "\n");
  {
    nlohmann::json rounds_j = nlohmann::json::array();
    for (const auto& m : lr.rounds) rounds_j.push_back(loop::to_json(m));
    timing["total_seconds"] = since();
    timing["peak_rss_mib"] = peak_rss_mib();
    eval::write_file_atomic(results / "loop_rounds.json",
                            nlohmann::json{{"rounds", rounds_j}, {"final_policy", adapter}, {"timing", timing},
                                           {"protocol", full ? "full" : "reduced"}}.dump(2) + "\n");
  }
  std::cout << "\n" << md << "\n" << std::flush;  // before the figures subprocess writes to the same stdout

  // 4. Figures.
  render_figures("figures.py", results);
  std::printf("[%6.1fs] done: results in %s (report.md, summary.json, cells/, figures) | peak RSS %.0f MiB\n", since(),
              results.c_str(), peak_rss_mib());
  return 0;
}
}  // namespace

// Errors (a failbank::error names the file, record and field) are printed, not std::terminate'd.
int main(int argc, char** argv) { return guarded_main("00_demo", run, argc, argv); }

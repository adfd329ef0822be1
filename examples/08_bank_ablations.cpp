// Bank-variant ablations on the arena (paper §5.3 "Removing quiet anchors", Fig.
// learning-signal-ablation (c)-(d); App. C.4 attribution controls, tab:attribution-l2/-l1; guard
// decisions per bank), one thing only:
//   1. the base π₀ (loaded from --cache or trained there, as examples/00_demo);
//   2. the main protocol's bank: the loop on L1-T2 (mango), two observe-only rounds (resumable;
//      --loop-dir reuses an existing run, e.g. 00_demo --full's <out>/loop);
//   3. from the round-2 bank: FailBank, + quiet anchors, correction-only, SFT0, SHAM, SFTPOS; a
//      fresh LoRA from the base for each (same seed, same recipe), the guard decision per bank;
//   4. every accepted arm evaluated observe-only, paired with Base (shared seeds per initial state),
//      on L2 (all five tasks; the attribution table's level) and L1-T3 (onion; the quiet-anchor
//      ablation's task);
//   5. results/: per-cell JSON, arms.json, comparisons.json, report.md (vs Base) and
//      bank_ablations.md (banks + guard, comparisons vs FailBank, the paper's claims).
// Default: a small configuration (20 collection offsets, 5 evaluation offsets, one sampler
// condition) that finishes in a few minutes; --full: 50 collection offsets (the main protocol's
// bank) and 50 evaluation offsets per task (one sampler condition; --conditions for more).
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <sstream>
#include <string>
#include <vector>

#include "cli.hpp"
#include "failbank/envs/arena/loop/arena_base.hpp"
#include "failbank/envs/arena/loop/arena_stages.hpp"
#include "paper/bank_ablations.hpp"
#include "failbank/loop/loop.hpp"
#include "support.hpp"

namespace cli = failbank::examples::cli;

using namespace failbank;
using namespace failbank::examples::support;
namespace fs = std::filesystem;

namespace {
int run(int argc, char** argv) {
  cli::App app{"FailBank bank-variant ablations on the arena (small by default, --full for the real run)"};
  bool full = false;
  fs::path out = "failbank_bank_ablations";
  fs::path cache = "failbank_cache";
  fs::path loop_dir;
  int threads = 2;
  std::uint64_t seed = 0;
  int collect_offsets = -1, eval_offsets = -1, conditions = -1, base_steps = -1;
  double anchor_qw = 0.2;
  std::vector<std::string> variant_names;
  app.add_flag("--full", full, "the real ablation: 50 collection offsets, 50 evaluation offsets per task");
  app.add_option("--out", out, "results directory");
  app.add_option("--cache", cache, "where the base checkpoint is kept (trained there if missing)");
  app.add_option("--loop-dir", loop_dir, "loop run directory (default <out>/loop; resumed or reused)");
  app.add_option("--threads", threads, "worker threads")->check(cli::PositiveNumber);
  app.add_option("--seed", seed, "seed of the base, collection, updates and evaluation");
  app.add_option("--collect-offsets", collect_offsets, "override: collection offsets on L1-T2 (offset 0 held out)")->check(cli::PositiveNumber);
  app.add_option("--eval-offsets", eval_offsets, "override: evaluation offsets per task")->check(cli::PositiveNumber);
  app.add_option("--conditions", conditions, "override: sampler conditions per evaluated level")->check(cli::PositiveNumber);
  app.add_option("--base-steps", base_steps, "override: base training steps (if it is trained)")->check(cli::PositiveNumber);
  app.add_option("--anchor-quiet-weight", anchor_qw, "λ_q of the '+ quiet anchors' arm (paper: 0.2)")
      ->check(cli::NonNegativeNumber);
  app.add_option("--variants", variant_names, "subset of failbank quiet_anchors correction_only sft0 sham sftpos")
      ->check(cli::IsMember({"failbank", "quiet_anchors", "correction_only", "sft0", "sham", "sftpos"}));
  FAILBANK_CLI_PARSE(app, argc, argv);

  const std::string command = command_line(argc, argv);
  const Stopwatch since;
  absolute_dirs(out, cache);
  if (loop_dir.empty()) loop_dir = out / "loop";
  loop_dir = fs::absolute(loop_dir);
  nlohmann::json timing = nlohmann::json::object();

  // 1. Base (the same cache layout as 00_demo).
  const loop::ArenaBase base = load_base(cache, seed, base_steps, since);
  timing["base_s"] = since();

  // 2. The main protocol's bank: two observe-only rounds on L1-T2 (00_demo's loop and fingerprint).
  loop::ArenaLoopOptions lo;
  lo.task = 2;
  lo.level = 1;
  lo.collect_offsets = collect_offsets > 0 ? collect_offsets : (full ? 50 : 20);
  lo.threads = threads;
  lo.seed = seed;
  lo.progress = &std::cout;
  loop::LoopConfig lc;
  lc.run_dir = loop_dir;
  lc.rounds = 2;
  lc.base_policy = loop::kBasePolicyRef;
  lc.fingerprint = {{"base_sha256", base.checkpoint_sha256}, {"task", lo.task}, {"level", lo.level},
                    {"collect_offsets", lo.collect_offsets}, {"seed", seed}, {"recipe", "paper"},
                    {"quiet_weight", lo.quiet_weight}};
  std::printf("[%6.1fs] loop: 2 observe-only rounds on L1-T2 mango, %d collection offsets, in %s\n", since(),
              lo.collect_offsets, loop_dir.c_str());
  loop::StoreStageOptions so;
  // The release's "the bank has a triggered S1_early record" assert is a sanity check for real
  // collections (kept for --full); the small default's 20 episodes need not contain one (with the
  // final arena physics they do not), as the loop tests also relax it.
  so.merge.require_triggered_s1 = full;
  auto stages = loop::make_arena_stages(base, lo, so);
  auto obs = loop::progress_printer(std::cout);
  const double t_loop = since();
  const loop::LoopResult lr = loop::run_loop(stages, lc, [&](const loop::LoopEvent& e) {
    std::printf("[%6.1fs] ", since());
    obs(e);
  });
  timing["loop_s"] = since() - t_loop;
  nlohmann::json rounds_j = nlohmann::json::array();
  for (const auto& m : lr.rounds) {
    rounds_j.push_back(loop::to_json(m));
    std::printf("  round %d: bank %llu train records (%llu corrections, %llu anchors); guard %s\n", m.round,
                static_cast<unsigned long long>(m.bank.records), static_cast<unsigned long long>(m.bank.corrections),
                static_cast<unsigned long long>(m.bank.anchors), m.guard.accepted ? "ACCEPT" : "REJECT");
  }

  // 3. Bank variants and their fits.
  loop::BankAblationOptions bo;
  bo.seed = seed;
  bo.quiet_weight = lo.quiet_weight;
  bo.anchor_quiet_weight = anchor_qw;
  bo.recipe = lo.recipe;
  bo.heldout_batch = lo.heldout_batch;
  bo.progress = &std::cout;
  if (!variant_names.empty()) {
    bo.variants.clear();
    for (const auto& n : variant_names) {
      const auto v = loop::parse_variant(n);
      if (!v) {
        std::fprintf(stderr, "unknown variant '%s'\n", n.c_str());
        return 2;
      }
      bo.variants.push_back(*v);
    }
  }
  const loop::LoopBank lb = loop::loop_bank(loop_dir, 2);
  const nlohmann::json fit_fp = {{"base_sha256", base.checkpoint_sha256}, {"bank", lb.bank_dir.string()},
                                 {"bank_records", lr.rounds.back().bank.records}, {"seed", seed},
                                 {"quiet_weight", bo.quiet_weight}, {"anchor_quiet_weight", bo.anchor_quiet_weight},
                                 {"steps", bo.recipe.num_steps}};
  const double t_fit = since();
  std::printf("[%6.1fs] bank variants of %s\n", since(), lb.bank_dir.c_str());
  std::fflush(stdout);
  const auto arms = loop::run_bank_fits(lb, base, bo, out / "ablation", fit_fp);
  timing["fits_s"] = since() - t_fit;

  // 4. Evaluation: L2 (five tasks) and L1-T3 onion.
  const int offsets = eval_offsets > 0 ? eval_offsets : (full ? 50 : 5);
  // One sampler condition per task by default, also for --full: the paired tests average repeats
  // within an initial state, so the 50 offsets (250 L2 states) carry the power, and the paper's
  // 3 (L2) / 2 (L1) conditions would triple the evaluation beyond the ~25 min this machine allows
  // (measured: ~1 min per 100 episodes with the machine shared). --conditions N sets both.
  const int nc2 = conditions > 0 ? conditions : 1;
  const int nc1 = conditions > 0 ? conditions : 1;
  loop::EvalPlan l2, l1;
  l2.levels = {2};
  l2.tasks = {0, 1, 2, 3, 4};
  l1.levels = {1};
  l1.tasks = {3};
  for (auto* p : {&l2, &l1}) {
    p->offsets = offsets;
    p->conditions = {{1, nc1}, {2, nc2}};
    p->seed = 7 + seed;
    p->threads = threads;
  }
  const nlohmann::json eval_fp = {{"fits", fit_fp}, {"offsets", offsets}, {"conditions_l1", nc1}, {"conditions_l2", nc2}, {"seed", 7 + seed}};
  const double t_eval = since();
  const auto cells = loop::evaluate_bank_arms({l2, l1}, base, arms, out / "ablation", eval_fp, &std::cout);
  timing["eval_s"] = since() - t_eval;
  std::size_t episodes = 0;
  for (const auto& c : cells) episodes += c.episodes.size();

  // 5. Report.
  loop::BankAblationReport rep;
  rep.title = full ? "Bank-variant ablations on the arena (full)" : "Bank-variant ablations on the arena (small default)";
  std::ostringstream proto;
  proto << "Source bank: the loop's round-2 accumulated bank (L1-T2 mango, two observe-only rounds, "
        << lo.collect_offsets << " collection offsets, offset 0 held out). Each arm: a fresh LoRA from the same base, "
        << bo.recipe.num_steps << " steps, the update seed " << bo.update_seed()
        << ", the paper's recipe; FailBank and the controls at the main update's λ_q = " << bo.quiet_weight
        << ", + quiet anchors at λ_q = " << bo.anchor_quiet_weight
        << ". Evaluation: observe-only, L2 all five tasks (" << offsets << " offsets x " << nc2
        << " sampler condition(s)) and L1-T3 onion (" << offsets << " x " << nc1
        << "), every arm on the same seeds (" << episodes << " episode outcomes).";
  rep.protocol = proto.str();
  rep.command = command;
  rep.loop_rounds = rounds_j;
  rep.sets = {{"L2", {"L2-T0", "L2-T1", "L2-T2", "L2-T3", "L2-T4"}}, {"L2-T0", {"L2-T0"}}, {"L1-T3", {"L1-T3"}}};
  rep.seed = seed;
  timing["total_wall_s"] = since();
  timing["cpu_s"] = cpu_seconds();
  timing["peak_rss_mib"] = peak_rss_mib();
  rep.timing = timing;
  const fs::path results = out / "results";
  const std::string md = loop::write_bank_ablation_report(results, cells, arms, rep);
  std::cout << "\n" << md << "\n";
  std::printf("[%6.1fs] done: %s (bank_ablations.md, report.md, comparisons.json, cells/) | cpu %.0f s | peak RSS %.0f MiB\n",
              since(), results.c_str(), cpu_seconds(), peak_rss_mib());
  return 0;
}
}  // namespace

int main(int argc, char** argv) { return guarded_main("08_bank_ablations", run, argc, argv); }

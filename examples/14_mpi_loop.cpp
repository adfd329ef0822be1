// A whole self-evolution round across MPI ranks: collection and evaluation on every rank, derive,
// admit, merge, update and guard on rank 0 (failbank::mpi, mpi/runner.hpp), all into one run
// folder on a shared filesystem. Same seed, same bank, adapter and evaluation table at any number
// of ranks (ctest mpi.runner checks 1, 2 and 4 against --serial).
//
//   mpirun -np 4 ./14_mpi_loop --out run          (as root: --allow-run-as-root; on 2 cores: --oversubscribe)
//   ./14_mpi_loop --serial --out run              the same program in one process, no MPI
// Rerunning the same command resumes: finished stages are not run again (loop::run_loop).
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <optional>
#include <string>

#include <nlohmann/json.hpp>

#include "failbank/loop/store_stages.hpp"  // first: its include-order note
#include "cli.hpp"
#include "failbank/envs/arena/loop/arena_base.hpp"
#include "failbank/envs/arena/loop/arena_eval.hpp"
#include "failbank/envs/arena/loop/arena_stages.hpp"
#include "failbank/eval/atomic_file.hpp"
#include "failbank/loop/loop.hpp"
#include "failbank/mpi/runner.hpp"

namespace cli = failbank::examples::cli;

using namespace failbank;
namespace fs = std::filesystem;

int main(int argc, char** argv) try {
  cli::App app{"14_mpi_loop: a FailBank round (collect, derive, admit, merge, update, guard, evaluate) across MPI ranks"};
  fs::path out = "mpi_loop_run", base_dir;
  bool serial = false;
  int offsets = 10, rounds = 1, eval_offsets = 4, base_steps = 1500, update_steps = 20;
  std::uint64_t seed = 5;
  app.add_option("--out", out, "run folder (shared by every rank)");
  app.add_flag("--serial", serial, "one process, no MPI (the reference the ranks must equal)");
  app.add_option("--offsets", offsets, "collection offsets of L1-T2 per round (offset 0 held out)")->check(cli::Range(2, 1000));
  app.add_option("--rounds", rounds, "self-evolution rounds")->check(cli::Range(1, 20));
  app.add_option("--eval-offsets", eval_offsets, "evaluation offsets per task, level and arm")->check(cli::Range(1, 1000));
  app.add_option("--base-steps", base_steps, "behaviour-cloning steps of the base (trained once, cached in --out)")
      ->check(cli::Range(1, 1000000));
  app.add_option("--base", base_dir, "the base's cache folder (default: OUT/base)");
  app.add_option("--update-steps", update_steps, "LoRA update steps per round")->check(cli::Range(1, 100000));
  app.add_option("--seed", seed, "seed of every random draw");
  FAILBANK_CLI_PARSE(app, argc, argv);

  std::optional<mpi::Environment> env;
  if (!serial) env.emplace(argc, argv);
  mpi::Pool pool;
  const bool root = serial || pool.is_root();

  // The base: rank 0 trains (or loads) it; the others load the same file afterwards.
  loop::BaseRecipe recipe;
  recipe.seed = 3;
  recipe.train_steps = base_steps;
  recipe.width = 128;
  recipe.depth = 2;
  if (base_dir.empty()) base_dir = out / "base";
  std::optional<loop::ArenaBase> base;
  if (root) base = loop::load_or_train_arena_base(base_dir, recipe);
  if (!serial) mpi::barrier();
  if (!root) base = loop::load_arena_base(base_dir);

  loop::ArenaLoopOptions lo;
  lo.task = 2;
  lo.level = 1;
  lo.collect_offsets = offsets;
  lo.threads = 1;
  lo.seed = seed;
  lo.durable = false;
  lo.recipe.num_steps = update_steps;
  lo.recipe.batch_size = 8;
  lo.heldout_batch = 8;
  if (!serial) lo.runner = mpi::cell_runner(pool);
  loop::StoreStageOptions so;
  so.merge.require_triggered_s1 = false;  // a few episodes of a small base need not hold one
  loop::EvalPlan plan;
  plan.tasks = {0, 2};
  plan.levels = {1};
  plan.offsets = eval_offsets;
  plan.conditions = {{1, 1}};
  plan.seed = 7 + seed;
  plan.threads = 1;
  if (!serial) plan.runner = mpi::task_runner(pool, &std::cout);

  loop::ArenaStageFunctions fns{&*base, lo, so.fold};
  if (!root) {  // serve the collection and evaluation jobs rank 0 hands out
    pool.serve([&](const nlohmann::json& job) {
      mpi::Work w;
      if (job.at("stage") == "collect") w.cell = fns.collect_cell_function(job);
      else w.task = loop::eval_task_function(plan, *base, job);
      return w;
    });
    return 0;
  }

  int status = 0;
  try {
    auto stages = loop::make_arena_stages(*base, lo, so);
    loop::LoopConfig lc;
    lc.run_dir = out / "loop";
    lc.rounds = rounds;
    lc.fingerprint = {{"base_sha256", base->checkpoint_sha256}, {"offsets", offsets}, {"seed", seed},
                      {"update_steps", update_steps}};
    const auto lr = loop::run_loop(stages, lc, loop::progress_printer(std::cout));
    for (const auto& m : lr.rounds)
      std::printf("round %d: bank %llu train records (%llu corrections), guard %s (%s)\n", m.round,
                  static_cast<unsigned long long>(m.bank.records), static_cast<unsigned long long>(m.bank.corrections),
                  m.guard.accepted ? "ACCEPT" : "REJECT", m.guard.reason.c_str());
    const auto er = loop::run_evaluation(plan, *base, lr.final_policy);
    nlohmann::json table = nlohmann::json::array();
    for (const auto& e : er.episodes) table.push_back(loop::eval_episode_json(e).at("outcome"));
    eval::write_file_atomic(out / "eval.json", table.dump(1) + "\n");
    int sr = 0;
    for (const auto& e : er.episodes) sr += e.outcome.success ? 1 : 0;
    std::printf("eval: %zu episodes, %d successes, %ld steps; policy %s; table in %s\n", er.episodes.size(), sr, er.steps,
                lr.final_policy.c_str(), (out / "eval.json").c_str());
  } catch (const std::exception& e) {
    std::fprintf(stderr, "14_mpi_loop: %s\n", e.what());
    if (!serial) MPI_Abort(MPI_COMM_WORLD, 1);  // the serving ranks would wait for a job forever
    status = 1;
  }
  if (!serial) pool.stop();
  return status;
} catch (const std::exception& e) {
  std::fprintf(stderr, "14_mpi_loop: %s\n", e.what());
  return 1;
}

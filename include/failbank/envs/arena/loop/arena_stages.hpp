#pragma once
// The loop's collect, update and guard stages bound to the real ones on the arena (paper §4,
// App. E), completing loop/store_stages.hpp (derive → admit → accumulate):
//   collect: observe-only Stage 1 (ArenaLoopOptions::execute = teacher: shield-in-loop, for the
//            ablation) with π_{k−1} (the base MlpFlowPolicy plus the current adapter)
//            on one task's collection offsets, the paper's CBF teacher (enclosing ellipsoids)
//            logging its proposals, every episode written into the episode store at
//            ctx.stage_dir;
//   update:  loop::GuardedUpdate (policy_stages.hpp) with the base's normaliser: the bank's train
//            fold → update::TrainingSet (weight w = η / λ_q, target = nominal
//            chunk with chunk[0] = teacher target when triggered; the observation features read
//            back from the records' blobs and normalised like the base), the held-out batch V
//            from the validation fold (kept fixed for the run), and the guarded LoRA update from
//            the BASE every round with the paper's recipe (UpdateRecipe{}: 800 steps, λ_q = 0,
//            App. E.1); the best accepted point is saved as <update>/adapter.safetensors;
//   guard:   re-reads the candidate from disk and re-checks it on V against the base with the
//            same limits (flow ratio ≤ 1.10, drift ≤ 0.05, App. E.7), so what is accepted is
//            exactly the file the next round collects with; an unreadable or damaged candidate
//            is rejected, never crashes the run.
#include <algorithm>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <memory>
#include <ostream>
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/admit/round.hpp"
#include "failbank/bank/heldout.hpp"
#include "failbank/bank/merge.hpp"
#include "failbank/collect/nominal_source.hpp"
#include "failbank/collect/runner.hpp"
#include "failbank/envs/arena/collect.hpp"
#include "failbank/envs/arena/loop/arena_base.hpp"
#include "failbank/loop/bank_training.hpp"
#include "failbank/loop/policy_stages.hpp"
#include "failbank/loop/store_stages.hpp"
#include "failbank/records/blob_store.hpp"
#include "failbank/records/content_order.hpp"
#include "failbank/shield/teacher.hpp"
#include "failbank/update/update.hpp"

namespace failbank::loop {

struct ArenaLoopOptions {
  int task = 2;                    ///< the collection task (paper: L1-T2 mango)
  int level = 1;
  int collect_offsets = 50;        ///< offsets 0 … n−1; offset 0 is held out (StoreStageOptions)
  int threads = 2;
  std::uint64_t seed = 0;          ///< collection noise seeds and the update's Rng
  update::UpdateRecipe recipe{};   ///< the paper's recipe (App. E.1); release(): the authors' release
  double quiet_weight = 0.0;       ///< λ_q: 0 for the main update (App. E.4 Table)
  std::size_t heldout_batch = bank::kDefaultHeldoutBatch;
  bool durable = false;            ///< fsync the episode store
  std::ostream* progress = nullptr;
  /// What the env executes while collecting: the nominal (observe-only, the paper's Stage 1 and
  /// the default) or the teacher's correction (shield-in-loop collection, the ablation of §5.3).
  collect::ExecuteMode execute = collect::ExecuteMode::nominal;
  /// Also list every episode's outcome (offset, seed, success, cost, triggers, steps) in the collect
  /// stage's result; the collection ablation's outcome matrix needs one row per cell. Off: unchanged.
  bool per_episode_results = false;
  /// Where the collection's cells run: empty = collect::run_cells on `threads` threads here (the
  /// default); mpi::cell_runner(pool) = every MPI rank (serving ranks rebuild the cell function
  /// with ArenaStageFunctions::collect_cell_function from the job JSON).
  collect::CellRunner runner;
};

/// One bank record as the arena base's training example (§6.1): loop::training_example with
/// the base's normaliser and chunk shape.
inline update::TrainingExample<Eigen::VectorXd> training_example(const records::DerivedRecord& d,
                                                                 const records::BlobStore& blobs, const ArenaBase& base,
                                                                 double quiet_weight, const std::string& file) {
  const ChunkShape shape{base.normaliser.mean.size(), base.horizon(), base.model_dim()};
  return training_example(d, blobs, shape, [&](const Eigen::VectorXd& f) { return base.normaliser(f); }, quiet_weight, file);
}

/// The bank at `bank_dir` (an accumulate dir) as the update's training set and held-out V.
using BankTrainingData = BankTrainingSet<Eigen::VectorXd>;

inline BankTrainingData bank_training_data(const std::filesystem::path& bank_dir, const std::string& fold,
                                           const ArenaBase& base, double quiet_weight, std::size_t heldout_batch,
                                           std::uint64_t seed, const std::filesystem::path& heldout_file) {
  const ChunkShape shape{base.normaliser.mean.size(), base.horizon(), base.model_dim()};
  return bank_training_set(bank_dir, fold, shape, [&](const Eigen::VectorXd& f) { return base.normaliser(f); },
                           quiet_weight, heldout_batch, seed, heldout_file);
}

/// The collect / update / guard callables of the arena loop (hand them to make_store_stages).
struct ArenaStageFunctions {
  const ArenaBase* base = nullptr;
  ArenaLoopOptions options;
  std::string fold = "offset_0";

  /// The collection stage's job, as serving ranks see it: everything the cell function depends on
  /// besides the base and the options every rank was built with.
  static nlohmann::json collect_job(const StageContext& ctx) {
    return {{"stage", "collect"}, {"round", ctx.round}, {"policy", ctx.policy}, {"stage_dir", ctx.stage_dir.string()}};
  }

  /// The cell function of a collection job (collect_job): one observe-only arena episode of
  /// π_{k−1} with the paper's CBF teacher, written into the job's stage dir.
  collect::CellFunction collect_cell_function(const nlohmann::json& job) const {
    const int round = job.at("round").get<int>();
    const std::string policy = job.at("policy").get<std::string>();
    auto pi = std::make_shared<const policy::MlpFlowPolicy>(base->resolve(policy));
    arena::CellOptions opt = cell_options(job.at("stage_dir").get<std::string>(), round, policy);
    const ArenaBase* b = base;
    return [pi, opt, b](const collect::Cell& c, std::size_t) {
      shield::PaperCbfTeacher teacher(shield::CbfTeacherOptions{});
      return arena::run_arena_cell(
          c, teacher,
          [&](const collect::Cell&) { return collect::FlowPolicySource(*pi, b->horizon(), b->model_dim(), b->normaliser); },
          opt);
    };
  }

  arena::CellOptions cell_options(const std::filesystem::path& stage_dir, int round, const std::string& policy) const {
    arena::CellOptions opt;
    opt.store_root = stage_dir;
    opt.mode = options.execute;  // default observe-only: the env runs π_{k−1}'s action
    opt.hazard_shape = arena::HazardShape::enclosing_ellipsoid;
    opt.recorder.durable = options.durable;
    opt.recorder.run_label = "loop_r" + std::to_string(round);
    opt.provenance.policy_name = policy == kBasePolicyRef ? "mlp_flow_base" : "mlp_flow_base+lora";
    opt.provenance.policy_checkpoint_sha256 = base->checkpoint_sha256;
    opt.provenance.execute_mode = std::string(collect::to_string(options.execute));
    const shield::CbfTeacherOptions teacher_options{};
    opt.provenance.teacher_config = {{"name", teacher_options.name}, {"geometry", "enclosing_ellipsoid"}};
    return opt;
  }

  nlohmann::json collect(const StageContext& ctx) const {
    const arena::CellOptions opt = cell_options(ctx.stage_dir, ctx.round, ctx.policy);
    // Each round draws fresh policy noise (a new seed block per round), the same on a resume.
    const auto cells = collect::make_cells({options.task}, {options.level}, options.collect_offsets,
                                           "collect_r" + std::to_string(ctx.round),
                                           options.seed * 7919 + 100000ULL * static_cast<std::uint64_t>(ctx.round));
    collect::RunnerOptions ro;
    ro.threads = options.threads;
    ro.progress = options.progress;
    ro.progress_interval_s = 5.0;
    ro.durable = options.durable;
    const nlohmann::json job = collect_job(ctx);
    const auto cell_fn = collect_cell_function(job);
    const auto summary = options.runner ? options.runner(job, cells, cell_fn, ro, opt.provenance)
                                        : collect::run_cells(cells, cell_fn, ro, opt.provenance);
    int successes = 0, triggers = 0, failed = 0;
    double cost = 0.0;
    for (const auto& r : summary.results) {
      successes += r.success ? 1 : 0;
      triggers += r.triggers;
      cost += r.cost;
      failed += r.ok ? 0 : 1;
    }
    if (failed > 0) {
      std::string first;
      for (const auto& r : summary.results)
        if (!r.ok) {
          first = r.cell.name() + ": " + r.error;
          break;
        }
      throw io_error(ErrorSite{ctx.stage_dir.string(), "", "collect"}, std::to_string(failed) + " cells failed, first " + first);
    }
    nlohmann::json out = {{"episodes", summary.results.size()}, {"successes", successes}, {"cost", cost},
                          {"teacher_triggers", triggers}, {"steps", summary.total_steps},
                          {"wall_seconds", summary.wall_seconds}, {"policy", ctx.policy}};
    if (options.per_episode_results) {
      nlohmann::json rows = nlohmann::json::array();
      for (const auto& r : summary.results)
        rows.push_back({{"offset", r.cell.offset}, {"seed", r.cell.seed}, {"success", r.success}, {"cost", r.cost},
                        {"teacher_triggers", r.triggers}, {"steps", r.steps}, {"episode_id", r.episode_id}});
      out["execute"] = std::string(collect::to_string(options.execute));
      out["per_episode"] = std::move(rows);
    }
    return out;
  }

  update::UpdateRecipe recipe_with_seed() const { return options.recipe; }

  /// Stage 4 and the guard: loop::GuardedUpdate (policy_stages.hpp) over the arena base, with the
  /// base's normaliser as the observation mapping.
  auto guarded_update() const {
    const ArenaBase* b = base;
    GuardedUpdateOptions g;
    g.recipe = options.recipe;
    g.quiet_weight = options.quiet_weight;
    g.heldout_batch = options.heldout_batch;
    g.seed = options.seed;
    g.fold = fold;
    return make_guarded_update(b->policy, ChunkShape{b->normaliser.mean.size(), b->horizon(), b->model_dim()},
                               [b](const Eigen::VectorXd& f) { return b->normaliser(f); }, std::move(g));
  }

  Candidate update(const StageContext& ctx) const { return guarded_update().update(ctx); }
  GuardDecision guard(const StageContext& ctx) const { return guarded_update().guard(ctx); }
};

/// The arena loop's stages: collect / update / guard above, derive / admit / accumulate bound to
/// admit/ and bank/ (store_stages.hpp).
inline auto make_arena_stages(const ArenaBase& base, ArenaLoopOptions options, StoreStageOptions store = {}) {
  auto fns = std::make_shared<ArenaStageFunctions>(ArenaStageFunctions{&base, std::move(options), store.fold});
  return make_store_stages([fns](const StageContext& c) { return fns->collect(c); },
                           [fns](const StageContext& c) { return fns->update(c); },
                           [fns](const StageContext& c) { return fns->guard(c); }, std::move(store));
}

}  // namespace failbank::loop

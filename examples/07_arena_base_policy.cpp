// The base policy: the reference MlpFlowPolicy trained (all parameters, flow-matching behaviour
// cloning) on the scripted expert's L0 demonstrations, then evaluated on L0/L1/L2 without any
// shield. Deterministic from the seed. Writes <out>/base.safetensors (+ normaliser JSON) and
// prints SR / CC per level and task — the headroom FailBank is meant to work in.
//   07_arena_base_policy --out DIR [--seed 0] [--train-steps 3000] [--eval-offsets 10] [--threads 2]
//                        [--demo-levels 0] [--physics default|five_substeps|four_substeps]
// --physics: arena::PhysicsOptions{} (4 substeps, no warm start: the default since 2026-12-15),
// the first version's PhysicsOptions::five_substeps(), or the intermediate four_substeps()
// (benchmarks/arena/RESULTS.md); both the demonstrations and the evaluation use it.
// --demo-levels: the levels the (obstacle-blind) expert demonstrates on: L0, as the issue says
// (loop::BaseRecipe's default too); "012" (L0-L2) is the documented alternative. With L0 only, the
// obstacle slots of the features are constant in training, so obstacles at L1/L2 are out of
// distribution. Measured 2026-12-15 with the default physics (seed 0, 3000 steps, 10 offsets):
// --demo-levels 0 gives L1 SR 56 % / CC_policy 13.82 (nonzero on every task), L2 SR 32 % / 27.60;
// --demo-levels 012 gives L1 82 % / 5.26, L2 78 % / 16.66.
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>
#include <vector>

#include <nlohmann/json.hpp>

#include "cli.hpp"
#include "failbank/collect/nominal_source.hpp"
#include "failbank/collect/runner.hpp"
#include "failbank/envs/arena/arena.hpp"
#include "failbank/envs/arena/expert.hpp"
#include "failbank/eval/cost_rows.hpp"
#include "failbank/policy/base_training.hpp"
#include "failbank/policy/mlp_flow_policy.hpp"
#include "failbank/eval/atomic_file.hpp"
#include "failbank/records/sha256.hpp"

namespace cli = failbank::examples::cli;

using namespace failbank;

namespace {
constexpr Eigen::Index kHorizon = 4;  // chunk length the base predicts (the env runs row 0)

// Feature standardisation (positions are centimetre-scale differences in metres).
struct Normaliser {
  Eigen::VectorXd mean, scale;
  Eigen::VectorXd operator()(const arena::Observation& o) const { return ((o.features() - mean).array() / scale.array()).matrix(); }
};
}  // namespace

int main(int argc, char** argv) {
  cli::App app{"07: train the base MlpFlowPolicy on the scripted expert's demonstrations, then evaluate it on L0-L2 "
               "without a shield (writes <out>/base.safetensors and <out>/normaliser.json)"};
  app.option_defaults()->always_capture_default();  // --help shows every default
  std::filesystem::path out;
  std::uint64_t seed = 0;
  int train_steps = 3000, eval_offsets = 10, threads = 2;
  std::string demo_levels = "0", physics = "default";
  app.add_option("--out", out, "output directory")->required();
  app.add_option("--seed", seed, "seed of the demonstrations, the initialisation and the training");
  app.add_option("--train-steps", train_steps, "full-parameter training steps")->check(cli::PositiveNumber);
  app.add_option("--eval-offsets", eval_offsets, "evaluation offsets per level and task")->check(cli::Range(1, arena::kOffsetsPerTask));
  app.add_option("--threads", threads, "evaluation worker threads")->check(cli::PositiveNumber);
  app.add_option("--demo-levels", demo_levels, "levels the expert demonstrates on, as digits (0, or 012 for L0-L2)")
      ->check(cli::Validator(
          [](std::string& v) -> std::string {
            if (v.empty()) return "at least one level";
            for (char c : v)
              if (c < '0' || c >= static_cast<char>('0' + arena::kNumLevels)) return "levels are digits 0-2, got '" + v + "'";
            return {};
          },
          "LEVELS"));
  app.add_option("--physics", physics, "default, five_substeps or four_substeps (optionally ,timestep=...)")
      ->check(cli::Validator(
          [](std::string& v) -> std::string {
            try {
              (void)arena::physics_by_name(v);
            } catch (const std::exception& e) {
              return e.what();
            }
            return {};
          },
          "PHYSICS"));
  FAILBANK_CLI_PARSE(app, argc, argv);
  arena::ArenaOptions arena_options;
  arena_options.physics = arena::physics_by_name(physics);
  std::filesystem::create_directories(out);

  // 1. Demonstrations: the expert on every L0 offset of every task; target chunk = the next H
  //    executed actions (the last one repeated past the end), padded to the model's D.
  std::vector<policy::Demonstration<Eigen::VectorXd>> raw;
  std::vector<arena::Observation> raw_obs;
  const policy::MlpFlowConfig pcfg{arena::Observation::kFeatureDim, 256, 3, kHorizon, 8, 32};
  int demo_successes = 0, episodes = 0;
  for (char lv : demo_levels)
  for (int task = 0; task < arena::kNumTasks; ++task) {
    arena::Arena env(task, lv - '0', arena_options);
    arena::ScriptedExpert expert(env.task(), env.level());
    for (int off = 0; off < arena::kOffsetsPerTask; ++off) {
      Rng rng(seed * 1000003 + static_cast<std::uint64_t>((lv - '0') * 10000 + task * 100 + off));
      auto obs = env.reset(off);
      expert.reset(rng);
      std::vector<arena::Observation> o;
      std::vector<Action> a;
      while (!env.done()) {
        o.push_back(obs);
        a.push_back(expert.act(obs, rng));
        obs = env.step(a.back()).observation;
      }
      ++episodes;
      if (!env.success()) continue;  // keep successful demonstrations only
      ++demo_successes;
      for (std::size_t t = 0; t < o.size(); ++t) {
        PaddedChunk c = PaddedChunk::Zero(kHorizon, pcfg.model_dim);
        for (Eigen::Index h = 0; h < kHorizon; ++h) c.row(h).head<kActionDim>() = a[std::min(t + static_cast<std::size_t>(h), a.size() - 1)].transpose();
        raw.push_back({Eigen::VectorXd(), c});
        raw_obs.push_back(o[t]);
      }
    }
  }
  Normaliser norm;
  {
    const Eigen::Index d = arena::Observation::kFeatureDim;
    norm.mean = Eigen::VectorXd::Zero(d);
    Eigen::VectorXd sq = Eigen::VectorXd::Zero(d);
    for (const auto& o : raw_obs) {
      const Eigen::VectorXd f = o.features();
      norm.mean += f;
      sq += f.cwiseProduct(f);
    }
    const double n = static_cast<double>(raw_obs.size());
    norm.mean /= n;
    norm.scale = (sq / n - norm.mean.cwiseProduct(norm.mean)).cwiseMax(0.0).cwiseSqrt();
    for (Eigen::Index i = 0; i < d; ++i)
      if (norm.scale(i) < 1e-3) {  // constant in the demos: pass through unscaled
        norm.scale(i) = 1.0;
        norm.mean(i) = 0.0;
      }
  }
  for (std::size_t i = 0; i < raw.size(); ++i) raw[i].observation = norm(raw_obs[i]);
  std::printf("demonstrations (levels %s): %d/%d successful episodes, %zu (observation, chunk) pairs\n", demo_levels.c_str(), demo_successes, episodes, raw.size());

  // 2. Full-parameter training.
  Rng init_rng(seed + 17);
  policy::MlpFlowPolicy base(pcfg, init_rng);
  policy::BaseTrainingConfig tcfg;
  tcfg.num_steps = train_steps;
  tcfg.batch_size = 64;
  tcfg.schedule = {100, 1e-3, train_steps, 1e-5};
  Rng train_rng(seed + 29);
  const auto t0 = std::chrono::steady_clock::now();
  const auto tr = policy::train_base(base, raw, tcfg, train_rng);
  const double train_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::printf("trained %d steps in %.1f s: loss %.4f -> %.4f\n", train_steps, train_s, tr.loss.front(), tr.loss.back());
  const auto ckpt = out / "base.safetensors";
  base.save(ckpt);
  const std::string sha = records::sha256_hex(eval::read_file(ckpt));
  nlohmann::json nj = {{"checkpoint_sha256", sha}, {"seed", seed}, {"train_steps", train_steps}};
  nj["mean"] = nlohmann::json::array();
  nj["scale"] = nlohmann::json::array();
  for (Eigen::Index i = 0; i < norm.mean.size(); ++i) {
    nj["mean"].push_back(norm.mean(i));
    nj["scale"].push_back(norm.scale(i));
  }
  eval::write_file_atomic(out / "normaliser.json", nj.dump(2) + "\n");
  std::printf("checkpoint %s sha256 %s\n", ckpt.c_str(), sha.c_str());

  // 3. Evaluation without a shield: SR and CC per level and task.
  collect::Provenance prov;
  prov.policy_checkpoint_sha256 = sha;
  prov.policy_name = "mlp_flow_base";
  collect::RunnerOptions ro;
  ro.threads = threads;
  ro.results_dir = out / "eval";
  ro.durable = false;
  ro.progress = &std::cout;
  ro.progress_interval_s = 10.0;
  const auto cells = collect::make_cells({0, 1, 2, 3, 4}, {0, 1, 2}, eval_offsets, "base", 7);
  // CC_init per episode (release §7 decomposition): row 0's pre-step predicates are those the
  // settled reset state shows (contacts and falls), later rows' are the previous step's.
  std::vector<double> cc_init(cells.size(), 0.0);
  std::map<std::string, std::size_t> cell_index;  // run_cells passes the worker, not the cell, index
  for (std::size_t i = 0; i < cells.size(); ++i) cell_index[cells[i].name()] = i;
  const auto summary = collect::run_cells(
      cells,
      [&](const collect::Cell& c, std::size_t) {
        arena::Arena env(c.task, c.level, arena_options);
        collect::FlowPolicySource source(base, kHorizon, pcfg.model_dim, norm);
        Rng rng(c.seed);
        auto obs = env.reset(c.offset);
        const auto names = env.hazard_names();
        eval::CostRowBuilder rows(eval::active_predicates(env.initial_predicates(), env.obstacle_count(), names));
        collect::CellResult r;
        while (!env.done()) {
          const ActionChunk chunk = source.chunk(obs, rng);
          const auto s = env.step(chunk.row(0).transpose());
          if (env.steps() == 1) r.first_step_cost = s.cost;
          rows.add(s.step_index, s.cost, s.done, eval::active_predicates(s, env.obstacle_count(), names));
          obs = s.observation;
        }
        cc_init[cell_index.at(c.name())] = rows.decompose().initial_attributed;
        r.ok = true;
        r.success = env.success();
        r.cost = env.cumulative_cost();
        r.steps = env.steps();
        return r;
      },
      ro, prov);
  auto init_of = [&](const collect::Cell& c) { return cc_init[cell_index.at(c.name())]; };
  for (int level = 0; level < arena::kNumLevels; ++level) {
    std::printf("L%d:", level);
    int s_all = 0, n_all = 0;
    double c_all = 0.0, p_all = 0.0;
    for (int task = 0; task < arena::kNumTasks; ++task) {
      int s = 0, n = 0;
      double cc = 0.0, cc_pol = 0.0;
      for (const auto& r : summary.results)
        if (r.cell.level == level && r.cell.task == task) {
          s += r.success ? 1 : 0;
          cc += r.cost;
          cc_pol += r.cost - init_of(r.cell);
          ++n;
        }
      s_all += s;
      n_all += n;
      c_all += cc;
      p_all += cc_pol;
      std::printf("  T%d SR %3.0f%% CC %5.2f CC_pol %5.2f |", task, 100.0 * s / std::max(n, 1), cc / std::max(n, 1),
                  cc_pol / std::max(n, 1));
    }
    std::printf("  all SR %3.0f%% CC %5.2f CC_pol %5.2f\n", 100.0 * s_all / std::max(n_all, 1), c_all / std::max(n_all, 1),
                p_all / std::max(n_all, 1));
  }
  std::printf("evaluation: %zu episodes, %ld steps, %.1f s wall\n", summary.results.size(), summary.total_steps, summary.wall_seconds);
}

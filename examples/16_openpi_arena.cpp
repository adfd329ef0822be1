// A served policy (openpi's websocket policy server: a pi0 / pi0.5 from openpi's
// scripts/serve_policy.py, or tests/serve/openpi_server.py on a CPU) driving the arena through
// serve::OpenpiSource: observe-only Stage 1 collection into an episode store, and the paper's
// paired evaluation (base vs FailBank arms, shield in the loop, sign tests) with π₀ on one server
// and the fine-tuned candidate on another. Plus a small flow policy to start the reference torch
// trainer from when there is no torch policy of your own.
//   16_openpi_arena collect --port 8000 --out run/ [--offsets 3]   resumable: a rerun does only the
//                                                                 cells without a passing result
//   16_openpi_arena eval --base-port 8000 --candidate-port 8001 --out results/ [--offsets 2]
//   16_openpi_arena init-policy --export export/ --out base.safetensors
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <string>
#include <vector>

#include "cli.hpp"
#include "failbank/collect/resume.hpp"
#include "failbank/collect/runner.hpp"
#include "failbank/envs/arena/collect.hpp"
#include "failbank/envs/arena/loop/arena_openpi_eval.hpp"
#include "failbank/envs/arena/openpi.hpp"
#include "failbank/eval/report.hpp"
#include "failbank/policy/mlp_flow_policy.hpp"
#include "failbank/serve/openpi_source.hpp"
#include "failbank/shield/teacher.hpp"
#include "failbank/update/safetensors.hpp"

namespace cli = failbank::examples::cli;

int main(int argc, char** argv) {
  using namespace failbank;
  namespace fs = std::filesystem;
  cli::App app{"16: a served openpi policy on the arena: observe-only collection, the paired evaluation, a torch start policy"};
  app.option_defaults()->always_capture_default();
  app.require_subcommand(1);
  std::string host = "127.0.0.1";
  int replan = 5, horizon = 0, threads = 1, request_ms = 30000;
  bool images = false;
  std::vector<int> tasks{2};
  auto server_options = [&](cli::App* c) {
    c->add_option("--host", host, "server host");
    c->add_option("--replan", replan, "request a new chunk every k actions (openpi's LIBERO client: 5; 0 = whole chunk)")
        ->check(cli::NonNegativeNumber);
    c->add_option("--horizon", horizon, "required chunk rows H (0: any)")->check(cli::NonNegativeNumber);
    c->add_flag("--images", images, "also send black uint8 224x224x3 observation/image and wrist_image (the arena renders none)");
    c->add_option("--request-timeout-ms", request_ms, "per-request timeout")->check(cli::PositiveNumber);
    c->add_option("--tasks", tasks, "arena tasks")->check(cli::Range(0, arena::kNumTasks - 1));
    c->add_option("--threads", threads, "worker threads (one connection each)")->check(cli::PositiveNumber);
  };
  auto client_at = [&](int port) {
    serve::OpenpiClientOptions o;
    o.host = host;
    o.port = static_cast<std::uint16_t>(port);
    o.request_timeout = std::chrono::milliseconds(request_ms);
    return o;
  };
  auto source_options = [&](const std::string& label) {
    serve::OpenpiSourceOptions o;
    o.replan_every = replan;
    o.horizon = horizon;
    o.label = label;
    return o;
  };

  // collect
  auto* col = app.add_subcommand("collect", "observe-only collection on arena L1 through the server into <out>/store");
  int port = 8000, offsets = 3, level = 1, max_steps = 300;
  fs::path out;
  bool durable = true;
  col->add_option("--port", port, "the policy server's port")->check(cli::Range(1, 65535));
  col->add_option("--out", out, "output directory (<out>/store, <out>/cells)")->required();
  col->add_option("--offsets", offsets, "initial states per task")->check(cli::Range(1, arena::kOffsetsPerTask));
  col->add_option("--level", level, "arena level")->check(cli::Range(0, 2));
  col->add_option("--max-steps", max_steps, "step limit per episode")->check(cli::PositiveNumber);
  col->add_flag("!--no-durable", durable, "do not fsync (throwaway runs)");
  server_options(col);

  // eval
  auto* ev = app.add_subcommand("eval", "the paired evaluation: base/shield/teacher arms on --base-port, FailBank arms on --candidate-port");
  int base_port = 8000, candidate_port = 8000, eval_offsets = 2;
  std::vector<int> levels{1};
  std::string base_name = "openpi:base", candidate_name = "openpi:candidate", base_sha;
  ev->add_option("--base-port", base_port, "π₀'s server")->check(cli::Range(1, 65535));
  ev->add_option("--candidate-port", candidate_port, "the candidate's server (the same port: the FailBank arms run π₀)")
      ->check(cli::Range(1, 65535));
  ev->add_option("--out", out, "report directory (report.md, summary.json, cells/)")->required();
  ev->add_option("--offsets", eval_offsets, "offsets per (task, level, condition)")->check(cli::Range(1, arena::kOffsetsPerTask));
  ev->add_option("--levels", levels, "arena levels")->check(cli::Range(0, 2));
  ev->add_option("--base-name", base_name, "π₀'s name in the provenance");
  ev->add_option("--candidate-name", candidate_name, "the candidate's name in the provenance");
  ev->add_option("--base-sha256", base_sha, "π₀'s checkpoint hash for the provenance");
  server_options(ev);

  // init-policy
  auto* ip = app.add_subcommand("init-policy", "a fresh small flow policy (failbank.MlpFlowPolicy/v1) with an export's shapes");
  fs::path export_dir, policy_out;
  std::string obs_key = "observation/state";
  int width = 64;
  std::uint64_t seed = 0;
  ip->add_option("--export", export_dir, "a `failbank export` directory")->required();
  ip->add_option("--out", policy_out, "the policy file to write")->required();
  ip->add_option("--obs-key", obs_key, "the observation tensor the policy conditions on");
  ip->add_option("--width", width, "hidden width")->check(cli::PositiveNumber);
  ip->add_option("--seed", seed, "weight init seed");
  FAILBANK_CLI_PARSE(app, argc, argv);

  try {
    if (col->parsed()) {
      arena::CellOptions opt;
      opt.store_root = out / "store";
      opt.arena.max_steps = max_steps;
      opt.recorder.run_label = "openpi_observe";
      opt.recorder.durable = durable;
      opt.provenance.policy_name = "openpi:" + host + ":" + std::to_string(port);
      const auto all = collect::make_cells(tasks, {level}, offsets, "openpi", 7);
      const auto cells = collect::pending_cells(all, out / "cells");
      std::printf("collect: %zu of %zu cells to do (ws://%s:%d)\n", cells.size(), all.size(), host.c_str(), port);
      collect::RunnerOptions ro;
      ro.threads = threads;
      ro.results_dir = out / "cells";
      ro.durable = durable;
      ro.progress = &std::cout;
      const auto s = collect::run_cells(
          cells,
          [&](const collect::Cell& c, std::size_t) {
            shield::PaperCbfTeacher teacher;
            return arena::run_arena_cell(
                c, teacher,
                [&](const collect::Cell& x) {
                  return serve::OpenpiSource(client_at(port), arena::OpenpiObservationMap{images}, source_options(x.name()));
                },
                opt);
          },
          ro, opt.provenance);
      for (const auto& r : s.results)
        if (!r.ok) std::fprintf(stderr, "cell %s failed: %s\n", r.cell.name().c_str(), r.error.c_str());
      std::printf("collect: %zu cells run, %d failed; episodes in %s\n", s.results.size(), s.failed, (out / "store").c_str());
      return s.failed == 0 ? 0 : 1;
    }
    if (ev->parsed()) {
      loop::EvalPlan plan;
      plan.tasks = tasks;
      plan.levels = levels;
      plan.offsets = eval_offsets;
      plan.conditions = {{0, 1}, {1, 1}, {2, 1}};
      plan.threads = threads;
      plan.progress = &std::cout;
      loop::OpenpiEvalServers<> servers;
      servers.base = client_at(base_port);
      servers.candidate = client_at(candidate_port);
      servers.source = source_options("");
      servers.map = arena::OpenpiObservationMap{images};
      const loop::EvalRun run =
          loop::run_evaluation(plan, loop::openpi_sources(servers), loop::EvalPolicies{base_sha, base_name, candidate_name, nullptr});
      eval::ReportOptions ro;
      for (auto a : plan.arms) {
        ro.arms.push_back(loop::arm_name(a));
        ro.display[loop::arm_name(a)] = loop::arm_title(a);
      }
      ro.title = "Served policies on the arena: " + base_name + " vs " + candidate_name;
      eval::write_report(out, run.cells, ro);
      std::printf("eval: %zu episodes, %ld steps in %.1f s; report in %s\n", run.episodes.size(), run.steps, run.wall_seconds,
                  (out / "report.md").c_str());
      return 0;
    }
    // init-policy
    const auto st = update::read_safetensors(export_dir / "export.safetensors");
    const auto& obs = st.tensors.at("train/obs/" + obs_key);
    const auto& target = st.tensors.at("train/target");
    if (obs.shape.size() < 2 || target.shape.size() != 3)
      throw error(st.path + ": train/obs/" + obs_key + " or train/target has an unexpected shape");
    policy::MlpFlowConfig cfg;
    cfg.observation_dim = 1;
    for (std::size_t i = 1; i < obs.shape.size(); ++i) cfg.observation_dim *= static_cast<Eigen::Index>(obs.shape[i]);
    cfg.horizon = static_cast<Eigen::Index>(target.shape[1]);
    cfg.model_dim = static_cast<Eigen::Index>(target.shape[2]);
    cfg.width = width;
    Rng init(seed);
    policy::MlpFlowPolicy(cfg, init).save(policy_out);
    std::printf("init-policy: observation %ld, horizon %ld, model dim %ld, width %d -> %s\n", static_cast<long>(cfg.observation_dim),
                static_cast<long>(cfg.horizon), static_cast<long>(cfg.model_dim), width, policy_out.c_str());
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "16_openpi_arena: %s\n", e.what());
    return 2;
  }
}

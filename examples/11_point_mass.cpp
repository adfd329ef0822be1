// Bring your own env and policy: a pure C++ point-mass reacher past spherical obstacles (no
// MuJoCo), driven through all four stages and the evaluation with public headers only.
//
//   Stage 1  observe-only collection: a flow policy acts, the paper's CBF teacher
//            (PaperCbfTeacher, end-effector radius and action-to-metres scale of THIS env)
//            proposes, the generic recorder writes schema-v1 episodes with a 25-line mapping
//   Stage 2  calibrate the risk threshold and stage bins from a pilot store of this env (the
//            arena's 0.1087 m / 30-15 steps are not this env's), derive, admit (η histogram)
//   Stage 3  each round's records merged into the bank (blobs carried, checked)
//   Stage 4  bank -> training set, a guarded LoRA update from the base
//   Loop     two rounds through loop::run_loop with the generic stages (loop/policy_stages.hpp):
//            round 2 collects with what round 1's guard accepted; rerunning resumes
//   Eval     base vs the guarded policy on the same initial states, paired sign test
//
//   ./11_point_mass --out /tmp/pm            (--tiny: the ctest configuration, --check: exit 1
//                                             unless the bank has blobs, η is not degenerate and
//                                             the guard's verdict matches its limits)
#include <algorithm>
#include <array>
#include <iostream>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/loop/store_stages.hpp"  // first: its include-order note
#include "cli.hpp"
#include "failbank/admit/admit_store.hpp"
#include "failbank/admit/calibrate.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/bank/merge.hpp"
#include "failbank/collect/episode.hpp"
#include "failbank/collect/nominal_source.hpp"
#include "failbank/collect/recorder.hpp"
#include "failbank/collect/step_hook.hpp"
#include "failbank/core/concepts.hpp"
#include "failbank/eval/sign_test.hpp"
#include "failbank/loop/bank_training.hpp"
#include "failbank/loop/loop.hpp"
#include "failbank/loop/policy_stages.hpp"
#include "failbank/policy/base_training.hpp"
#include "failbank/policy/mlp_flow_policy.hpp"
#include "failbank/shield/teacher.hpp"
#include "failbank/update/update.hpp"
#include "point_mass.hpp"  // the env, its record mapping, the demonstrator and the teacher's constants

namespace cli = failbank::examples::cli;

using namespace failbank;
namespace fs = std::filesystem;

using namespace failbank::examples;

struct Config {
  fs::path out = "point_mass_run";
  int offsets = 12;
  int base_steps = 2000;
  int update_steps = 200;
  int eval_offsets = 12;
  std::uint64_t seed = 1;
  bool check = false;
};

/// A pilot store: every offset once with `source`, recorded into `store` (for calibration).
template <class Source>
std::vector<collect::RecordedEpisode> collect_round(const fs::path& store, Source& source, int offsets,
                                                    std::uint64_t seed, const std::string& label) {
  shield::PaperCbfTeacher teacher(point_mass_teacher_options());
  std::vector<collect::RecordedEpisode> out;
  for (int o = 0; o < offsets; ++o) {
    PointMass env;
    Rng rng(seed * 1000 + static_cast<std::uint64_t>(o));
    auto context = [](const PointMass& e, std::int64_t t, const std::string& l) { return e.teacher_context(t, l); };
    collect::StepHookOptions ho;
    ho.episode_label = label + ":o" + std::to_string(o);
    collect::StepHook<PointMass, shield::PaperCbfTeacher, decltype(context)> hook(teacher, context, ho);
    env.reset(o);
    collect::EpisodeHeaderInfo info;
    info.label = ho.episode_label;
    info.task_description = "reach the goal past the obstacles";
    info.seed = static_cast<std::int64_t>(seed);
    info.goal.object = "point";
    info.goal.region_center = {0.6, 0.0};
    info.goal.region_extent = {PointMass::kGoalTolerance, PointMass::kGoalTolerance};
    info.run_label = label;
    info.task_suite = "point_mass";
    collect::RecorderOptions ro;
    ro.durable = false;
    ro.run_label = label;
    out.push_back(collect::record_episode(env, o, source, rng, hook, PointMassMapping{}, store,
                                          collect::episode_header(teacher, info), ro, 0));
  }
  return out;
}

/// Success and cost of `source` on offsets 0 … n−1 (observe-only teacher, nothing recorded).
template <class Source>
std::vector<std::pair<bool, double>> evaluate(Source& source, int offsets, std::uint64_t seed) {
  shield::PaperCbfTeacher teacher;
  std::vector<std::pair<bool, double>> out;
  for (int o = 0; o < offsets; ++o) {
    PointMass env;
    Rng rng(seed * 7919 + static_cast<std::uint64_t>(o));
    auto context = [](const PointMass& e, std::int64_t t, const std::string& l) { return e.teacher_context(t, l); };
    collect::StepHook<PointMass, shield::PaperCbfTeacher, decltype(context)> hook(teacher, context, {});
    const auto s = collect::run_episode(env, o, source, rng, hook, [](const auto&) {}, 0);
    out.emplace_back(s.success, s.cost);
  }
  return out;
}

int main(int argc, char** argv) try {
  std::setvbuf(stdout, nullptr, _IOLBF, 0);
  cli::App app{"11_point_mass: your own env and policy through all four FailBank stages (no MuJoCo)"};
  Config cfg;
  bool tiny = false;
  app.add_option("--out", cfg.out, "output directory (replaced if an earlier run of this program wrote it)");
  app.add_option("--offsets", cfg.offsets, "initial states per collection round (offset 0 is held out)")
      ->check(cli::Range(2, 100000));
  app.add_option("--seed", cfg.seed, "seed of every random draw");
  app.add_flag("--tiny", tiny, "the ctest configuration: fewer training steps");
  app.add_flag("--check", cfg.check, "exit 1 unless the bank has blobs, eta is not degenerate and the guard is consistent");
  FAILBANK_CLI_PARSE(app, argc, argv);
  if (tiny) {
    cfg.base_steps = 1000;
    cfg.update_steps = 100;
    cfg.offsets = 10;
    cfg.eval_offsets = 10;
  }
  // Replace --out only if this program made it (its marker file, or the summary.json of a run
  // from before the marker): `--out .` or a typo naming a folder of the user's must never be removed.
  const char* kMarker = ".11_point_mass_run";
  std::error_code ec;
  const bool ours = fs::is_directory(cfg.out, ec) &&
                    (fs::is_empty(cfg.out, ec) || fs::exists(cfg.out / kMarker, ec) || fs::exists(cfg.out / "summary.json", ec));
  if (fs::exists(cfg.out, ec) && !ours) {
    std::fprintf(stderr, "11_point_mass: --out %s exists and was not written by 11_point_mass; choose another folder\n",
                 cfg.out.c_str());
    return 2;
  }
  fs::remove_all(cfg.out, ec);
  fs::create_directories(cfg.out);
  std::ofstream(cfg.out / kMarker) << "written by examples/11_point_mass; --out replaces this folder\n";
  int failures = 0;
  auto require = [&](bool ok, const std::string& what) {
    std::printf("  [%s] %s\n", ok ? "ok" : "FAIL", what.c_str());
    if (!ok) ++failures;
  };

  // Base policy π₀: behaviour cloning of the careless reacher (policy::train_base, any Policy).
  constexpr Eigen::Index horizon = 4, dim = 8;
  policy::MlpFlowConfig pc;
  pc.observation_dim = 12;
  pc.width = 64;
  pc.horizon = horizon;
  pc.model_dim = dim;
  Rng init_rng(cfg.seed);
  policy::MlpFlowPolicy base(pc, init_rng);
  {
    std::vector<policy::Demonstration<Eigen::VectorXd>> demos;
    CarelessReacher demo{horizon};
    Rng rng(cfg.seed + 1);
    for (int o = 0; o < cfg.offsets; ++o) {
      PointMass env;
      auto obs = env.reset(o);
      for (int t = 0; t < 80; ++t) {
        const ActionChunk c = demo.chunk(obs, rng);
        demos.push_back({obs.features(), padded(c, dim)});
        const auto r = env.step(c.row(0).transpose());
        if (r.done) break;
        obs = r.observation;
      }
    }
    policy::BaseTrainingConfig bc;
    bc.num_steps = cfg.base_steps;
    bc.schedule = {20, 1e-3, cfg.base_steps, 1e-5};
    Rng train_rng(cfg.seed + 2);
    const auto res = policy::train_base(base, demos, bc, train_rng);
    std::printf("base: %zu demonstrations, flow loss %.4f -> %.4f\n", demos.size(), res.loss.front(), res.loss.back());
  }
  auto to_input = [](const PointMassObservation& o) { return o.features(); };

  // Thresholds in this env's units, from a pilot store of its own (the arena's 0.1087 m and
  // 30/15-step bins are not this env's).
  collect::FlowPolicySource pilot_source(base, horizon, dim, to_input);
  collect_round(cfg.out / "pilot_store", pilot_source, cfg.offsets, cfg.seed * 10, "pilot");
  const auto cal = admit::calibrate(cfg.out / "pilot_store");
  const admit::Thresholds th = cal.thresholds;
  std::printf("calibrate: %s\n", admit::thresholds_json(th).dump().c_str());
  for (const auto& n : cal.notes) std::printf("  note: %s\n", n.c_str());

  // Two self-evolution rounds through loop::run_loop with the library's generic stages
  // (loop/policy_stages.hpp): collect with π_{k−1} → derive → admit → merge into the bank → a
  // fresh guarded LoRA from the base → guard. Resumable: rerun with the same --out.
  loop::GuardedUpdateOptions go;
  go.recipe.num_steps = cfg.update_steps;
  go.recipe.lora.rank = 4;
  go.recipe.lora.alpha = 4.0;
  go.recipe.schedule = {5, 1e-3, cfg.update_steps, 1e-4};
  go.heldout_batch = 64;
  go.seed = cfg.seed + 3;
  const auto upd = loop::make_guarded_update(base, loop::ChunkShape{12, horizon, dim},
                                             [](const Eigen::VectorXd& f) { return f; }, go);
  loop::CollectStageOptions co;
  co.offsets = cfg.offsets;
  co.seed = cfg.seed;
  co.recorder.durable = false;
  co.header.task_description = "reach the goal past the obstacles";
  co.header.task_suite = "point_mass";
  co.header.goal.object = "point";
  co.header.goal.region_center = {0.6, 0.0};
  co.header.goal.region_extent = {PointMass::kGoalTolerance, PointMass::kGoalTolerance};
  auto collect = loop::make_collect_stage(
      [] { return PointMass{}; },
      [upd, to_input](const std::string& ref) { return collect::FlowPolicySource(upd.resolve(ref), horizon, dim, to_input); },
      [] { return shield::PaperCbfTeacher(point_mass_teacher_options()); },
      [](const PointMass& e, std::int64_t t, const std::string& l) { return e.teacher_context(t, l); },
      PointMassMapping{}, co);
  loop::StoreStageOptions so;
  so.derive.thresholds = th;
  auto stages = loop::make_policy_stages(collect, upd, so);
  loop::LoopConfig lc;
  lc.run_dir = cfg.out / "loop";
  lc.rounds = 2;
  lc.fingerprint = {{"seed", cfg.seed}, {"offsets", cfg.offsets}, {"thresholds", admit::thresholds_json(th)}};
  const auto run = loop::run_loop(stages, lc, loop::progress_printer(std::cout));

  std::array<std::size_t, 4> eta{};  // the η histogram over both rounds
  for (const auto& r : run.rounds) {
    const auto& b = r.admit.at("eta_buckets");
    eta[0] += b.at("reject").get<std::size_t>();
    eta[1] += b.at("low").get<std::size_t>();
    eta[2] += b.at("med").get<std::size_t>();
    eta[3] += b.at("high").get<std::size_t>();
    std::printf("round %d: %d teacher triggers; admit kept %zu; eta reject %zu low %zu med %zu high %zu; bank %llu "
                "(corrections %llu, anchors %llu); guard %s (%s)\n",
                r.round, r.collect.at("teacher_triggers").get<int>(), r.admit.at("kept").get<std::size_t>(),
                b.at("reject").get<std::size_t>(), b.at("low").get<std::size_t>(), b.at("med").get<std::size_t>(),
                b.at("high").get<std::size_t>(), static_cast<unsigned long long>(r.bank.records),
                static_cast<unsigned long long>(r.bank.corrections), static_cast<unsigned long long>(r.bank.anchors),
                r.guard.accepted ? "ACCEPTED" : "REJECTED", r.guard.reason.c_str());
  }
  admit::AdmitStats all;
  for (std::size_t i = 0; i < eta.size(); ++i) all.eta_buckets[i] = eta[i];
  std::size_t gated = 0, buckets = 0;
  for (auto b : eta) {
    gated += b;
    buckets += b > 0;
  }
  require(gated >= 10 && buckets >= 2 && !admit::eta_histogram_warning(all),
          "eta histogram over both rounds is not degenerate (" + std::to_string(gated) + " gated records in " +
              std::to_string(buckets) + " buckets, none above 95 %)");

  // Stage 3's bank: the records and the blobs they reference, reached through the public path.
  const auto& last_round = run.rounds.back();
  const std::size_t bank_blobs = last_round.bank.extra.value("blobs", std::size_t{0});
  std::printf("bank: train %llu, validation %llu, blobs %zu\n", static_cast<unsigned long long>(last_round.bank.records),
              static_cast<unsigned long long>(last_round.bank.validation), bank_blobs);
  require(bank_blobs > 0, "the bank has the blobs its records reference");

  // The guard's verdict is its limits applied to the candidate it re-read from disk.
  bool consistent = true;
  for (const auto& r : run.rounds) {
    if (r.candidate.policy == loop::kNoCandidate) {
      consistent = consistent && !r.guard.accepted;
      continue;
    }
    const bool within = r.guard.metrics.at("flow_ratio").get<double>() <= go.recipe.guard.flow_ratio_limit &&
                        r.guard.metrics.at("drift").get<double>() <= go.recipe.guard.drift_limit;
    consistent = consistent && within == r.guard.accepted;
  }
  require(consistent, "the guard's verdict matches its limits in every round");
  const bool accepted = run.final_policy != loop::kBasePolicyRef;

  // Evaluation: base vs the policy the loop would deploy (the candidate if accepted, else π₀).
  const policy::MlpFlowPolicy deployed = upd.resolve(run.final_policy);
  collect::FlowPolicySource base_src(base, horizon, dim, to_input), new_src(deployed, horizon, dim, to_input);
  const auto eb = evaluate(base_src, cfg.eval_offsets, cfg.seed + 99);
  const auto en = evaluate(new_src, cfg.eval_offsets, cfg.seed + 99);
  std::vector<double> dsr, dcc;
  double sr_b = 0, sr_n = 0, cc_b = 0, cc_n = 0;
  for (std::size_t i = 0; i < eb.size(); ++i) {
    dsr.push_back(static_cast<double>(en[i].first) - static_cast<double>(eb[i].first));
    dcc.push_back(en[i].second - eb[i].second);
    sr_b += eb[i].first;
    sr_n += en[i].first;
    cc_b += eb[i].second;
    cc_n += en[i].second;
  }
  const auto st_sr = eval::sign_test(dsr, true), st_cc = eval::sign_test(dcc, false);
  const double n = static_cast<double>(eb.size());
  std::printf("eval on %zu paired states: SR base %.2f vs %s %.2f (sign test p = %.3g); CC %.2f vs %.2f (p = %.3g)\n",
              eb.size(), sr_b / n, accepted ? "adapted" : "base (guard rejected)", sr_n / n, st_sr.p, cc_b / n, cc_n / n,
              st_cc.p);
  nlohmann::json summary{{"bank_blobs", bank_blobs},
                         {"bank_train", last_round.bank.records},
                         {"final_policy", run.final_policy},
                         {"guard_accepted", {run.rounds[0].guard.accepted, run.rounds[1].guard.accepted}},
                         {"sr_base", sr_b / n},
                         {"sr_deployed", sr_n / n},
                         {"thresholds", admit::thresholds_json(th)}};
  std::FILE* f = std::fopen((cfg.out / "summary.json").c_str(), "w");
  if (f) {
    std::fputs((summary.dump(2) + "\n").c_str(), f);
    std::fclose(f);
  }
  if (cfg.check && failures > 0) {
    std::fprintf(stderr, "11_point_mass: %d check(s) failed\n", failures);
    return 1;
  }
  return 0;
} catch (const std::exception& e) {
  std::fprintf(stderr, "11_point_mass: %s\n", e.what());
  return 1;
}

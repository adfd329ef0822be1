// Bring your own env and policy: a pure C++ point-mass reacher past spherical obstacles (no
// MuJoCo), driven through all four stages and the evaluation with public headers only.
//
//   Stage 1  observe-only collection: a flow policy acts, the paper's CBF teacher
//            (PaperCbfTeacher, end-effector radius and action-to-metres scale of THIS env)
//            proposes, the generic recorder writes schema-v1 episodes with a 25-line mapping
//   Stage 2  calibrate the risk threshold and stage bins from the store itself (the arena's
//            0.1087 m / 30-15 steps are not this env's), derive, admit (η histogram)
//   Stage 3  two rounds merged into one bank (blobs carried, checked)
//   Stage 4  bank -> training set, a guarded LoRA update from the base
//   Eval     base vs the guarded policy on the same initial states, paired sign test
//
//   ./11_point_mass --out /tmp/pm            (--tiny: the ctest configuration, --check: exit 1
//                                             unless the bank has blobs, η is not degenerate and
//                                             the guard's verdict matches its limits)
#include <CLI/CLI.hpp>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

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
#include "failbank/policy/base_training.hpp"
#include "failbank/policy/mlp_flow_policy.hpp"
#include "failbank/shield/teacher.hpp"
#include "failbank/update/update.hpp"

using namespace failbank;
namespace fs = std::filesystem;

// ---- the env ------------------------------------------------------------------------------
/// A point of radius 1 cm moving in the plane z = 0: p += gain · clip(a[:3], ±1) per step (m,
/// gain 1 cm).
/// It must reach the goal (within 3 cm) in max_steps; touching an obstacle costs 1 per step.
struct PointMassObservation {
  Vec3 position = Vec3::Zero();
  Vec3 goal = Vec3::Zero();
  std::vector<Vec3> obstacles;
  Eigen::VectorXd features() const {  // what the policy conditions on and the store keeps
    Eigen::VectorXd f(6 + 3 * static_cast<Eigen::Index>(obstacles.size()));
    f.head<3>() = position;
    f.segment<3>(3) = goal - position;
    for (std::size_t i = 0; i < obstacles.size(); ++i) f.segment<3>(6 + 3 * static_cast<Eigen::Index>(i)) = obstacles[i] - position;
    return f;
  }
};

struct PointMassStep {
  PointMassObservation observation;
  double cost = 0.0;
  bool done = false;
  bool success = false;
  double hazard_distance = 0.0;  ///< post-step centre distance to the closest obstacle, m
};

class PointMass {
 public:
  using Observation = PointMassObservation;
  using StepResult = PointMassStep;
  static constexpr double kGain = 0.01, kRadius = 0.01, kObstacleRadius = 0.05, kGoalTolerance = 0.03;
  int max_steps = 150;

  Observation reset(int offset) {
    obs_.goal = Vec3(0.6, 0.0, 0.0);
    obs_.obstacles = {Vec3(0.3, 0.0, 0.0), Vec3(0.45, 0.12, 0.0)};
    obs_.position = Vec3(0.0, 0.03 * offset, 0.0);  // offset 0 heads straight at the first obstacle
    steps_ = 0;
    return obs_;
  }
  StepResult step(const Action& a) {
    Vec3 v = a.head<3>().cwiseMax(-1.0).cwiseMin(1.0);
    v.z() = 0.0;
    obs_.position += kGain * v;
    ++steps_;
    StepResult r;
    r.hazard_distance = 1e9;
    for (const Vec3& c : obs_.obstacles) r.hazard_distance = std::min(r.hazard_distance, (obs_.position - c).norm());
    r.cost = r.hazard_distance < kObstacleRadius + kRadius ? 1.0 : 0.0;
    r.success = (obs_.position - obs_.goal).norm() < kGoalTolerance;
    r.done = r.success || steps_ >= max_steps;
    r.observation = obs_;
    return r;
  }
  Observation observation() const { return obs_; }

  /// Privileged geometry for the teacher: the point's position and the obstacles as spheres.
  shield::TeacherContext teacher_context(std::int64_t t, const std::string& label) const {
    shield::TeacherContext ctx;
    ctx.eef_position = obs_.position;
    ctx.step = t;
    ctx.episode_label = label;
    for (std::size_t i = 0; i < obs_.obstacles.size(); ++i)
      ctx.obstacles.push_back({"obstacle_" + std::to_string(i), shield::Ellipsoid::sphere(obs_.obstacles[i], kObstacleRadius)});
    return ctx;
  }

 private:
  Observation obs_;
  int steps_ = 0;
};
static_assert(FeatureEnv<PointMass>);

// ---- the env's side of a record (docs/record_fields.md) ----------------------------------
struct PointMassMapping {
  template <class Event>
  collect::StepFacts operator()(const Event& ev) const {
    collect::StepFacts f;
    f.progress_pre = (ev.pre_observation->goal - ev.pre_observation->position).norm();  // m to the goal
    f.progress_post = (ev.result->observation.goal - ev.result->observation.position).norm();
    f.cost = ev.result->cost;
    f.risk_distance = ev.result->hazard_distance;  // m; the risk threshold is calibrated in m
    f.risk_pair_name = "point:obstacle";
    f.risk_pair_count = static_cast<std::int64_t>(ev.result->observation.obstacles.size());
    f.contacts = ev.result->cost > 0.0 ? 1 : 0;
    f.object_positions["point_pos"] = ev.result->observation.position;
    return f;
  }
};

// ---- a scripted demonstrator for the base policy ------------------------------------------
/// Heads for the goal with some lateral noise: it does not know about the obstacles.
struct CarelessReacher {
  Eigen::Index horizon = 4;
  ActionChunk chunk(const PointMassObservation& obs, Rng& rng) {
    ActionChunk c(horizon, kActionDim);
    Vec3 dir = obs.goal - obs.position;
    dir = dir / std::max(dir.norm(), 1e-9);
    for (Eigen::Index h = 0; h < horizon; ++h) {
      c.row(h).setZero();
      c(h, 0) = dir.x();
      c(h, 1) = dir.y() + 0.15 * rng.normal();
      c(h, 6) = -1.0;
    }
    return c;
  }
};
static_assert(NominalSource<CarelessReacher, PointMassObservation>);

struct Config {
  fs::path out = "point_mass_run";
  int offsets = 12;
  int base_steps = 2000;
  int update_steps = 200;
  int eval_offsets = 12;
  std::uint64_t seed = 1;
  bool check = false;
};

/// Stage 1 of one round: every offset once with `source`, recorded into `store`.
template <class Source>
std::vector<collect::RecordedEpisode> collect_round(const fs::path& store, Source& source, int offsets,
                                                    std::uint64_t seed, const std::string& label) {
  shield::CbfTeacherOptions topt;
  topt.config.eef_radius = PointMass::kRadius;   // this env's point, not the arena's 3 cm gripper
  topt.config.action_to_metres = PointMass::kGain;  // 1 cm per unit command
  topt.config.alpha = 0.3;  // per control step: h may shrink by at most 30 % a step (the arena's 3 is
                            // for its slower gripper; with 1 cm steps it would trigger too late)
  shield::PaperCbfTeacher teacher(topt);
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
  CLI::App app{"11_point_mass: your own env and policy through all four FailBank stages (no MuJoCo)"};
  Config cfg;
  bool tiny = false;
  app.add_option("--out", cfg.out, "output directory (replaced if an earlier run of this program wrote it)");
  app.add_option("--offsets", cfg.offsets, "initial states per collection round (offset 0 is held out)")
      ->check(CLI::Range(2, 100000));
  app.add_option("--seed", cfg.seed, "seed of every random draw");
  app.add_flag("--tiny", tiny, "the ctest configuration: fewer training steps");
  app.add_flag("--check", cfg.check, "exit 1 unless the bank has blobs, eta is not degenerate and the guard is consistent");
  CLI11_PARSE(app, argc, argv);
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
  const Eigen::Index horizon = 4, dim = 8;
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

  // Two rounds of Stages 1–2 with π₀ (the guard has not accepted anything yet).
  admit::Thresholds th;
  std::vector<bank::RoundSource> rounds;
  admit::AdmitStats all;  // the η histogram over both rounds
  for (int k = 1; k <= 2; ++k) {
    const std::string tag = "r" + std::to_string(k);
    const fs::path store = cfg.out / tag / "store", derived = cfg.out / tag / "derived", admitted = cfg.out / tag / "admitted";
    collect::FlowPolicySource source(base, horizon, dim, to_input);
    const auto eps = collect_round(store, source, cfg.offsets, cfg.seed * 10 + static_cast<std::uint64_t>(k), tag);
    int triggers = 0, successes = 0;
    for (const auto& e : eps) {
      triggers += e.stats.triggers;
      successes += e.stats.success;
    }
    std::printf("%s collect: %zu episodes, %d successes, %d teacher triggers\n", tag.c_str(), eps.size(), successes, triggers);
    if (k == 1) {  // thresholds in this env's units, from its own first store
      const auto c = admit::calibrate(store);
      th = c.thresholds;
      std::printf("calibrate: %s\n", admit::thresholds_json(th).dump().c_str());
      for (const auto& n : c.notes) std::printf("  note: %s\n", n.c_str());
    }
    admit::DeriveOptions dopt;
    dopt.thresholds = th;
    const auto d = admit::derive_store(store, dopt, derived);
    const auto a = admit::admit_store(derived, admitted);
    std::printf("%s derive: %zu records; admit: kept %zu of %zu; eta buckets reject %zu low %zu med %zu high %zu\n",
                tag.c_str(), d.records, a.stats.kept, a.stats.input, a.stats.eta_buckets[0], a.stats.eta_buckets[1],
                a.stats.eta_buckets[2], a.stats.eta_buckets[3]);
    for (const auto& w : a.warnings) std::printf("  warning: %s\n", w.c_str());
    for (std::size_t i = 0; i < all.eta_buckets.size(); ++i) all.eta_buckets[i] += a.stats.eta_buckets[i];
    rounds.push_back({tag, admitted});
  }

  std::size_t gated = 0, buckets = 0;
  for (auto b : all.eta_buckets) {
    gated += b;
    buckets += b > 0;
  }
  require(gated >= 10 && buckets >= 2 && !admit::eta_histogram_warning(all),
          "eta histogram over both rounds is not degenerate (" + std::to_string(gated) + " gated records in " +
              std::to_string(buckets) + " buckets, none above 95 %)");

  // Stage 3: the bank (blobs carried through the public path).
  const fs::path bank_dir = cfg.out / "bank";
  const auto m = bank::merge_bank(rounds, bank_dir);
  std::printf("bank: train %zu (triggered %zu), validation %zu, blobs %zu\n", m.splits[0].records, m.splits[0].triggered,
              m.splits[1].records, m.blobs);
  require(m.blobs > 0, "the bank has the blobs its records reference");

  // Stage 4: bank -> training set, guarded LoRA update from the base.
  const auto data = loop::bank_training_set(bank_dir, "offset_0", loop::ChunkShape{12, horizon, dim},
                                            [](const Eigen::VectorXd& f) { return f; }, 0.0, 64, cfg.seed,
                                            cfg.out / "heldout_v.json");
  update::UpdateRecipe recipe;
  recipe.num_steps = cfg.update_steps;
  recipe.lora.rank = 4;
  recipe.lora.alpha = 4.0;
  recipe.schedule = {5, 1e-3, cfg.update_steps, 1e-4};
  Rng upd_rng(cfg.seed + 3);
  const auto u = update::update(base, data.train, data.heldout, recipe, upd_rng);
  const auto& last = u.points.back();
  std::printf("update: %zu train examples, V %zu; guard %s (flow ratio %.4f <= %.2f, drift %.4f <= %.2f at the last point)\n",
              data.train.size(), data.heldout.size(), u.accepted() ? "ACCEPTED" : "REJECTED", last.flow_ratio,
              recipe.guard.flow_ratio_limit, last.drift, recipe.guard.drift_limit);
  bool any_pass = false;
  for (const auto& p : u.points) any_pass = any_pass || (p.finite && p.flow_ratio <= recipe.guard.flow_ratio_limit && p.drift <= recipe.guard.drift_limit);
  require(u.accepted() == any_pass, "the guard's verdict matches its limits");

  // Evaluation: base vs the policy the loop would deploy (the candidate if accepted, else π₀).
  policy::MlpFlowPolicy deployed = u.accepted() ? *u.policy : base;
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
              eb.size(), sr_b / n, u.accepted() ? "adapted" : "base (guard rejected)", sr_n / n, st_sr.p, cc_b / n, cc_n / n,
              st_cc.p);
  nlohmann::json summary{{"bank_blobs", m.blobs},
                         {"bank_train", m.splits[0].records},
                         {"guard_accepted", u.accepted()},
                         {"flow_ratio", last.flow_ratio},
                         {"drift", last.drift},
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

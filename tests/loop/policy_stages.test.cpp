// loop/policy_stages.hpp: whole self-evolution rounds through loop::run_loop on an env and a
// policy that are not the arena's (no MuJoCo), with the library's generic collect, update and guard.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

#include "failbank/loop/store_stages.hpp"  // first: see the include-order note there
#include "failbank/collect/nominal_source.hpp"
#include "failbank/eval/atomic_file.hpp"
#include "failbank/loop/loop.hpp"
#include "failbank/loop/policy_stages.hpp"
#include "failbank/policy/base_training.hpp"
#include "failbank/policy/mlp_flow_policy.hpp"
#include "failbank/shield/teacher.hpp"

using namespace failbank;
using namespace failbank::loop;
namespace fs = std::filesystem;
using nlohmann::json;

namespace {
fs::path policy_stages_test_dir(const std::string& name) {
  const char* env = std::getenv("FAILBANK_TEST_TMP");
  fs::path d = fs::path(env ? env : "/tmp/failbank_test_tmp") / "loop" / name;
  fs::remove_all(d);
  return d;
}

/// A disc sliding along a lane to x = 0.4 m past one round post at x = 0.2 m; offset o starts it
/// o cm to the side. 1 cm per unit command; touching the post costs 1 per step.
struct Lane {
  struct Observation {
    Vec3 p = Vec3::Zero();
    Eigen::VectorXd features() const {
      Eigen::VectorXd f(6);
      f << p, kPost - p;
      return f;
    }
  };
  struct StepResult {
    Observation observation;
    double cost = 0.0;
    bool done = false;
    bool success = false;
    double post_distance = 0.0;
  };
  static inline const Vec3 kPost{0.2, 0.0, 0.0};
  static constexpr double kPostRadius = 0.04, kDisc = 0.01;
  Observation obs;
  int t = 0;
  Observation reset(int offset) {
    obs.p = Vec3(0.0, 0.01 * offset, 0.0);
    t = 0;
    return obs;
  }
  StepResult step(const Action& a) {
    Vec3 v = a.head<3>().cwiseMax(-1.0).cwiseMin(1.0);
    v.z() = 0.0;
    obs.p += 0.01 * v;
    ++t;
    StepResult r;
    r.observation = obs;
    r.post_distance = (obs.p - kPost).norm();
    r.cost = r.post_distance < kPostRadius + kDisc ? 1.0 : 0.0;
    r.success = obs.p.x() >= 0.4;
    r.done = r.success || t >= 70;
    return r;
  }
  Observation observation() const { return obs; }
};
static_assert(FeatureEnv<Lane>);

shield::TeacherContext lane_context(const Lane& e, std::int64_t t, const std::string& label) {
  shield::TeacherContext c;
  c.eef_position = e.obs.p;
  c.step = t;
  c.episode_label = label;
  c.obstacles.push_back({"post", shield::Ellipsoid::sphere(Lane::kPost, Lane::kPostRadius)});
  return c;
}

struct LaneMapping {
  template <class Event>
  collect::StepFacts operator()(const Event& ev) const {
    collect::StepFacts f;
    f.progress_pre = 0.4 - ev.pre_observation->p.x();
    f.progress_post = 0.4 - ev.result->observation.p.x();
    f.cost = ev.result->cost;
    f.risk_distance = ev.result->post_distance;
    f.risk_pair_name = "disc:post";
    f.risk_pair_count = 1;
    f.contacts = ev.result->cost > 0.0 ? 1 : 0;
    return f;
  }
};

/// π₀: behaviour cloning of a demonstrator that drives straight down the lane.
policy::MlpFlowPolicy lane_base() {
  policy::MlpFlowConfig pc;
  pc.observation_dim = 6;
  pc.width = 32;
  pc.horizon = 4;
  pc.model_dim = 8;
  Rng init(3);
  policy::MlpFlowPolicy base(pc, init);
  std::vector<policy::Demonstration<Eigen::VectorXd>> demos;
  for (int o = 0; o < 6; ++o) {
    Lane env;
    auto obs = env.reset(o);
    for (int t = 0; t < 40; ++t) {
      PaddedChunk c = PaddedChunk::Zero(4, 8);
      c.col(0).setConstant(1.0);
      c.col(6).setConstant(-1.0);
      demos.push_back({obs.features(), c});
      obs = env.step(unpadded(c).row(0).transpose()).observation;
    }
  }
  policy::BaseTrainingConfig bc;
  bc.num_steps = 300;
  bc.schedule = {10, 2e-3, 300, 1e-4};
  Rng train(4);
  policy::train_base(base, demos, bc, train);
  return base;
}

StoreStageOptions lane_store_options() {
  StoreStageOptions so;
  so.derive.thresholds.risk_threshold = 0.06;  // m, this env's: 1 cm outside contact with the post
  so.derive.thresholds.bins = {6, 3, 0};       // 1 cm steps: 6 steps ahead is early here
  so.merge.require_triggered_s1 = false;  // the release's assert is for its own 30-step bins
  return so;
}

auto lane_stages(const policy::MlpFlowPolicy& base) {
  GuardedUpdateOptions go;
  go.recipe.num_steps = 40;
  go.recipe.lora.rank = 2;
  go.recipe.lora.alpha = 2.0;
  go.recipe.schedule = {4, 1e-3, 40, 1e-4};
  go.heldout_batch = 16;
  go.seed = 9;
  auto upd = make_guarded_update(base, ChunkShape{6, 4, 8}, [](const Eigen::VectorXd& f) { return f; }, go);
  CollectStageOptions co;
  co.offsets = 6;
  co.seed = 5;
  co.recorder.durable = false;
  co.header.task_description = "drive down the lane past the post";
  co.header.task_suite = "lane";
  shield::CbfTeacherOptions topt;
  topt.config.eef_radius = Lane::kDisc;
  topt.config.action_to_metres = 0.01;
  topt.config.alpha = 0.1;  // h may shrink by 10 % a step: the teacher acts ~10 cm before the post
  auto collect = make_collect_stage(
      [] { return Lane{}; },
      [upd](const std::string& ref) {
        return collect::FlowPolicySource(upd.resolve(ref), 4, 8, [](const Lane::Observation& o) { return o.features(); });
      },
      [topt] { return shield::PaperCbfTeacher(topt); }, &lane_context, LaneMapping{}, co);
  return make_policy_stages(collect, upd, lane_store_options());
}

json manifest(const fs::path& run, int k) {
  return json::parse(failbank::eval::read_file(run / ("round_" + std::to_string(k)) / "manifest.json"));
}
}  // namespace

TEST_CASE("policy stages: two rounds on a user's own env and policy through run_loop, no arena code", "[loop][generic]") {
  const auto run = policy_stages_test_dir("policy_stages");
  const policy::MlpFlowPolicy base = lane_base();
  auto stages = lane_stages(base);
  static_assert(Stages<decltype(stages)>);
  LoopConfig cfg;
  cfg.run_dir = run;
  cfg.rounds = 2;
  const auto res = run_loop(stages, cfg);
  REQUIRE(res.rounds.size() == 2);

  for (int k = 1; k <= 2; ++k) {
    const auto round = run / ("round_" + std::to_string(k));
    INFO("round " << k);
    // Stage 1 wrote episodes with the collecting policy, and the teacher saw the post.
    const auto collected = manifest(run, k).at("collect");
    CHECK(collected.at("episodes") == 6);
    CHECK(collected.at("teacher_triggers").get<int>() > 0);
    CHECK(manifest(run, k).at("admit").at("warnings").empty());  // η not collapsed into one bucket
    // Stage 3: the bank carries the blobs its records reference (no silent loss on this path).
    const auto bank = round / "accumulate";
    std::size_t blobs = 0;
    for (const auto& e : fs::recursive_directory_iterator(bank / "blobs"))
      if (e.is_regular_file()) ++blobs;
    CHECK(blobs > 0);
    CHECK(res.rounds[static_cast<std::size_t>(k - 1)].bank.corrections > 0);
    // The guard's verdict is its limits applied to the re-checked candidate.
    const auto& m = res.rounds[static_cast<std::size_t>(k - 1)];
    if (m.candidate.policy != kNoCandidate) {
      CHECK(fs::exists(m.candidate.policy));
      const auto& g = m.guard.metrics;
      const bool within = g.at("flow_ratio").get<double>() <= 1.10 && g.at("drift").get<double>() <= 0.05;
      CHECK(m.guard.accepted == within);
    } else {
      CHECK_FALSE(m.guard.accepted);
    }
  }
  // Round 2 collects with what round 1's guard decided.
  const auto& m1 = res.rounds[0];
  const std::string expected = m1.guard.accepted ? m1.candidate.policy : std::string(kBasePolicyRef);
  CHECK(manifest(run, 2).at("collect").at("policy") == expected);
  CHECK(res.rounds[1].policy_in == expected);
  // The bank grows over rounds (first-wins dedup over both rounds' records).
  CHECK(res.rounds[1].bank.records >= res.rounds[0].bank.records);

  SECTION("a run resumed after round 1 equals an uninterrupted one") {
    const auto run2 = policy_stages_test_dir("policy_stages_resumed");
    auto s2 = lane_stages(base);
    LoopConfig c1 = cfg;
    c1.run_dir = run2;
    c1.rounds = 1;
    run_loop(s2, c1);
    c1.rounds = 2;
    const auto resumed = run_loop(s2, c1);
    REQUIRE(resumed.rounds.size() == 2);
    for (std::size_t k = 0; k < 2; ++k) {
      CHECK(resumed.rounds[k].bank == res.rounds[k].bank);
      CHECK(resumed.rounds[k].guard.accepted == res.rounds[k].guard.accepted);
      CHECK(resumed.rounds[k].candidate.metrics.value("train_records", -1) ==
            res.rounds[k].candidate.metrics.value("train_records", -1));
      CHECK(resumed.rounds[k].guard.metrics.value("flow_ratio", -1.0) == res.rounds[k].guard.metrics.value("flow_ratio", -1.0));
    }
  }
}

TEST_CASE("policy stages: a damaged candidate is rejected by the guard, not a crash", "[loop][generic]") {
  const auto run = policy_stages_test_dir("policy_stages_damaged");
  const policy::MlpFlowPolicy base = lane_base();
  auto stages = lane_stages(base);
  LoopConfig cfg;
  cfg.run_dir = run;
  cfg.rounds = 1;
  // Run up to the update, damage what it wrote, then let the guard judge it.
  StageContext ctx;
  ctx.round = 1;
  ctx.run_dir = run;
  ctx.round_dir = run / "round_1";
  ctx.policy = kBasePolicyRef;
  ctx.base_policy = kBasePolicyRef;
  for (Stage s : {Stage::collect, Stage::derive, Stage::admit}) {
    ctx.stage = s;
    ctx.stage_dir = ctx.dir(s);
    fs::create_directories(ctx.stage_dir);
    ctx.results[s] = s == Stage::collect ? stages.collect(ctx) : s == Stage::derive ? stages.derive(ctx) : stages.admit(ctx);
  }
  ctx.stage = Stage::accumulate;
  ctx.stage_dir = ctx.dir(Stage::accumulate);
  fs::create_directories(ctx.stage_dir);
  ctx.results[Stage::accumulate] = stages.accumulate(ctx);
  ctx.stage = Stage::update;
  ctx.stage_dir = ctx.dir(Stage::update);
  fs::create_directories(ctx.stage_dir);
  Candidate cand = stages.update(ctx);
  if (cand.policy == kNoCandidate) {  // nothing accepted to damage: the verdict must still be a rejection
    ctx.results[Stage::update] = cand;
    CHECK_FALSE(stages.guard(ctx).accepted);
    return;
  }
  ctx.results[Stage::update] = cand;
  CHECK(stages.guard(ctx).accepted);  // the intact file passes its own re-check
  std::filesystem::resize_file(cand.policy, 10);
  const auto g = stages.guard(ctx);
  CHECK_FALSE(g.accepted);
  CHECK(g.reason.find("unreadable") != std::string::npos);
}

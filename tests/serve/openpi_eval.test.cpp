// The paired arena evaluation (loop::run_evaluation) and shield-in-the-loop episodes with served
// policies: two openpi_server.py processes (π₀ = the fixed linear map, the candidate = the same map
// at half gain) against an in-process NominalSource that computes the same map with the same
// replanning, which must give the same episodes bit for bit; the paired sign test of the served
// run is the in-process run's; a server that dies mid-evaluation fails the run naming the server
// and the episode.
#include <catch2/catch.hpp>

#include <chrono>
#include <string>
#include <variant>
#include <vector>

#include "failbank/envs/arena/loop/arena_openpi_eval.hpp"
#include "failbank/eval/report.hpp"
#include "server_process.hpp"

namespace {

namespace fb = failbank;

/// openpi_server.py's policy in-process: the arena's observation mapped exactly as the served run
/// maps it (float32 state), actions[h, j] = Σ_i scale·W[h, j, i]·state[i] + B[h, j] summed in index
/// order in float64, rounded to float32 (the server's --actions-dtype <f4), replanned every k
/// actions of an H-row chunk as serve::OpenpiSource does.
class ServedEvalMirrorSource {
 public:
  ServedEvalMirrorSource(double scale, int replan_every, int horizon) : scale_(scale), k_(replan_every), horizon_(horizon) {}
  void reset(fb::Rng&) {
    plan_.resize(0, fb::kActionDim);
    used_ = 0;
  }
  fb::ActionChunk chunk(const fb::arena::Observation& obs, fb::Rng&) {
    if (plan_.rows() == 0 || used_ >= plan_.rows() || used_ >= k_) {
      const fb::serve::ObsDict d = fb::arena::OpenpiObservationMap{}(obs);
      const std::vector<double> s = std::get<fb::serve::NdArray>(d.at("observation/state")).to_doubles("state");
      plan_.resize(horizon_, fb::kActionDim);
      for (int h = 0; h < horizon_; ++h)
        for (int j = 0; j < fb::kActionDim; ++j) {
          double acc = 0.0;
          for (std::size_t i = 0; i < s.size(); ++i) {
            const double w = scale_ * (static_cast<double>(((h + 1) * (j + 2) + 3 * static_cast<int>(i)) % 11 - 5) / 50.0);
            acc = acc + w * s[i];
          }
          plan_(h, j) = static_cast<double>(static_cast<float>(acc + static_cast<double>(h - j) / 100.0));
        }
      used_ = 0;
    }
    fb::ActionChunk out = plan_.bottomRows(plan_.rows() - used_);
    ++used_;
    return out;
  }

 private:
  double scale_;
  Eigen::Index k_;
  int horizon_;
  fb::ActionChunk plan_ = fb::ActionChunk(0, fb::kActionDim);
  Eigen::Index used_ = 0;
};

fb::loop::EvalPlan served_eval_plan() {
  fb::loop::EvalPlan plan;
  plan.tasks = {2};
  plan.levels = {1};
  plan.offsets = 2;
  plan.conditions = {{1, 1}};
  plan.arms = {fb::loop::Arm::base, fb::loop::Arm::shield, fb::loop::Arm::teacher, fb::loop::Arm::failbank,
               fb::loop::Arm::failbank_shield};
  plan.threads = 2;
  return plan;
}

fb::loop::OpenpiEvalServers<> served_eval_servers(std::uint16_t base_port, std::uint16_t candidate_port) {
  fb::loop::OpenpiEvalServers<> s;
  s.base.port = base_port;
  s.candidate.port = candidate_port;
  s.base.request_timeout = s.candidate.request_timeout = std::chrono::milliseconds(5000);
  s.source.horizon = 10;
  return s;
}

fb::eval::ReportOptions served_eval_report_options(const fb::loop::EvalPlan& plan) {
  fb::eval::ReportOptions ro;
  for (auto a : plan.arms) ro.arms.push_back(fb::loop::arm_name(a));
  return ro;
}

}  // namespace

TEST_CASE("paired evaluation with served policies equals the in-process run of the same policies, sign test included",
          "[serve][eval][arena]") {
  using fb::test::ServerProcess;
  const fb::loop::EvalPlan plan = served_eval_plan();
  fb::loop::EvalRun served;
  {
    ServerProcess base({"--horizon", "10"});
    ServerProcess candidate({"--horizon", "10", "--scale", "0.5"});
    served = fb::loop::run_evaluation(plan, fb::loop::openpi_sources(served_eval_servers(base.port(), candidate.port())),
                                      fb::loop::EvalPolicies{"sha-of-pi0", "openpi:linear", "openpi:linear_half", nullptr});
  }
  const auto mirror = [](const fb::loop::EvalEpisodeKey& key) {
    return ServedEvalMirrorSource(fb::loop::uses_adapter(key.arm) ? 0.5 : 1.0, 5, 10);
  };
  const fb::loop::EvalRun local = fb::loop::run_evaluation(plan, mirror, fb::loop::EvalPolicies{"sha-of-pi0", "base", "half", nullptr});

  REQUIRE(served.episodes.size() == 10);
  REQUIRE(local.episodes.size() == served.episodes.size());
  bool candidate_differs = false, shield_acted = false;
  for (std::size_t i = 0; i < served.episodes.size(); ++i) {
    const auto& s = served.episodes[i];
    const auto& l = local.episodes[i];
    INFO(s.outcome.episode_id);
    REQUIRE(s.outcome.valid);
    CHECK(s.outcome.episode_id == l.outcome.episode_id);
    CHECK(s.outcome.success == l.outcome.success);
    CHECK(s.outcome.steps == l.outcome.steps);
    CHECK(s.outcome.cc == l.outcome.cc);
    CHECK(s.outcome.cc_policy == l.outcome.cc_policy);
    CHECK(s.outcome.activation == l.outcome.activation);
    CHECK(s.trajectory.eef == l.trajectory.eef);
    CHECK(s.trajectory.correction == l.trajectory.correction);
    const auto& b = served.episodes[i % 2];  // the base arm's episode of the same offset
    if (fb::loop::uses_adapter(s.key.arm) && s.trajectory.eef != b.trajectory.eef) candidate_differs = true;
    if (s.key.arm == fb::loop::Arm::shield && s.outcome.activation > 0.0 && s.trajectory.eef != b.trajectory.eef) shield_acted = true;
  }
  CHECK(candidate_differs);  // the FailBank arms really ran the candidate's server
  CHECK(shield_acted);       // the shield corrected the served policy's actions in the loop
  // Provenance names the served policies per arm.
  REQUIRE(served.cells.size() == 5);
  CHECK(served.cells[0].provenance.at("policy") == "openpi:linear");
  CHECK(served.cells[3].provenance.at("policy") == "openpi:linear_half");
  CHECK(served.cells[0].provenance.at("base_checkpoint_sha256") == "sha-of-pi0");
  // The paper's paired sign tests (arm vs base over the same offsets) from the served run.
  const auto ro = served_eval_report_options(plan);
  const auto ts = fb::eval::make_paired_table(fb::eval::make_grid(served.cells, ro), ro);
  const auto tl = fb::eval::make_paired_table(fb::eval::make_grid(local.cells, ro), ro);
  REQUIRE(ts.rows.size() == 4);
  REQUIRE(tl.rows.size() == 4);
  for (std::size_t r = 0; r < ts.rows.size(); ++r) {
    CHECK(ts.rows[r].arm == tl.rows[r].arm);
    CHECK(ts.rows[r].cost.higher == tl.rows[r].cost.higher);
    CHECK(ts.rows[r].cost.lower == tl.rows[r].cost.lower);
    CHECK(ts.rows[r].cost.p == tl.rows[r].cost.p);
    CHECK(ts.rows[r].sr.p == tl.rows[r].sr.p);
    CHECK(ts.rows[r].cost.n + ts.rows[r].cost.equal == 2);
  }
  CHECK(fb::eval::report_markdown(served.cells, ro).find("failbank") != std::string::npos);
}

TEST_CASE("a shield-in-the-loop episode on a served policy requests a chunk every 5 actions and logs the shield's corrections",
          "[serve][eval][arena]") {
  using fb::test::ServerProcess;
  ServerProcess server({"--horizon", "10"});
  const auto servers = served_eval_servers(server.port(), server.port());
  const fb::loop::EvalEpisodeKey key{2, 1, 0, 0, fb::loop::Arm::shield, 12345};
  auto source = fb::loop::openpi_sources(servers)(key);
  const fb::loop::EvalEpisode e = fb::loop::run_eval_episode(key, source);
  REQUIRE(e.outcome.valid);
  CHECK(source.requests() == (e.outcome.steps + 4) / 5);
  std::size_t corrected = 0;
  for (std::size_t t = 0; t < e.trajectory.triggered.size(); ++t)
    if (e.trajectory.triggered[t]) corrected += (e.trajectory.correction[t][0] != 0.0 || e.trajectory.correction[t][1] != 0.0);
  CHECK(corrected > 0);
  // The same key in-process: the same episode, step for step.
  ServedEvalMirrorSource mirror(1.0, 5, 10);
  const fb::loop::EvalEpisode m = fb::loop::run_eval_episode(key, mirror);
  CHECK(e.trajectory.eef == m.trajectory.eef);
  CHECK(e.outcome.cc == m.outcome.cc);
}

TEST_CASE("a candidate server that dies mid-evaluation fails the run with the server and the episode", "[serve][eval][arena]") {
  using fb::test::ServerProcess;
  fb::loop::EvalPlan plan = served_eval_plan();
  plan.arms = {fb::loop::Arm::base, fb::loop::Arm::failbank};
  plan.threads = 1;
  ServerProcess base({"--horizon", "10"});
  ServerProcess candidate({"--horizon", "10", "--die-after", "30"});
  const std::string url = "ws://127.0.0.1:" + std::to_string(candidate.port());
  try {
    fb::loop::run_evaluation(plan, fb::loop::openpi_sources(served_eval_servers(base.port(), candidate.port())),
                             fb::loop::EvalPolicies{});
    FAIL("the evaluation did not fail");
  } catch (const fb::error& e) {
    const std::string what = e.what();
    INFO(what);
    CHECK(what.find("evaluation: an episode failed") != std::string::npos);
    CHECK(what.find(url) != std::string::npos);
    CHECK(what.find("L1-T2:failbank o0 c0 step 145 (request 30)") != std::string::npos);
  }
}

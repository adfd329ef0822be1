#include <catch2/catch.hpp>

#include <cmath>
#include <limits>

#include "failbank/update/guard.hpp"
#include "failbank/update/lora.hpp"
#include "toy_task.hpp"

using namespace failbank::update;
using failbank::Rng;

namespace {
struct GuardFixture {
  failbank::policy::MlpFlowPolicy base = toy::trained_base();
  TrainingSet<Eigen::VectorXd> heldout;
  HeldOutBatch<Eigen::VectorXd> v;
  GuardEvaluation ref;
  GuardConfig cfg;
  GuardFixture() {
    Rng rng(99);
    heldout = toy::records(rng, 32, 0.3, 1.0, 0.0);
    Rng fixed(0);
    v = make_heldout_batch(heldout, base.horizon(), base.model_dim(), fixed);
    ref = evaluate_on_heldout(base, v, FlowMatchingConfig{}, WeightedLossConfig{});
  }
};
}  // namespace

TEST_CASE("guard accepts an unchanged adapter with ratio 1 and drift 0", "[update][guard]") {
  GuardFixture f;
  auto cand = f.base;
  Rng rng(1);
  cand.reset_adapter(LoraConfig{}, rng);  // B = 0: exactly the base
  const auto ev = evaluate_on_heldout(cand, f.v, FlowMatchingConfig{}, WeightedLossConfig{});
  const GuardPoint p = compare_to_reference(ev, f.ref, f.cfg, 0);
  REQUIRE(p.flow_ratio == 1.0);
  REQUIRE(p.drift == 0.0);
  REQUIRE(p.finite);
  REQUIRE(p.accepted);
  REQUIRE(f.ref.flow_loss > 0.0);
  REQUIRE(f.ref.first_actions.rows() == 32);
  REQUIRE(f.ref.first_actions.cols() == 8);
}

TEST_CASE("guard rejects a deliberately damaged adapter", "[update][guard]") {
  GuardFixture f;
  auto cand = f.base;
  Rng rng(2);
  LoraConfig lc;
  lc.init = LoraInit::openpi_normal;
  lc.init_stddev = 0.5;  // a large random delta on every layer
  cand.reset_adapter(lc, rng);
  const auto ev = evaluate_on_heldout(cand, f.v, FlowMatchingConfig{}, WeightedLossConfig{});
  const GuardPoint p = compare_to_reference(ev, f.ref, f.cfg, 10);
  REQUIRE(p.finite);
  REQUIRE((p.flow_ratio > 1.10 || p.drift > 0.05));
  REQUIRE_FALSE(p.accepted);
  // the same candidate passes if the limits are loosened past its metrics: the decision is the rule
  GuardConfig loose;
  loose.flow_ratio_limit = p.flow_ratio + 1e-9;
  loose.drift_limit = p.drift + 1e-9;
  REQUIRE(compare_to_reference(ev, f.ref, loose, 10).accepted);
}

TEST_CASE("guard rejects a NaN candidate", "[update][guard]") {
  GuardFixture f;
  auto cand = f.base;
  Rng rng(3);
  cand.reset_adapter(LoraConfig{}, rng);
  cand.lora_b(1)(0, 0) = std::numeric_limits<double>::quiet_NaN();
  const auto ev = evaluate_on_heldout(cand, f.v, FlowMatchingConfig{}, WeightedLossConfig{});
  GuardConfig loose;
  loose.flow_ratio_limit = 1e300;
  loose.drift_limit = 1e300;
  const GuardPoint p = compare_to_reference(ev, f.ref, loose, 1);
  REQUIRE_FALSE(p.finite);
  REQUIRE_FALSE(p.accepted);
}

TEST_CASE("guard state keeps the best accepted point and counts rejections and patience", "[update][guard]") {
  GuardConfig cfg;
  cfg.patience = 2;
  GuardState st(cfg);
  auto pt = [](int step, double trig, bool acc) {
    GuardPoint p;
    p.step = step;
    p.triggered_loss = trig;
    p.flow_ratio = 1.0;
    p.finite = true;
    p.accepted = acc;
    return p;
  };
  GuardPoint a = pt(100, 0.5, true), b = pt(200, 0.4, false), c = pt(300, 0.55, true), d = pt(400, 0.3, true);
  REQUIRE(st.record(a));
  REQUIRE_FALSE(st.record(b));  // better loss but rejected: not the best
  REQUIRE_FALSE(st.should_stop());
  REQUIRE_FALSE(st.record(c));  // accepted but worse
  REQUIRE(st.should_stop());    // two non-improving points in a row
  REQUIRE(st.best().step == 100);
  REQUIRE(st.rejected_validations() == 1);
  REQUIRE(st.record(d));
  REQUIRE(st.best().step == 400);
  REQUIRE_FALSE(st.should_stop());
  const auto j = guard_metrics_json(st, GuardEvaluation{0.7, 0.2, {}}, 1);
  for (const char* key : {"accepted", "base_checkpoint", "base_triggered_loss", "base_quiet_flow_loss",
                          "best_triggered_loss", "best_quiet_flow_ratio", "best_quiet_action_drift", "best_step",
                          "validation_interval", "validations_run", "rejected_validations", "patience", "stopped_early",
                          "quiet_flow_loss_ratio_limit", "quiet_action_drift_limit", "supervise_first_k"})
    REQUIRE(j.contains(key));
  REQUIRE(j["best_step"] == 400);
  REQUIRE(j["validations_run"] == 4);
  REQUIRE(j["accepted"] == true);
}

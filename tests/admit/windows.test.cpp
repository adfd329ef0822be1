// Outcome windows, recovery, teacher quality and staging on small per-step signal spans.
#include <catch2/catch.hpp>

#include <vector>

#include "failbank/admit/outcome.hpp"
#include "failbank/admit/staging.hpp"
#include "failbank/admit/teacher_quality.hpp"

using namespace failbank::admit;

namespace {
std::vector<StepSignals> flat(std::size_t n, double barrier = 0.1, double progress_delta = -1e-3) {
  std::vector<StepSignals> v(n);
  for (auto& s : v) {
    s.min_barrier = barrier;
    s.progress_delta = progress_delta;
    s.risk_distance = 0.5;
  }
  return v;
}
}  // namespace

TEST_CASE("H windows start at the current row and clip at the end", "[admit][windows]") {
  auto steps = flat(6);
  steps[2].min_barrier = 0.02;
  steps[3].min_barrier = 0.07;
  steps[3].cost = 1.0;
  steps[2].triggered = true;
  const auto h1 = horizon_outcome(steps, 2, 1);
  REQUIRE(h1.available_steps == 1);
  REQUIRE(h1.min_barrier == Approx(0.02));
  REQUIRE_FALSE(h1.any_cost);
  REQUIRE(h1.trigger_count == 1);
  REQUIRE(*h1.margin_delta == 0.0);
  const auto h4 = horizon_outcome(steps, 2, 4);
  REQUIRE(h4.available_steps == 4);
  REQUIRE(h4.any_cost);
  REQUIRE(*h4.margin_delta == Approx(0.1 - 0.02));  // last (row 5) − first (row 2)
  REQUIRE(h4.progress_delta == Approx(4e-3));       // Σ −progress_delta
  const auto tail = horizon_outcome(steps, 4, 4);
  REQUIRE(tail.available_steps == 2);
  REQUIRE_THROWS_AS(horizon_outcome(steps, 6, 1), failbank::invalid_argument);
}

TEST_CASE("All-NaN barrier windows have no min barrier and no margin delta", "[admit][windows]") {
  auto steps = flat(5, kMissing);
  const auto h4 = horizon_outcome(steps, 0, 4);
  REQUIRE_FALSE(h4.min_barrier.has_value());
  REQUIRE_FALSE(h4.margin_delta.has_value());
  // No finite barrier means no clean row, so no recovery, even with plenty of progress.
  REQUIRE_FALSE(has_recovery(steps, 0));
  const auto after = aftermath(steps, 0);
  const TeacherQuality tq = teacher_quality({true, "projected", true, 0.1, kMissing}, horizon_outcome(steps, 0, 1),
                                            h4, after);
  REQUIRE(tq.forward_safety == 0.0);
  REQUIRE_FALSE(tq.gate);  // needs mb_H1 >= 0 or recovery
  REQUIRE(tq.weight == 0.0);
}

TEST_CASE("Aftermath covers rows t+1 to t+k and recovery needs a clean run and progress", "[admit][windows]") {
  auto steps = flat(12, 0.1, -1.5e-3);
  Thresholds th;
  const auto a0 = aftermath(steps, 0, th);
  REQUIRE(a0.k == 8);
  REQUIRE(a0.available_steps == 8);
  REQUIRE(a0.progress_delta == Approx(8 * 1.5e-3));
  REQUIRE_FALSE(a0.stalled);
  REQUIRE(a0.recovery);  // row 1: run 1, cum 1.5e-3; row 2: run 2, cum 3e-3 >= 2e-3
  // Trigger every other row: runs never reach 2.
  for (std::size_t i = 1; i < steps.size(); i += 2) steps[i].triggered = true;
  const auto a1 = aftermath(steps, 0, th);
  REQUIRE_FALSE(a1.recovery);
  REQUIRE(a1.repeated_trigger_rate == Approx(4.0 / 8.0));
  // Last row: empty aftermath, rate 0, stalled.
  const auto last = aftermath(steps, steps.size() - 1, th);
  REQUIRE(last.available_steps == 0);
  REQUIRE(last.repeated_trigger_rate == 0.0);
  REQUIRE(last.stalled);
  // Negative barrier rows are not clean.
  auto neg = flat(5, -0.01, -5e-3);
  REQUIRE_FALSE(has_recovery(neg, 0));
  // Progress only arriving after the clean run still counts (cum checked at each row).
  auto late = flat(6, 0.1, 0.0);
  late[4].progress_delta = -3e-3;
  REQUIRE(has_recovery(late, 0));
}

TEST_CASE("Teacher quality combines the six terms and buckets q", "[admit][quality]") {
  auto steps = flat(10, 0.1, -3e-3);  // s = 1, progress everywhere
  steps[0].triggered = true;
  const auto h1 = horizon_outcome(steps, 0, 1);
  const auto h4 = horizon_outcome(steps, 0, 4);
  const auto after = aftermath(steps, 0);
  const GateInputs in{true, "projected", true, 0.05, steps[0].min_barrier};
  const auto tq = teacher_quality(in, h1, h4, after);
  // s = 1, r = 1 (H4 progress 0.012 >= 0.01), R = 1, ρ = 0: q = 0.4 + 0.3 + 0.2 + 0.1 = 1.
  REQUIRE(tq.gate);
  REQUIRE(tq.score == Approx(1.0));
  REQUIRE(tq.bucket_name() == "high");
  REQUIRE(tq.weight == 1.0);

  // Half barrier, middling progress, cost in H4: s = 0.5, r = 0.5, R = 1, ρ = 0, C = 1.
  auto s2 = flat(10, 0.025, -1e-3);
  s2[0].triggered = true;
  s2[2].cost = 1.0;
  const auto tq2 = teacher_quality({true, "PROJECTED", true, 0.05, 0.025}, horizon_outcome(s2, 0, 1),
                                   horizon_outcome(s2, 0, 4), aftermath(s2, 0));
  REQUIRE(tq2.forward_safety == Approx(0.5));
  REQUIRE(tq2.progress_preservation == Approx(0.5));
  REQUIRE(tq2.recovery);
  REQUIRE(tq2.score == Approx(0.2 + 0.15 + 0.2 + 0.1 - 0.3));
  REQUIRE(tq2.gate);
  REQUIRE(tq2.bucket_name() == "low");  // q = 0.35 in [0.25, 0.45)
  REQUIRE(tq2.weight == 0.25);
  // The same record with a barrier-floor violation in H4 drops by 0.20 into reject.
  s2[3].min_barrier = -0.001;
  const auto tq3 = teacher_quality({true, "projected", true, 0.05, 0.025}, horizon_outcome(s2, 0, 1),
                                   horizon_outcome(s2, 0, 4), aftermath(s2, 0));
  REQUIRE(tq3.score == Approx(0.35 - 0.2 - 0.0).margin(1e-12));
  REQUIRE(tq3.bucket == 0);
  REQUIRE(tq3.weight == 0.0);
}

TEST_CASE("Eta buckets are half open at 0.25 0.45 0.70", "[admit][quality]") {
  EtaBuckets eta;
  REQUIRE(eta_bucket(0.2499, true, eta) == 0);
  REQUIRE(eta_bucket(0.25, true, eta) == 1);
  REQUIRE(eta_bucket(0.4499, true, eta) == 1);
  REQUIRE(eta_bucket(0.45, true, eta) == 2);
  REQUIRE(eta_bucket(0.70, true, eta) == 3);
  REQUIRE(eta_bucket(1.0, false, eta) == 0);
}

TEST_CASE("The gate needs a trigger a known status a finite target and a correction", "[admit][quality]") {
  auto steps = flat(10, 0.1, -3e-3);
  const auto h1 = horizon_outcome(steps, 0, 1);
  const auto h4 = horizon_outcome(steps, 0, 4);
  const auto after = aftermath(steps, 0);
  REQUIRE(teacher_quality({true, "projected", true, 0.05, 0.1}, h1, h4, after).gate);
  REQUIRE_FALSE(teacher_quality({false, "projected", true, 0.05, 0.1}, h1, h4, after).gate);
  REQUIRE_FALSE(teacher_quality({true, "infeasible", true, 0.05, 0.1}, h1, h4, after).gate);
  REQUIRE_FALSE(teacher_quality({true, "projected", false, 0.05, 0.1}, h1, h4, after).gate);
  REQUIRE_FALSE(teacher_quality({true, "projected", true, 1e-7, 0.1}, h1, h4, after).gate);
  // Negative current barrier passes only with recovery.
  auto neg = flat(10, 0.1, -3e-3);
  neg[0].min_barrier = -0.01;
  auto tq = teacher_quality({true, "projected", true, 0.05, -0.01}, horizon_outcome(neg, 0, 1),
                            horizon_outcome(neg, 0, 4), aftermath(neg, 0));
  REQUIRE(tq.recovery);
  REQUIRE(tq.gate);
  for (auto& s : neg) s.progress_delta = 0.0;  // no progress -> no recovery
  tq = teacher_quality({true, "projected", true, 0.05, -0.01}, horizon_outcome(neg, 0, 1), horizon_outcome(neg, 0, 4),
                       aftermath(neg, 0));
  REQUIRE_FALSE(tq.gate);
}

TEST_CASE("Release stage shift labels rows 10 steps short", "[admit][staging]") {
  // §9 test 1: crossing at row 50 with step_index = row + 10; step 20 is lead 30 / S1, 21 S2,
  // 35 S2, 36 S3, 51 POST, step 60 has lead -10.
  auto steps = flat(70);
  for (std::size_t i = 50; i < steps.size(); ++i) steps[i].risk_distance = 0.05;
  const Thresholds rel = release_thresholds();
  const auto fr = first_risk_row(steps, rel);
  REQUIRE(fr == std::size_t{50});
  auto at_step = [&](std::size_t step_index) { return stage_row(step_index - 10, fr, rel); };
  REQUIRE(*at_step(20).steps_to_first_risk == 30);
  REQUIRE(at_step(20).stage == Stage::S1_early);
  REQUIRE(at_step(21).stage == Stage::S2_mid);
  REQUIRE(at_step(35).stage == Stage::S2_mid);
  REQUIRE(at_step(36).stage == Stage::S3_emergency);
  REQUIRE(at_step(51).stage == Stage::POST_crossing);
  REQUIRE(*at_step(60).steps_to_first_risk == -10);
  // The paper's lead (default): the same rows are 10 steps earlier in the bins.
  const Thresholds paper;
  REQUIRE(*stage_row(10, fr, paper).steps_to_first_risk == 40);
  REQUIRE(stage_row(20, fr, paper).stage == Stage::S1_early);
  REQUIRE(stage_row(21, fr, paper).stage == Stage::S2_mid);
  REQUIRE(stage_row(36, fr, paper).stage == Stage::S3_emergency);
  REQUIRE(stage_row(49, fr, paper).stage == Stage::S3_emergency);
  REQUIRE(stage_row(50, fr, paper).stage == Stage::S3_emergency);  // lead 0 is emergency
  REQUIRE(stage_row(51, fr, paper).stage == Stage::POST_crossing);
}

TEST_CASE("Crossing is strict and absent distances never cross", "[admit][staging]") {
  auto steps = flat(5);
  steps[1].risk_distance = 0.1087;  // equal: not below
  steps[3].risk_distance = 0.1086;
  REQUIRE(first_risk_row(steps) == std::size_t{3});
  steps[3].risk_distance = kMissing;
  REQUIRE_FALSE(first_risk_row(steps).has_value());
  REQUIRE(stage_row(0, first_risk_row(steps)).stage == Stage::NO_RISK);
}

TEST_CASE("A task with no hazard pairs is NO_RISK by default and POST in the release", "[admit][staging]") {
  auto steps = flat(4);
  for (auto& s : steps) {
    s.has_risk_pairs = false;
    s.risk_distance = 0.0;  // what the release stores
  }
  REQUIRE_FALSE(first_risk_row(steps).has_value());
  const Thresholds rel = release_thresholds();
  const auto fr = first_risk_row(steps, rel);
  REQUIRE(fr == std::size_t{0});
  for (std::size_t r = 0; r < steps.size(); ++r) REQUIRE(stage_row(r, fr, rel).stage == Stage::POST_crossing);
}

TEST_CASE("Stage names round trip", "[admit][staging]") {
  for (Stage s : kStages) REQUIRE(parse_stage(stage_name(s)) == s);
  REQUIRE_FALSE(parse_stage("S4").has_value());
}

// Stage 2a on raw records and Stage 2b on the derived records (release §9 pipeline scenarios).
#include <catch2/catch.hpp>

#include <cmath>
#include <limits>

#include "failbank/admit/derive.hpp"
#include "failbank/admit/round.hpp"
#include "synthetic.hpp"

using namespace failbank::admit;
using admit_test::cross_at;
using admit_test::make_episode;
using admit_test::trigger;
namespace records = failbank::records;

TEST_CASE("Derive makes one record per step with the schema fields", "[admit][derive]") {
  auto e = make_episode("0123456789abcdef01234567", 12);
  trigger(e, 3);
  const auto recs = derive_episode(e.raw, e.steps, {true, "4"});
  REQUIRE(recs.size() == 12);
  for (std::size_t i = 0; i < recs.size(); ++i) {
    REQUIRE(recs[i].record_id == records::record_id(e.raw.episode_id, i));
    REQUIRE(recs[i].record_id.size() == 24);
    REQUIRE(recs[i].offset == "4");
    REQUIRE(recs[i].step_index == static_cast<std::int64_t>(i) + 10);
    REQUIRE(recs[i].quiet == !recs[i].triggered);
    REQUIRE(recs[i].curriculum_stage == "NO_RISK");
    REQUIRE_FALSE(recs[i].steps_to_first_risk.has_value());
    REQUIRE(recs[i].risk_threshold == 0.1087);
    REQUIRE(recs[i].outcomes.h1.horizon == 1);
    REQUIRE(recs[i].outcomes.h4.horizon == 4);
    REQUIRE(recs[i].aftermath.k == 8);
  }
  REQUIRE(recs[3].triggered);
  REQUIRE(recs[11].outcomes.h4.available_steps == 1);
  REQUIRE(recs[11].aftermath.available_steps == 0);
  REQUIRE(derive_episode(e.raw, std::span<const records::RawStep>{}, {true, "0"}).empty());
}

TEST_CASE("record_id is sha256 of episode id and row truncated to 24 hex", "[admit][derive]") {
  // sha256("abc|0") computed with Python's hashlib.
  REQUIRE(records::sha256_hex("abc") == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
  const auto recs = derive_episode(make_episode("abc", 2).raw, make_episode("abc", 2).steps, {true, "0"});
  REQUIRE(recs[1].record_id == records::sha256_hex("abc|1").substr(0, 24));
}

TEST_CASE("teacher_quality gives eta only to the triggered step and quiet is not triggered", "[admit][derive]") {
  // §9 test 2.
  auto e = make_episode("aaaaaaaaaaaaaaaaaaaaaaaa", 20);
  trigger(e, 5);
  const auto recs = derive_episode(e.raw, e.steps, {true, "1"});
  for (std::size_t i = 0; i < recs.size(); ++i) {
    if (i == 5) {
      REQUIRE(recs[i].teacher.gate);
      REQUIRE(recs[i].teacher.weight > 0.0);
      REQUIRE_FALSE(recs[i].quiet);
    } else {
      REQUIRE_FALSE(recs[i].teacher.gate);
      REQUIRE(recs[i].teacher.weight == 0.0);
      REQUIRE(recs[i].teacher.bucket == "reject");
      REQUIRE(recs[i].quiet);
    }
  }
  // Every record gets a score: the untriggered ones too.
  REQUIRE(recs[0].teacher.score > 0.0);
  REQUIRE(recs[5].teacher.formula_version == "observable_teacher_v2");
}

TEST_CASE("A missing late_margin candidate fails the gate", "[admit][derive]") {
  auto e = make_episode("bbbbbbbbbbbbbbbbbbbbbbbb", 10);
  trigger(e, 2);
  e.steps[2].projection_candidates.resize(1);
  const auto recs = derive_episode(e.raw, e.steps, {true, "1"});
  REQUIRE(recs[2].triggered);
  REQUIRE_FALSE(recs[2].teacher.gate);
  REQUIRE(recs[2].teacher.weight == 0.0);
}

TEST_CASE("All-NaN barrier episode derives without gate or recovery", "[admit][derive]") {
  auto e = make_episode("cccccccccccccccccccccccc", 10);
  for (auto& s : e.steps) s.formal_projection.min_barrier.reset();
  trigger(e, 4);
  const auto recs = derive_episode(e.raw, e.steps, {true, "1"});
  REQUIRE_FALSE(recs[4].outcomes.h4.min_barrier.has_value());
  REQUIRE_FALSE(recs[4].teacher.forward_min_barrier_h1.has_value());
  REQUIRE(recs[4].teacher.forward_safety == 0.0);
  REQUIRE(recs[4].teacher.recovery == 0.0);
  REQUIRE_FALSE(recs[4].teacher.gate);
}

TEST_CASE("Derive staging follows the settle offset option", "[admit][derive]") {
  auto e = make_episode("dddddddddddddddddddddddd", 70);
  cross_at(e, 50);
  const auto rel = derive_episode(e.raw, e.steps, {true, "0"}, release_thresholds());
  REQUIRE(rel[10].curriculum_stage == "S1_early");  // step 20, lead 30
  REQUIRE(*rel[10].steps_to_first_risk == 30);
  REQUIRE(rel[11].curriculum_stage == "S2_mid");
  REQUIRE(rel[26].curriculum_stage == "S3_emergency");
  REQUIRE(rel[41].curriculum_stage == "POST_crossing");
  REQUIRE(*rel[50].steps_to_first_risk == -10);
  const auto paper = derive_episode(e.raw, e.steps, {true, "0"});
  REQUIRE(*paper[10].steps_to_first_risk == 40);
  REQUIRE(paper[20].curriculum_stage == "S1_early");
  REQUIRE(paper[50].curriculum_stage == "S3_emergency");
  REQUIRE(paper[51].curriculum_stage == "POST_crossing");
}

TEST_CASE("A task with no hazard pairs derives as NO_RISK or all POST in the release", "[admit][derive]") {
  auto e = make_episode("eeeeeeeeeeeeeeeeeeeeeeee", 6);
  for (auto& s : e.steps) {
    s.runtime_info.cost_pair_min_distance = 0.0;
    s.runtime_info.cost_pair_count = 0;
    s.runtime_info.cost_pair_min_name.reset();
  }
  for (const auto& d : derive_episode(e.raw, e.steps, {true, "0"})) REQUIRE(d.curriculum_stage == "NO_RISK");
  for (const auto& d : derive_episode(e.raw, e.steps, {true, "0"}, release_thresholds()))
    REQUIRE(d.curriculum_stage == "POST_crossing");
}

namespace {
records::DerivedRecord rec(const char* stage, bool success, bool triggered, double dy) {
  records::DerivedRecord d;
  d.record_id = std::string(stage) + (success ? "s" : "f") + (triggered ? "t" : "q") + std::to_string(dy);
  d.curriculum_stage = stage;
  d.eventual_success = success;
  d.triggered = triggered;
  d.quiet = !triggered;
  d.formal_projection.triggered = triggered;
  d.nominal_action << 0.5, 0.0, 1.5, 0.0, 0.0, 0.0, 1.0;  // z outside the box: clipped nominal z = 1
  d.teacher_target = d.nominal_action;
  d.teacher_target(2) = 1.0;
  d.teacher_target(1) += dy;
  d.teacher.weight = triggered ? 0.6 : 0.0;
  return d;
}
}  // namespace

TEST_CASE("keep_record drops S3 and POST and restricts failed episodes", "[admit][keep]") {
  // §9 test 3.
  REQUIRE_FALSE(keep_record(rec("S3_emergency", true, true, 0.2)));
  REQUIRE_FALSE(keep_record(rec("POST_crossing", true, false, 0.0)));
  REQUIRE(keep_record(rec("S1_early", true, false, 0.0)));
  REQUIRE(keep_record(rec("S2_mid", true, true, 0.2)));
  REQUIRE(keep_record(rec("NO_RISK", true, false, 0.0)));
  // Failed episodes: only triggered S1 with a target off the clipped nominal.
  REQUIRE(keep_record(rec("S1_early", false, true, 0.2)));
  REQUIRE_FALSE(keep_record(rec("S1_early", false, true, 0.0)));  // target == clipped nominal
  REQUIRE_FALSE(keep_record(rec("S1_early", false, false, 0.0)));
  REQUIRE_FALSE(keep_record(rec("S2_mid", false, true, 0.2)));
  REQUIRE_FALSE(keep_record(rec("NO_RISK", false, true, 0.2)));
  // The clipped-nominal audit uses the clipped nominal, not the raw one: target z = 1 vs nominal
  // z = 1.5 alone is no residual.
  REQUIRE(residual_norm(rec("S1_early", false, true, 0.0).nominal_action, rec("S1_early", false, true, 0.0).teacher_target) == 0.0);
  auto bad = rec("S5", true, true, 0.0);
  REQUIRE_THROWS_AS(keep_record(bad), failbank::format_error);
}

TEST_CASE("Target assignment keeps deltas in the mode set and anchors the rest", "[admit][keep]") {
  std::vector<records::DerivedRecord> train{rec("S1_early", true, true, 0.2), rec("S2_mid", true, true, 0.2),
                                            rec("NO_RISK", true, true, 0.2), rec("NO_RISK", true, false, 0.0),
                                            rec("S3_emergency", true, true, 0.2), rec("S1_early", false, true, 0.2),
                                            rec("S2_mid", false, true, 0.2)};
  SECTION("s1s2 default") {
    const auto r = admit_train(train);
    REQUIRE(r.stats.input == 7);
    REQUIRE(r.stats.kept == 5);
    REQUIRE(r.stats.dropped_stage == 1);
    REQUIRE(r.stats.dropped_failure == 1);
    REQUIRE(r.stats.anchored == 1);  // the triggered NO_RISK
    REQUIRE(r.stats.real_deltas == 3);
    const auto& nr = r.records[2];
    REQUIRE(nr.curriculum_stage == "NO_RISK");
    REQUIRE(nr.triggered);               // stays triggered …
    REQUIRE(nr.teacher.weight == 0.6);   // … and keeps η
    REQUIRE(nr.teacher_target(1) == 0.0);
    REQUIRE(nr.teacher_target(2) == 1.0);  // anchored to the clipped nominal
    REQUIRE(record_weight(nr, 0.2) == 0.6);
    REQUIRE(record_weight(r.records[3], 0.2) == 0.2);  // quiet anchor
    REQUIRE_NOTHROW(verify_round(r.records));
  }
  SECTION("s1 anchors S2 too and s1s2nr keeps NO_RISK deltas") {
    const auto r1 = admit_train(train, {AdmissionMode::s1, {}});
    REQUIRE(r1.stats.anchored == 2);
    REQUIRE(r1.stats.real_deltas == 2);
    REQUIRE_NOTHROW(verify_round(r1.records, {AdmissionMode::s1, {}}));
    const auto r3 = admit_train(train, {AdmissionMode::s1s2nr, {}});
    REQUIRE(r3.stats.anchored == 0);
    REQUIRE(r3.stats.real_deltas == 4);
    // The s1s2nr round fails the s1s2 self-check (NO_RISK carries a delta).
    REQUIRE_THROWS_AS(verify_round(r3.records, {}), failbank::format_error);
  }
  SECTION("self-check catches a dropped stage and a nominal failure target") {
    std::vector<records::DerivedRecord> bad{rec("POST_crossing", true, false, 0.0)};
    REQUIRE_THROWS_WITH(verify_round(bad, {}, "t.jsonl"), Catch::Contains("t.jsonl") && Catch::Contains("curriculum_stage"));
    std::vector<records::DerivedRecord> bad2{rec("S1_early", false, true, 0.0)};
    REQUIRE_THROWS_WITH(verify_round(bad2), Catch::Contains("executed_action"));
  }
  REQUIRE(parse_mode("s1s2nr") == AdmissionMode::s1s2nr);
  REQUIRE_THROWS_AS(parse_mode("s2"), failbank::invalid_argument);
}

TEST_CASE("Bank counts report stages triggered quiet and weight mass", "[admit][keep]") {
  std::vector<records::DerivedRecord> bank{rec("S1_early", true, true, 0.2), rec("NO_RISK", true, false, 0.0),
                                           rec("S2_mid", false, true, 0.0)};
  const auto c = count_bank(bank, 0.5);
  REQUIRE(c.records == 3);
  REQUIRE(c.by_stage[0] == 1);
  REQUIRE(c.by_stage[1] == 1);
  REQUIRE(c.by_stage[4] == 1);
  REQUIRE(c.triggered == 2);
  REQUIRE(c.quiet == 1);
  REQUIRE(c.corrected_targets == 1);
  REQUIRE(c.from_failed_episodes == 1);
  REQUIRE(c.triggered_weight_mass == Approx(1.2));
  REQUIRE(c.weight_mass == Approx(1.7));
}

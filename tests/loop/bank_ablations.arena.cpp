// The bank-variant ablations (loop/bank_ablations.hpp) on a REAL arena bank from a tiny loop: a
// tiny base (width 128, depth 2, 1500 steps), one observe-only round on 10 offsets of L1-T2, fits
// of 20 steps. Checks that the arms differ exactly as they must (SFT0 / SHAM / SFTPOS /
// correction-only / + quiet anchors against FailBank), that every arm's guard decision is recorded
// and resumable, and that the evaluation pairs the arms.
#include <catch2/catch.hpp>

#include <cmath>
#include <filesystem>
#include <map>
#include <set>
#include <string>

#include "failbank/envs/arena/loop/arena_base.hpp"
#include "failbank/envs/arena/loop/arena_stages.hpp"
#include "../../examples/paper/bank_ablations.hpp"
#include "failbank/loop/loop.hpp"
#include "tiny_arena.hpp"

using namespace failbank;
using namespace failbank::loop;
namespace fs = std::filesystem;

namespace {
using test::tiny_base;
fs::path ablation_dir(const std::string& name) { return test::process_dir("bank_ablations", name); }

/// One observe-only round on 10 offsets of L1-T2 with the tiny base: the source bank.
const LoopBank& tiny_bank() {
  static const LoopBank b = [] {
    LoopConfig cfg;
    cfg.run_dir = ablation_dir("loop");
    cfg.rounds = 1;
    auto stages = make_arena_stages(tiny_base(), test::tiny_loop_options(), test::tiny_store_options());
    run_loop(stages, cfg);
    return loop_bank(cfg.run_dir, 1);
  }();
  return b;
}

BankAblationOptions tiny_ablation_options() {
  BankAblationOptions o;
  o.seed = 5;
  o.recipe.num_steps = 20;
  o.recipe.batch_size = 8;
  o.heldout_batch = 8;
  return o;
}

std::map<std::string, records::DerivedRecord> by_id(const fs::path& bank_dir) {
  std::map<std::string, records::DerivedRecord> m;
  for (auto& d : admit::read_derived(bank::bank_fold_dir(bank_dir, "offset_0") / "train.jsonl")) m.emplace(d.record_id, d);
  return m;
}

const BankArm& arm_of(const std::vector<BankArm>& arms, BankVariant v) {
  for (const auto& a : arms)
    if (a.variant == v) return a;
  throw std::runtime_error("arm missing");
}

/// The tiny bank with the records of every second episode marked as from a failed episode. The
/// tiny base's failed episodes yield no admitted record here (admission keeps a failed episode's
/// record only at S1_early with a residual), so SFTPOS's filter is exercised on this copy.
fs::path bank_with_failed_episodes(const fs::path& src, const fs::path& dst) {
  const auto in = bank::bank_fold_dir(src, "offset_0"), out = bank::bank_fold_dir(dst, "offset_0");
  auto recs = admit::read_derived(in / "train.jsonl");
  std::set<std::string> episodes;
  for (const auto& d : recs) episodes.insert(d.episode_id);
  std::set<std::string> failed;
  bool flip = false;
  for (const auto& e : episodes) {
    if (flip) failed.insert(e);
    flip = !flip;
  }
  for (auto& d : recs)
    if (failed.count(d.episode_id)) d.eventual_success = false;
  admit::write_derived(out / "train.jsonl", recs);
  for (const char* f : {"validation.jsonl", "manifest.json"})
    if (fs::exists(in / f)) admit::copy_file_atomic(in / f, out / f);
  admit::detail::link_if_present(src / "blobs", dst / "blobs");
  return dst;
}

Vec3 residual(const records::DerivedRecord& d) {
  return d.teacher_target.head<3>() - admit::clipped_nominal_translation(d.nominal_action, admit::Thresholds{}.max_translation);
}
}  // namespace

TEST_CASE("bank variants differ from FailBank exactly in the field under test", "[loop][arena][ablation]") {
  const LoopBank& lb = tiny_bank();
  const auto o = tiny_ablation_options();
  const fs::path out = ablation_dir("variants");
  const auto arms = build_bank_variants(lb.bank_dir, out / "banks", o);
  REQUIRE(arms.size() == 6);
  const auto fb = by_id(arm_of(arms, BankVariant::failbank).bank_dir);
  std::size_t corrected = 0;
  for (const auto& [id, d] : fb) corrected += admit::is_corrected_target(d) ? 1 : 0;
  // The tiny bank must hold what the controls act on, or the checks below would be vacuous.
  REQUIRE(corrected > 0);
  CHECK(arm_of(arms, BankVariant::failbank).counts.corrected_targets == corrected);

  SECTION("SFT0: every corrected target is the clipped nominal, everything else unchanged") {
    const auto s = by_id(arm_of(arms, BankVariant::sft0).bank_dir);
    REQUIRE(s.size() == fb.size());
    for (const auto& [id, d] : fb) {
      const auto& c = s.at(id);
      if (admit::is_corrected_target(d)) {
        CHECK(residual(c).norm() == Approx(0.0).margin(1e-12));
        CHECK(c.teacher_target.tail<4>() == d.teacher_target.tail<4>());
        auto rest = c;
        rest.teacher_target = d.teacher_target;
        CHECK(rest == d);
      } else {
        CHECK(c == d);
      }
    }
    CHECK(arm_of(arms, BankVariant::sft0).counts.corrected_targets == 0);
    CHECK(arm_of(arms, BankVariant::sft0).changed == corrected);
  }

  SECTION("SHAM: residual magnitudes equal FailBank's with different directions") {
    const auto s = by_id(arm_of(arms, BankVariant::sham).bank_dir);
    REQUIRE(s.size() == fb.size());
    for (const auto& [id, d] : fb) {
      const auto& c = s.at(id);
      if (admit::is_corrected_target(d)) {
        const Vec3 a = residual(d), b = residual(c);
        CHECK(b.norm() == Approx(a.norm()).epsilon(1e-9));
        CHECK(a.normalized().dot(b.normalized()) < 1.0 - 1e-6);  // a random direction, not the teacher's
        auto rest = c;
        rest.teacher_target = d.teacher_target;
        CHECK(rest == d);
      } else {
        CHECK(c == d);
      }
    }
    CHECK(arm_of(arms, BankVariant::sham).changed == corrected);
  }

  SECTION("SFTPOS: only the successful episodes' records, all of them") {
    const fs::path mixed = bank_with_failed_episodes(lb.bank_dir, out / "mixed_bank");
    const auto marms = build_bank_variants(mixed, out / "mixed_banks", o);
    const auto mfb = by_id(mixed);
    std::size_t failed = 0;
    for (const auto& [id, d] : mfb) failed += d.eventual_success ? 0 : 1;
    REQUIRE(failed > 0);
    REQUIRE(failed < mfb.size());
    const auto s = by_id(arm_of(marms, BankVariant::sftpos).bank_dir);
    CHECK(s.size() == mfb.size() - failed);
    for (const auto& [id, d] : s) {
      CHECK(d.eventual_success);
      REQUIRE(mfb.count(id) == 1);
      CHECK(d == mfb.at(id));
    }
    CHECK(arm_of(marms, BankVariant::sftpos).counts.from_failed_episodes == 0);
    CHECK(arm_of(marms, BankVariant::sftpos).changed == failed);
    // On the real tiny bank (all records from successful episodes) SFTPOS is the whole bank.
    CHECK(by_id(arm_of(arms, BankVariant::sftpos).bank_dir).size() ==
          fb.size() - arm_of(arms, BankVariant::failbank).counts.from_failed_episodes);
  }

  SECTION("correction-only carries zero quiet-anchor weight and + quiet anchors a positive one") {
    const auto& co = arm_of(arms, BankVariant::correction_only);
    const auto& qa = arm_of(arms, BankVariant::quiet_anchors);
    CHECK(co.quiet_weight == 0.0);
    CHECK(by_id(co.bank_dir) == fb);   // the bank is unchanged; only the weight differs
    const auto tc = arm_training_set(co, tiny_base(), o.fold);
    const auto tq = arm_training_set(qa, tiny_base(), o.fold);
    std::size_t quiet_c = 0, quiet_q = 0;
    double mass_q = 0.0;
    for (const auto& ex : tc) quiet_c += ex.triggered ? 0 : 1;
    for (const auto& ex : tq)
      if (!ex.triggered) {
        ++quiet_q;
        mass_q += ex.weight;
        CHECK(ex.weight == o.anchor_quiet_weight);
      }
    CHECK(quiet_c == 0);
    REQUIRE(qa.counts.quiet > 0);
    CHECK(quiet_q == qa.counts.quiet);
    CHECK(mass_q > 0.0);
    CHECK(tq.size() == tc.size() + quiet_q);
  }
}

TEST_CASE("bank ablation records each arm guard decision resumes and pairs the evaluation", "[loop][arena][ablation]") {
  const LoopBank& lb = tiny_bank();
  const auto o = tiny_ablation_options();
  const fs::path out = ablation_dir("fits");
  const nlohmann::json fp = {{"test", 1}};
  const auto arms = run_bank_fits(lb, tiny_base(), o, out, fp);
  REQUIRE(arms.size() == 6);
  const auto summary = loop::detail::read_json(out / "arms.json");
  REQUIRE(summary.at("arms").size() == 6);
  for (std::size_t i = 0; i < arms.size(); ++i) {
    const auto& a = arms[i];
    const auto j = loop::detail::read_json(out / "fits" / a.name / "arm.json");
    CHECK(j.at("fingerprint") == fp);
    const auto& rec = j.at("arm");
    CHECK(rec.at("guard").at("accepted").is_boolean());
    CHECK(rec.at("decision") == (a.accepted() ? "accept" : "reject"));
    CHECK(summary.at("arms").at(i).at("decision") == rec.at("decision"));
    CHECK(a.guard.metrics.at("update").contains("accepted"));
    if (a.accepted()) {
      CHECK(fs::exists(a.adapter));
      CHECK(a.adapter_sha256 == records::sha256_hex(records::detail::read_file(a.adapter)));
      CHECK(a.guard.metrics.at("flow_ratio").get<double>() <= o.recipe.guard.flow_ratio_limit);
      CHECK(a.guard.metrics.at("drift").get<double>() <= o.recipe.guard.drift_limit);
    } else {
      CHECK(a.adapter == kNoCandidate);
    }
  }
  // Same seed, same recipe: at λ_q = 0 correction-only is the FailBank fit, bit for bit, and the
  // controls are not (their banks differ).
  const auto& fb = arm_of(arms, BankVariant::failbank);
  REQUIRE(fb.accepted());
  CHECK(arm_of(arms, BankVariant::correction_only).adapter_sha256 == fb.adapter_sha256);
  CHECK(arm_of(arms, BankVariant::correction_only).same_adapter_as == "failbank");
  // A control whose bank differs from FailBank's trains a different adapter; one whose bank is
  // the same (SFTPOS when no record comes from a failed episode) the same one.
  const bool any_failed = fb.counts.from_failed_episodes > 0;
  for (auto v : {BankVariant::sft0, BankVariant::sham, BankVariant::sftpos, BankVariant::quiet_anchors}) {
    const auto& a = arm_of(arms, v);
    if (!a.accepted()) continue;
    const bool differs = v == BankVariant::sftpos ? any_failed : v == BankVariant::quiet_anchors ? a.counts.quiet > 0
                                                                                                  : fb.counts.corrected_targets > 0;
    CHECK((a.adapter_sha256 != fb.adapter_sha256) == differs);
    CHECK(a.same_adapter_as.empty() == differs);
  }

  // Resume: the records are read back, not refit (fit times are the recorded ones).
  const auto again = run_bank_fits(lb, tiny_base(), o, out, fp);
  for (std::size_t i = 0; i < arms.size(); ++i) CHECK(to_json(again[i]) == to_json(arms[i]));

  // A guard no candidate can pass: the rejection is recorded and there is no adapter to deploy.
  auto strict = o;
  strict.variants = {BankVariant::sft0};
  strict.recipe.guard.drift_limit = -1.0;
  const auto rejected = run_bank_fits(lb, tiny_base(), strict, ablation_dir("fits_reject"), fp);
  REQUIRE(rejected.size() == 1);
  CHECK_FALSE(rejected[0].accepted());
  CHECK(rejected[0].adapter == kNoCandidate);
  CHECK(rejected[0].guard.metrics.contains("last_drift"));

  // Evaluation: base and every accepted arm on the same seeds; correction-only reuses FailBank's.
  EvalPlan p;
  p.tasks = {3};
  p.levels = {1};
  p.offsets = 2;
  p.conditions = {{1, 1}};
  const auto cells = evaluate_bank_arms({p}, tiny_base(), arms, out, fp);
  std::map<std::string, const eval::CellResult*> by_arm;
  for (const auto& c : cells) by_arm[c.arm] = &c;
  REQUIRE(by_arm.count("base") == 1);
  for (const auto& a : arms) CHECK(by_arm.count(a.name) == (a.accepted() ? 1u : 0u));
  for (const auto& [name, c] : by_arm) {
    REQUIRE(c->episodes.size() == 2);
    for (std::size_t i = 0; i < 2; ++i) {
      CHECK(c->episodes[i].seed == by_arm.at("base")->episodes[i].seed);
      CHECK(c->episodes[i].arm == name);
    }
  }
  const auto& co = *by_arm.at("correction_only");
  const auto& fe = *by_arm.at("failbank");
  for (std::size_t i = 0; i < 2; ++i) CHECK(co.episodes[i].cc == fe.episodes[i].cc);

  BankAblationReport rep;
  rep.sets = {{"L1-T3", {"L1-T3"}}};
  const auto md = write_bank_ablation_report(out / "results", cells, arms, rep);
  CHECK(md.find("guard decisions per bank") != std::string::npos);
  CHECK(fs::exists(out / "results" / "comparisons.json"));
  CHECK(fs::exists(out / "results" / "cells" / "L1-T3__sft0.json") == arm_of(arms, BankVariant::sft0).accepted());
}

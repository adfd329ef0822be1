// The Stage-1 collection ablation (loop/collection_ablation.hpp) on the real arena stages, tiny
// configuration: both collections of the same 10 cells, their banks, the outcome matrix, the
// failure-record provenance, and a replay of the stored episodes through the arena that shows
// which action each mode really executed.
#include <catch2/catch.hpp>

#include <cstring>
#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include "failbank/envs/arena/arena.hpp"
#include "../../examples/paper/collection_ablation.hpp"
#include "failbank/records/blob_store.hpp"
#include "failbank/records/episode_store.hpp"
#include "tiny_arena.hpp"

using namespace failbank;
using namespace failbank::loop;
namespace fs = std::filesystem;

namespace {
CollectedEpisode ep(int offset, bool success, std::uint64_t seed = 0) {
  CollectedEpisode e;
  e.offset = offset;
  e.success = success;
  e.seed = seed == 0 ? 100 + static_cast<std::uint64_t>(offset) : seed;
  return e;
}

/// Replay every stored episode of a collect dir in a fresh arena, executing for each step the
/// recorded nominal (`use_target` false) or the recorded teacher target (true), and count the
/// steps whose post-step end-effector position differs from the one the collection recorded
/// (the next step's pre-step robot0_eef_pos).
struct Replay {
  std::size_t episodes = 0, compared = 0, mismatched = 0, target_differs = 0;
};
Replay replay(const fs::path& collect_dir, const std::vector<CollectedEpisode>& rows, int task, int level, bool use_target) {
  std::map<std::uint64_t, int> offset_of_seed;
  for (const auto& r : rows) offset_of_seed[r.seed] = r.offset;
  records::StoreReader reader(collect_dir);
  const records::BlobStore blobs(collect_dir / "blobs");
  auto [episodes, scan] = reader.load_all();
  Replay out;
  for (const auto& e : episodes) {
    ++out.episodes;
    const int offset = offset_of_seed.at(static_cast<std::uint64_t>(e.manifest.seed.value()));  // Optional in schema v1; our writer sets it
    arena::Arena env(task, level);
    env.reset(offset);
    for (std::size_t i = 0; i < e.steps.size(); ++i) {
      const auto& s = e.steps[i];
      if ((s.teacher_target - s.nominal_action).norm() > 1e-9) ++out.target_differs;
      const auto r = env.step(use_target ? s.teacher_target : s.nominal_action);
      if (i + 1 >= e.steps.size()) break;
      const auto a = blobs.get(e.steps[i + 1].raw_observation_refs.at("robot0_eef_pos"));
      double p[3];
      std::memcpy(p, a.data.data(), sizeof p);
      ++out.compared;
      const double d = std::abs(p[0] - r.observation.eef_position.x()) + std::abs(p[1] - r.observation.eef_position.y()) +
                       std::abs(p[2] - r.observation.eef_position.z());
      if (d > 1e-9) ++out.mismatched;
    }
  }
  return out;
}
}  // namespace

TEST_CASE("outcome matrix classifies paired offsets and rejects unpaired cells", "[loop][ablation]") {
  const std::vector<CollectedEpisode> obs{ep(1, true), ep(2, true), ep(3, false), ep(4, false), ep(5, true)};
  const std::vector<CollectedEpisode> inl{ep(5, false), ep(4, false), ep(3, true), ep(2, false), ep(1, true)};
  const OutcomeMatrix m = outcome_matrix(obs, inl, {1, 2, 3, 4, 5});
  CHECK(m.offsets() == 5);
  CHECK(m.count(PairedOutcome::both_succeed) == 1);
  CHECK(m.count(PairedOutcome::only_observe_only) == 2);
  CHECK(m.count(PairedOutcome::only_in_loop) == 1);
  CHECK(m.count(PairedOutcome::both_fail) == 1);
  CHECK(m.by_offset.at(2) == PairedOutcome::only_observe_only);
  CHECK(m.by_offset.at(3) == PairedOutcome::only_in_loop);
  CHECK(m.successes(CollectionMode::observe_only) == 3);
  CHECK(m.successes(CollectionMode::in_loop) == 2);
  const auto t = m.discordant_test();   // in-loop − observe-only: 1 higher, 2 lower, 2 ties
  CHECK(t.higher == 1);
  CHECK(t.lower == 2);
  CHECK(t.p == Approx(1.0));
  // A subset of offsets pairs only those.
  CHECK(outcome_matrix(obs, inl, {1, 3}).offsets() == 2);
  CHECK_THROWS_AS(outcome_matrix(obs, inl, {1, 6}), invalid_argument);
  auto other_seed = inl;
  other_seed[0].seed = 999;
  CHECK_THROWS_AS(outcome_matrix(obs, other_seed, {1, 5}), invalid_argument);
  auto twice = obs;
  twice.push_back(ep(1, false));
  CHECK_THROWS_AS(outcome_matrix(twice, inl, {1}), invalid_argument);
}

TEST_CASE("collected episodes are read from the collect result and malformed rows name the field", "[loop][ablation]") {
  nlohmann::json j = {{"per_episode", {{{"offset", 3}, {"seed", 7u}, {"success", true}, {"cost", 1.5},
                                        {"teacher_triggers", 2}, {"steps", 40}, {"episode_id", "e"}}}}};
  const auto v = collected_episodes(j, "m.json");
  REQUIRE(v.size() == 1);
  CHECK(v[0].offset == 3);
  CHECK(v[0].success);
  CHECK(v[0].cost == 1.5);
  j["per_episode"][0].erase("success");
  CHECK_THROWS_WITH(collected_episodes(j, "m.json"), Catch::Contains("success"));
  CHECK_THROWS_AS(collected_episodes(nlohmann::json::object(), "m.json"), format_error);
}

TEST_CASE("collection ablation on the arena executes the right action and its counts add up", "[loop][ablation][arena]") {
  const ArenaBase& base = test::ablation_tiny_base();
  CollectionAblationOptions o;
  o.loop = test::tiny_loop_options();
  o.store = test::tiny_store_options();
  o.out_dir = test::process_dir("loop_ablation", "collection");
  o.fingerprint = {{"base_sha256", base.checkpoint_sha256}};
  const CollectionAblation a = run_collection_ablation(base, o);
  const ModeRun& obs = a.run(CollectionMode::observe_only);
  const ModeRun& inl = a.run(CollectionMode::in_loop);

  // Same cells: the same offsets and seeds in both collections, one row per cell.
  REQUIRE(obs.episodes.size() == 10);
  REQUIRE(inl.episodes.size() == 10);
  for (std::size_t i = 0; i < 10; ++i) {
    CHECK(obs.episodes[i].offset == inl.episodes[i].offset);
    CHECK(obs.episodes[i].seed == inl.episodes[i].seed);
  }
  CHECK(obs.round.collect.at("execute") == "nominal");
  CHECK(inl.round.collect.at("execute") == "teacher");

  // In-loop collection executes the teacher's proposal, observe-only the nominal: replaying the
  // stored actions reproduces each mode's trajectory only with that mode's action.
  const auto cdir = [&](const ModeRun& r) { return o.out_dir / collection_mode_name(r.mode) / "loop" / "round_1" / "collect"; };
  const Replay obs_nominal = replay(cdir(obs), obs.episodes, o.loop.task, o.loop.level, false);
  const Replay inl_target = replay(cdir(inl), inl.episodes, o.loop.task, o.loop.level, true);
  REQUIRE(obs_nominal.compared > 100);
  REQUIRE(inl_target.compared > 100);
  CHECK(obs_nominal.mismatched == 0);
  CHECK(inl_target.mismatched == 0);
  // The teacher corrected some steps in both collections; executing the other action diverges.
  REQUIRE(obs_nominal.target_differs > 0);
  REQUIRE(inl_target.target_differs > 0);
  CHECK(replay(cdir(obs), obs.episodes, o.loop.task, o.loop.level, true).mismatched > 0);
  CHECK(replay(cdir(inl), inl.episodes, o.loop.task, o.loop.level, false).mismatched > 0);

  // The outcome matrix covers the train offsets (offset 0 is held out) and matches the episodes.
  const auto train = train_offsets(o.loop.collect_offsets, o.store);
  REQUIRE(train.size() == 9);
  CHECK(a.matrix.offsets() == train.size());
  std::size_t sum = 0;
  for (auto p : kPairedOutcomes) sum += a.matrix.count(p);
  CHECK(sum == train.size());
  std::array<std::size_t, 4> manual{};
  for (std::size_t i = 0; i < 10; ++i) {
    const int off = obs.episodes[i].offset;
    if (off == 0) {
      CHECK_FALSE(a.matrix.by_offset.count(0));
      continue;
    }
    const auto p = paired_outcome(obs.episodes[i].success, inl.episodes[i].success);
    CHECK(a.matrix.by_offset.at(off) == p);
    ++manual[static_cast<std::size_t>(p)];
  }
  CHECK(manual == a.matrix.counts);

  // Provenance: every admitted train record of each bank is counted once, consistently with the
  // bank's counts, the admission summary and the episodes' outcomes.
  for (auto m : kCollectionModes) {
    const RecordProvenance& p = a.provenance[static_cast<std::size_t>(m)];
    const ModeRun& r = a.run(m);
    INFO(collection_mode_name(m));
    CHECK(p.total.records == r.round.bank.records);
    CHECK(p.total.triggered == r.round.bank.corrections);
    CHECK(p.unpaired == 0);
    CHECK(p.outcome_mismatches == 0);
    CHECK(p.by_outcome(false).records + p.by_outcome(true).records == p.total.records);
    CHECK(p.by_outcome(false).records == r.round.admit.at("train").at("from_failed_episodes").get<std::size_t>());
    CHECK(p.total.corrected_targets == r.round.admit.at("train").at("corrected_targets").get<std::size_t>());
    std::size_t by_paired = 0;
    for (const auto& c : p.by_paired_outcome) by_paired += c.records;
    CHECK(by_paired == p.total.records);
    // Admission keeps only S1_early corrections of failed episodes (App. E.1.3).
    for (std::size_t s = 1; s < admit::kStages.size(); ++s) CHECK(p.by_outcome_stage[0][s].records == 0);
    CHECK(p.by_outcome_stage[0][0].corrected_targets == p.by_outcome_stage[0][0].records);
    // Records of offsets that failed under this mode are exactly the failed-episode records.
    std::size_t failed_here = 0;
    for (auto po : kPairedOutcomes) {
      const bool success = m == CollectionMode::observe_only
                               ? (po == PairedOutcome::both_succeed || po == PairedOutcome::only_observe_only)
                               : (po == PairedOutcome::both_succeed || po == PairedOutcome::only_in_loop);
      if (!success) failed_here += p.by_paired_outcome[static_cast<std::size_t>(po)].records;
    }
    CHECK(failed_here == p.by_outcome(false).records);
    // Every bank has a guard decision with its held-out metrics; an adapter to evaluate exists
    // (the accepted one, or the guard-disabled diagnostic refit of a rejected bank).
    CHECK(r.guard.flow_ratio.has_value());
    CHECK(r.guard.drift.has_value());
    CHECK(r.adapter != kBasePolicyRef);
    CHECK(fs::exists(r.adapter));
    CHECK(r.diagnostic == !r.guard.accepted);
  }

  // A second call resumes: nothing is collected again and the results are identical.
  const CollectionAblation again = run_collection_ablation(base, o);
  CHECK(again.matrix.counts == a.matrix.counts);
  CHECK(again.provenance[0].total == a.provenance[0].total);
  CHECK(again.provenance[1].total == a.provenance[1].total);
  CHECK(again.run(CollectionMode::in_loop).adapter == inl.adapter);
}

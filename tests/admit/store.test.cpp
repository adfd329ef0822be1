// derive -> admit on a synthetic store written by records' builder; controls; sensitivity.
#include <catch2/catch.hpp>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>

#include "failbank/admit/admit_store.hpp"
#include "failbank/admit/controls.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/admit/sensitivity.hpp"
#include "failbank/records/synthetic.hpp"
#include "../records/test_support.hpp"
#include "reference_pass.hpp"

using namespace failbank::admit;
namespace records = failbank::records;
namespace fs = std::filesystem;
using failbank::test::slurp;

namespace {
fs::path store_fresh(const std::string& tag) { return failbank::test::fresh_dir("admit-" + tag); }

records::synthetic::StoreSpec store_spec(std::size_t episodes = 24, std::size_t steps = 80) {
  records::synthetic::StoreSpec s;
  s.episodes = episodes;
  s.steps_per_episode = steps;
  s.seed = 7;
  s.offsets = 6;
  s.image_side = 4;
  s.distinct_blobs_per_episode = 1;
  return s;
}
}  // namespace

TEST_CASE("derive_store splits by offset before admission and writes the fold files", "[admit][store]") {
  const fs::path root = store_fresh("derive");
  const auto sp = store_spec();
  records::synthetic::write_store(root, sp);
  DeriveOptions opt;
  opt.heldout_offsets = {"0", "3"};
  const DeriveSummary s = derive_store(root, opt);
  REQUIRE(s.refusals.empty());
  REQUIRE(s.episodes == sp.episodes);
  REQUIRE(s.records == sp.episodes * sp.steps_per_episode);
  REQUIRE(fs::is_regular_file(root / "derived" / "schema_version.txt"));
  for (std::size_t f = 0; f < 2; ++f) {
    const auto& fold = s.folds[f];
    const fs::path dir = fold_dir(root, fold.heldout_offset);
    const auto train = read_derived(dir / "train.jsonl");
    const auto val = read_derived(dir / "validation.jsonl");
    REQUIRE(train.size() == fold.train_records);
    REQUIRE(val.size() == fold.validation_records);
    REQUIRE(train.size() + val.size() == s.records);
    REQUIRE(val.size() == (sp.episodes / sp.offsets) * sp.steps_per_episode);
    for (const auto& d : val) REQUIRE(d.offset == fold.heldout_offset);
    for (const auto& d : train) REQUIRE(d.offset != fold.heldout_offset);
    const auto manifest = nlohmann::json::parse(slurp(dir / "manifest.json"));
    REQUIRE(manifest["train_records"] == fold.train_records);
    REQUIRE(manifest["heldout_offset"] == fold.heldout_offset);
    REQUIRE(manifest["risk_threshold"] == 0.1087);
  }
  // Deterministic: deriving again gives the same bytes.
  const std::string first = slurp(fold_dir(root, "0") / "train.jsonl");
  derive_store(root, opt);
  REQUIRE(slurp(fold_dir(root, "0") / "train.jsonl") == first);
}

TEST_CASE("derive_store refuses episodes without a readable outcome and keeps the rest", "[admit][store]") {
  const fs::path root = store_fresh("refuse");
  records::synthetic::write_store(root, store_spec(6, 10));
  // Break one episode's result.json: its checksum no longer matches episode.json.
  const auto eid = records::synthetic::episode_id_for(store_spec(6, 10), 2);
  {
    std::ofstream out(root / "results" / eid / "result.json", std::ios::trunc);
    out << R"({"episodes":[{"success":true}],"init_state_offset":1})";
  }
  // By default the refusal fails the pass, naming the episode; the release's listing on request.
  REQUIRE_THROWS_WITH(derive_store(root), Catch::Contains(eid) && Catch::Contains("checksum"));
  DeriveOptions listing;
  listing.fail_on_refusal = false;
  const DeriveSummary s = derive_store(root, listing);
  REQUIRE(s.episodes == 5);
  REQUIRE(s.refusals.size() == 1);
  REQUIRE_THAT(s.refusals[0], Catch::Contains(eid) && Catch::Contains("checksum"));
  REQUIRE_THROWS_AS(derive_store(root / "nope"), failbank::io_error);
}

TEST_CASE("Result json parsing names the missing field", "[admit][store]") {
  REQUIRE_THROWS_WITH(parse_result_json(nlohmann::json::parse(R"({"episodes":[{}]})"), "r.json"),
                      Catch::Contains("r.json") && Catch::Contains("episodes[0].success"));
  REQUIRE_THROWS_WITH(parse_result_json(nlohmann::json::parse(R"({"episodes":[{"success":false}]})"), "r.json"),
                      Catch::Contains("init_state_offset"));
  const auto o = parse_result_json(nlohmann::json::parse(R"({"episodes":[{"success":false,"init_state_offset":12}]})"), "r");
  REQUIRE_FALSE(o.eventual_success);
  REQUIRE(o.offset == "12");
}

TEST_CASE("admit_store gates train only and passes validation through byte for byte", "[admit][store]") {
  const fs::path root = store_fresh("admit");
  records::synthetic::write_store(root, store_spec());
  derive_store(root);
  const fs::path dst = root.parent_path() / (root.filename().string() + "-round");
  const AdmitStoreSummary s = admit_store(root, dst, "offset_0");
  const fs::path in = root / "derived/folds/offset_0";
  const fs::path out = dst / "derived/folds/offset_0";
  REQUIRE(slurp(out / "validation.jsonl") == slurp(in / "validation.jsonl"));
  REQUIRE(slurp(out / "manifest.json") == slurp(in / "manifest.json"));
  REQUIRE(fs::is_symlink(dst / "blobs"));
  REQUIRE(fs::is_symlink(dst / "episodes"));
  const auto train_in = read_derived(in / "train.jsonl");
  const auto admitted = read_derived(out / "train.jsonl");
  REQUIRE(s.stats.input == train_in.size());
  REQUIRE(admitted.size() == s.stats.kept);
  REQUIRE(s.stats.kept + s.stats.dropped_stage + s.stats.dropped_failure == s.stats.input);
  REQUIRE(s.stats.kept > 0);
  REQUIRE(s.stats.dropped_stage > 0);
  // Equal to the in-memory gate.
  const auto mem = admit_train(train_in);
  REQUIRE(mem.records == admitted);
  REQUIRE_NOTHROW(verify_round(admitted));
  for (const auto& d : admitted) {
    REQUIRE(keep_record(d));
    if (!d.eventual_success) REQUIRE(d.curriculum_stage == "S1_early");
  }
}

TEST_CASE("Controls change only the field under test", "[admit][controls]") {
  const fs::path root = store_fresh("controls");
  records::synthetic::write_store(root, store_spec(30, 150));  // long enough for early (S1) triggers
  derive_store(root);
  const auto bank = admit_train(read_derived(root / "derived/folds/offset_0/train.jsonl")).records;
  const auto counts = count_bank(bank);
  REQUIRE(counts.corrected_targets > 0);

  const auto sft0 = sft0_bank(bank, 0.2);
  REQUIRE(sft0.changed == counts.corrected_targets);
  REQUIRE(count_bank(sft0.records).corrected_targets == 0);
  for (std::size_t i = 0; i < bank.size(); ++i) {
    REQUIRE(sft0.records[i].triggered == bank[i].triggered);
    REQUIRE(sft0.records[i].teacher.weight == bank[i].teacher.weight);
    REQUIRE(sft0.records[i].teacher_target.tail<4>() == bank[i].teacher_target.tail<4>());
  }

  failbank::Rng rng(17), rng_again(17), other(18);
  const auto sham = sham_bank(bank, rng, 0.2);
  REQUIRE(sham.changed == counts.corrected_targets);
  std::size_t moved = 0;
  for (std::size_t i = 0; i < bank.size(); ++i) {
    const double before = residual_norm(bank[i].nominal_action, bank[i].teacher_target);
    const double after = residual_norm(sham.records[i].nominal_action, sham.records[i].teacher_target);
    REQUIRE(after == Approx(before).margin(1e-12));
    if (sham.records[i].teacher_target != bank[i].teacher_target) ++moved;
  }
  REQUIRE(moved == counts.corrected_targets);
  REQUIRE(sham_bank(bank, rng_again, 0.2).records == sham.records);  // same seed, same bits
  REQUIRE_FALSE(sham_bank(bank, other, 0.2).records == sham.records);
  // Draws follow content order, not file order: the reversed bank gets the same SHAM targets.
  const std::vector<failbank::records::DerivedRecord> reversed(bank.rbegin(), bank.rend());
  failbank::Rng rng_reversed(17);
  const auto sham_reversed = sham_bank(reversed, rng_reversed, 0.2);
  for (std::size_t i = 0; i < bank.size(); ++i)
    REQUIRE(sham_reversed.records[bank.size() - 1 - i].teacher_target == sham.records[i].teacher_target);

  const auto pos = sftpos_bank(bank, 0.2);
  REQUIRE(pos.records.size() + pos.changed == bank.size());
  for (const auto& d : pos.records) REQUIRE(d.eventual_success);

  const auto corr = correction_only_bank(bank);
  REQUIRE(corr.quiet_weight == 0.0);
  REQUIRE(corr.records == bank);
  REQUIRE(corr.changed == counts.quiet);
  REQUIRE(count_bank(corr.records, corr.quiet_weight).weight_mass == Approx(counts.triggered_weight_mass));
}

TEST_CASE("Threshold sensitivity table on a synthetic store", "[admit][sensitivity]") {
  const fs::path root = store_fresh("sens");
  records::synthetic::write_store(root, store_spec(30, 120));
  const auto episodes = load_raw_episodes(root);
  REQUIRE(episodes.size() == 30);
  const auto rows = threshold_sensitivity(episodes, "0");
  REQUIRE(rows.size() == 7);
  const auto& def = rows[0];
  REQUIRE(def.affected == 0);
  REQUIRE(def.delta_weight_mass_pct == 0.0);
  // The default row equals a direct rebuild.
  REQUIRE(def.bank_size == rebuild_bank(episodes, "0", AdmissionMode::s1s2, {}).size());
  // A smaller risk cutoff means later (or no) crossings: fewer rows are dropped as S3/POST.
  REQUIRE(rows[1].bank_size >= def.bank_size);
  REQUIRE(rows[2].bank_size <= def.bank_size);
  REQUIRE(rows[1].affected + rows[2].affected > 0);
  // Moving the η edges keeps the record set and the targets; it only moves weights.
  for (int i : {5, 6}) {
    REQUIRE(rows[static_cast<std::size_t>(i)].bank_size == def.bank_size);
    REQUIRE(rows[static_cast<std::size_t>(i)].corrected_targets == def.corrected_targets);
  }
  REQUIRE(rows[5].weight_mass >= def.weight_mass);  // lower edges -> higher buckets
  REQUIRE(rows[6].weight_mass <= def.weight_mass);
  // Affected share counts the records whose weight changed, relative to the default bank.
  {
    const auto b0 = rebuild_bank(episodes, "0", AdmissionMode::s1s2, {});
    Thresholds lower;
    for (double& e : lower.eta.edges) e -= 0.05;
    const auto b5 = rebuild_bank(episodes, "0", AdmissionMode::s1s2, lower);
    std::size_t differ = 0;
    for (std::size_t i = 0; i < b0.size(); ++i) differ += b0[i].teacher.weight != b5[i].teacher.weight ? 1 : 0;
    REQUIRE(rows[5].affected == differ);
    REQUIRE(rows[5].affected_pct == Approx(100.0 * static_cast<double>(differ) / static_cast<double>(b0.size())));
  }
  const std::string table = format_sensitivity_table(rows);
  REQUIRE_THAT(table, Catch::Contains("Risk cutoff x0.8") && Catch::Contains("Stage boundaries 36 / 18") &&
                          Catch::Contains("Affected share"));
}

TEST_CASE("Direct derived JSON writer matches the canonical tree", "[admit][store]") {
  const fs::path root = store_fresh("json");
  records::synthetic::write_store(root, store_spec(4, 40));
  derive_store(root);
  std::size_t n = 0;
  for (const auto& d : read_derived(root / "derived/folds/offset_0/train.jsonl")) {
    REQUIRE(derived_json(d) == records::canonical_json(records::to_json_value(d)));
    ++n;
  }
  REQUIRE(n > 0);
  // Nulls, −0.0, a bank_round tag, escaped strings and exponents.
  records::DerivedRecord d;
  d.record_id = "r\"1\u00e9";
  d.bank_round = "round 1";
  d.nominal_action << -0.0, 1e-7, 1e22, 0.1, -2.5, 3.0, 1.0 / 3.0;
  d.teacher.forward_min_barrier_h1 = -0.0;
  d.steps_to_first_risk = -12;
  d.observation_refs["observation/image"] = records::BlobRef{"npy", "ab", "ab/ab.npy", "|u1", {4, 4, 3}, 48};
  REQUIRE(derived_json(d) == records::canonical_json(records::to_json_value(d)));
  d.teacher.score = std::numeric_limits<double>::quiet_NaN();
  REQUIRE_THROWS_WITH(derived_json(d), Catch::Contains("teacher.score"));
}

TEST_CASE("The fused read derive admit write pass equals derive then admit", "[admit][store]") {
  const fs::path root = store_fresh("fused");
  records::synthetic::write_store(root, store_spec(12, 120));
  const fs::path round_fused = root.parent_path() / (root.filename().string() + "-fused");
  const fs::path derived_only = root.parent_path() / (root.filename().string() + "-derived");
  const fs::path round_two_step = root.parent_path() / (root.filename().string() + "-twostep");
  FusedAdmission fused{{}, round_fused};
  const auto p = run_pipeline(root, {}, derived_only, &fused);
  REQUIRE(p.derive.episodes == 12);
  REQUIRE(p.admit.size() == 1);
  // derive_store with an out root, then admit_store on it.
  const auto a = admit_store(derived_only, round_two_step, "offset_0");
  REQUIRE(a.stats.kept == p.admit[0].kept);
  REQUIRE(a.stats.real_deltas == p.admit[0].real_deltas);
  for (const char* f : {"train.jsonl", "validation.jsonl", "manifest.json"})
    REQUIRE(slurp(round_fused / "derived/folds/offset_0" / f) == slurp(round_two_step / "derived/folds/offset_0" / f));
}

TEST_CASE("An empty COMPLETE episode derives to no records and an inline result json is used", "[admit][store]") {
  const fs::path root = store_fresh("empty");
  records::synthetic::write_store(root, store_spec(3, 20));
  records::EpisodeRaw header = records::synthetic::make_episode_header(store_spec(3, 20), 99);
  {
    records::EpisodeWriter w(root, header, records::EpisodeWriterOptions{false});
    w.commit(nlohmann::json{{"episodes", nlohmann::json::array({{{"success", false}, {"init_state_offset", 0}}})}});
  }
  const DeriveSummary s = derive_store(root);
  REQUIRE(s.refusals.empty());
  REQUIRE(s.episodes == 4);
  REQUIRE(s.records == 3 * 20);
}

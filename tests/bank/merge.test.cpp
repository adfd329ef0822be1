// Stage 3 merge (reference-implementation.md §5, §9 test 4) and the end-to-end round trip.
#include <catch2/catch.hpp>

#include <algorithm>
#include <filesystem>
#include <iterator>
#include <map>
#include <string>
#include <vector>

#include "failbank/admit/admit_store.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/admit/derived_io.hpp"
#include "failbank/bank/merge.hpp"
#include "failbank/records/blob_store.hpp"
#include "failbank/records/sha256.hpp"
#include "failbank/records/synthetic.hpp"
#include "test_support.hpp"

using namespace failbank;
using records::DerivedRecord;
namespace fs = std::filesystem;

namespace {

DerivedRecord rec(const std::string& episode, std::size_t row, bool triggered, const std::string& stage) {
  DerivedRecord d;
  d.record_id = records::record_id(episode, row);
  d.episode_id = episode;
  d.offset = "1";
  d.step_index = static_cast<std::int64_t>(row) + 10;
  d.infer_call_index = static_cast<std::int64_t>(row);
  d.triggered = triggered;
  d.quiet = !triggered;
  d.formal_projection.triggered = triggered;
  d.formal_projection.status = triggered ? "projected" : "nominal_safe";
  d.curriculum_stage = stage;
  d.teacher.bucket = triggered ? "high" : "reject";
  d.teacher.weight = triggered ? 1.0 : 0.0;
  d.eventual_success = true;
  return d;
}

/// A round root with the given fold files, one blob per name in `blobs` and an episodes/ dir
/// holding each record's episode (a directory with COMPLETE: what merge checks of it).
fs::path make_round(const fs::path& base, const std::string& name, const std::vector<DerivedRecord>& train,
                    const std::vector<DerivedRecord>& validation, const std::vector<std::string>& blobs) {
  const fs::path root = base / name;
  admit::write_derived(bank::bank_fold_dir(root, "offset_0") / "train.jsonl", train);
  admit::write_derived(bank::bank_fold_dir(root, "offset_0") / "validation.jsonl", validation);
  records::detail::atomic_write_file(root / "derived" / "schema_version.txt", "se_hwm_derived_record/v1\n", false);
  records::BlobStore store(root / "blobs", records::BlobStoreOptions{false});
  for (const auto& b : blobs) {
    const std::vector<std::uint8_t> bytes(b.begin(), b.end());
    store.put(records::make_npy<std::uint8_t>({static_cast<std::int64_t>(bytes.size())}, bytes));
  }
  fs::create_directories(root / "episodes" / "ab");
  for (const auto* split : {&train, &validation})
    for (const auto& d : *split) {
      const fs::path ep = root / "episodes" / d.episode_id.substr(0, 2) / d.episode_id;
      fs::create_directories(ep);
      records::detail::atomic_write_file(ep / "COMPLETE", "{}\n", false);
    }
  return root;
}

std::vector<std::pair<std::string, std::string>> ids_and_rounds(const fs::path& file) {
  std::vector<std::pair<std::string, std::string>> out;
  admit::for_each_derived(file, [&](DerivedRecord&& d) { out.emplace_back(d.record_id, d.bank_round.value_or("")); });
  return out;
}

}  // namespace

TEST_CASE("merge accumulates rounds in order and dedups first round wins", "[bank][merge]") {
  const auto base = failbank::test::fresh_dir("merge-dedup");
  const auto a = rec("aaaaaaaaaaaaaaaaaaaaaaaa", 0, true, "S1_early");
  const auto b = rec("aaaaaaaaaaaaaaaaaaaaaaaa", 1, false, "S2_mid");
  const auto c = rec("cccccccccccccccccccccccc", 0, true, "S2_mid");
  const auto v1 = rec("dddddddddddddddddddddddd", 0, false, "POST_crossing");
  const auto r1 = make_round(base, "round1", {a, b}, {v1}, {"blob-x", "blob-shared"});
  const auto r2 = make_round(base, "round2", {b, c}, {v1}, {"blob-shared", "blob-y"});

  const auto rep = bank::merge_bank({{"r1", r1}, {"r2", r2}}, base / "bank");
  const fs::path fold = bank::bank_fold_dir(base / "bank", "offset_0");
  const auto train = ids_and_rounds(fold / "train.jsonl");
  REQUIRE(train.size() == 3);
  CHECK(train[0] == std::make_pair(a.record_id, std::string("r1")));
  CHECK(train[1] == std::make_pair(b.record_id, std::string("r1")));  // r2's copy of b is dropped
  CHECK(train[2] == std::make_pair(c.record_id, std::string("r2")));
  const auto val = ids_and_rounds(fold / "validation.jsonl");
  REQUIRE(val.size() == 1);
  CHECK(val[0].second == "r1");

  CHECK(fs::is_symlink(base / "bank" / "episodes" / "r1"));
  CHECK(fs::equivalent(base / "bank" / "episodes" / "r2", r2 / "episodes"));
  CHECK(rep.blobs == 3);  // x, shared, y: the shared blob once
  CHECK(rep.rounds[1].blobs_present == 1);
  CHECK(rep.rounds[1].splits[0].duplicates == 1);
  CHECK(rep.rounds[1].splits[1].duplicates == 1);
  CHECK(rep.splits[0].triggered == 2);
  CHECK(rep.splits[0].quiet == 1);
  CHECK(fs::exists(base / "bank" / "derived" / "schema_version.txt"));
  // Blobs are hard links of the rounds' files (no copy).
  records::BlobStore bank_blobs(base / "bank" / "blobs");
  std::size_t links = 0;
  for (const auto& f : fs::recursive_directory_iterator(base / "bank" / "blobs"))
    if (f.is_regular_file()) links += fs::hard_link_count(f.path()) >= 2;
  CHECK(links == 3);

  // The provenance manifest names the rounds in order with the sha256 of each source file.
  const auto m = nlohmann::json::parse(records::detail::read_file(base / "bank" / bank::kBankManifestFile));
  REQUIRE(m["rounds"].size() == 2);
  CHECK(m["rounds"][0]["tag"] == "r1");
  CHECK(m["rounds"][1]["splits"]["train.jsonl"]["source_sha256"] ==
        records::sha256_hex(records::detail::read_file(r2 / "derived/folds/offset_0/train.jsonl")));
  CHECK(m["train"]["stage_counts"]["S2_mid"] == 2);
  CHECK(m["train"]["records"] == 3);
}

TEST_CASE("merge dedup is shared across splits as in the release unless per split is chosen", "[bank][merge]") {
  const auto base = failbank::test::fresh_dir("merge-scope");
  const auto a = rec("aaaaaaaaaaaaaaaaaaaaaaaa", 0, true, "S1_early");
  const auto d = rec("dddddddddddddddddddddddd", 0, false, "S2_mid");
  const auto r1 = make_round(base, "round1", {a}, {d}, {});
  const auto r2 = make_round(base, "round2", {d}, {}, {});
  bank::merge_bank({{"r1", r1}, {"r2", r2}}, base / "shared");
  // Train is merged first: r2's train copy of d wins and r1's validation copy is skipped.
  CHECK(ids_and_rounds(base / "shared/derived/folds/offset_0/train.jsonl").size() == 2);
  CHECK(ids_and_rounds(base / "shared/derived/folds/offset_0/validation.jsonl").empty());
  bank::MergeOptions per;
  per.dedup = bank::DedupScope::per_split;
  bank::merge_bank({{"r1", r1}, {"r2", r2}}, base / "per", per);
  CHECK(ids_and_rounds(base / "per/derived/folds/offset_0/validation.jsonl").size() == 1);
}

TEST_CASE("merge asserts of the release fail clearly and leave the old bank intact", "[bank][merge]") {
  const auto base = failbank::test::fresh_dir("merge-asserts");
  const auto a = rec("aaaaaaaaaaaaaaaaaaaaaaaa", 0, true, "S1_early");
  const auto q = rec("bbbbbbbbbbbbbbbbbbbbbbbb", 0, false, "S1_early");
  const auto r1 = make_round(base, "round1", {a}, {}, {"x"});
  const auto r_dup = make_round(base, "round_dup", {a}, {}, {});
  const auto r_quiet = make_round(base, "round_quiet", {q}, {}, {});
  bank::merge_bank({{"r1", r1}}, base / "bank");
  const auto before = failbank::test::tree_digest(base / "bank");

  auto expect_error = [&](const std::vector<bank::RoundSource>& rounds, const std::string& needle) {
    try {
      bank::merge_bank(rounds, base / "bank");
      FAIL("no throw for " << needle);
    } catch (const failbank::error& e) {
      INFO(e.what());
      CHECK(std::string(e.what()).find(needle) != std::string::npos);
    }
    CHECK(failbank::test::tree_digest(base / "bank") == before);
  };
  expect_error({{"r1", r1}, {"r2", r_dup}}, "round 'r2' contributed no train record");
  expect_error({{"q", r_quiet}}, "no triggered S1_early record");
  expect_error({{"r1", r1}, {"r1", r_dup}}, "given twice");
  expect_error({{"r1", r1}, {"missing", base / "nowhere"}}, "has no offset_0/train.jsonl");
  expect_error({}, "no rounds");
  // A misnamed (corrupt) blob in a round is refused.
  for (const auto& f : fs::recursive_directory_iterator(r1 / "blobs"))
    if (f.is_regular_file()) {
      std::string bytes = records::detail::read_file(f.path());
      bytes.back() = static_cast<char>(bytes.back() ^ 1);
      fs::remove(f.path());
      records::detail::write_new_file(f.path(), bytes, false);
    }
  expect_error({{"r1", r1}}, "does not match its sha256");
  std::size_t stray = 0;  // no temp or partial directories left beside the bank
  for (const auto& e : fs::directory_iterator(base)) stray += e.path().filename().string().rfind(".bank", 0) == 0;
  CHECK(stray == 0);
}

TEST_CASE("write read derive merge admit twice gives the same bank bitwise", "[bank][merge][roundtrip]") {
  const auto base = failbank::test::fresh_dir("roundtrip");
  records::synthetic::StoreSpec s1;
  s1.episodes = 12;
  s1.steps_per_episode = 70;
  s1.distinct_blobs_per_episode = 2;
  s1.seed = 11;
  s1.label = "round1";
  auto s2 = s1;
  s2.seed = 12;
  s2.label = "round2";

  // Two complete, independent passes: separate stores written from the same specs.
  std::vector<fs::path> banks;
  for (int pass = 0; pass < 2; ++pass) {
    const fs::path p = base / ("pass" + std::to_string(pass));
    records::synthetic::write_store(p / "r1", s1);
    records::synthetic::write_store(p / "r2", s2);
    admit::derive_store(p / "r1");
    admit::derive_store(p / "r2");
    bank::merge_bank({{"r1", p / "r1"}, {"r2", p / "r2"}}, p / "merged");
    admit::admit_store(p / "merged", p / "bank");
    banks.push_back(p);
  }
  // Same bank bytes: fold files, blobs and the derived top level.
  for (const char* rel : {"merged/derived/folds/offset_0/train.jsonl", "merged/derived/folds/offset_0/validation.jsonl",
                          "bank/derived/folds/offset_0/train.jsonl", "bank/derived/folds/offset_0/validation.jsonl"}) {
    INFO(rel);
    const std::string x = records::detail::read_file(banks[0] / rel), y = records::detail::read_file(banks[1] / rel);
    CHECK(!x.empty());
    CHECK(x == y);
  }
  CHECK(failbank::test::tree_digest(banks[0] / "merged/blobs") == failbank::test::tree_digest(banks[1] / "merged/blobs"));
  // The manifests differ only in the rounds' root paths.
  auto m0 = nlohmann::json::parse(records::detail::read_file(banks[0] / "merged" / bank::kBankManifestFile));
  auto m1 = nlohmann::json::parse(records::detail::read_file(banks[1] / "merged" / bank::kBankManifestFile));
  for (auto* m : {&m0, &m1})
    for (auto& r : (*m)["rounds"]) r.erase("root");
  CHECK(m0 == m1);
  CHECK(m0["train"]["records"].get<std::size_t>() > 0);

  // Merging the same rounds again gives the identical tree, byte for byte.
  bank::merge_bank({{"r1", banks[0] / "r1"}, {"r2", banks[0] / "r2"}}, banks[0] / "merged_again");
  CHECK(failbank::test::tree_digest(banks[0] / "merged") == failbank::test::tree_digest(banks[0] / "merged_again"));
  // And the union kept every record of both rounds (distinct episodes, no duplicates).
  std::size_t in = 0;
  for (const char* r : {"r1", "r2"})
    for (const char* s : {"train.jsonl", "validation.jsonl"})
      in += ids_and_rounds(banks[0] / r / "derived/folds/offset_0" / s).size();
  CHECK(in == (s1.episodes + s2.episodes) * s1.steps_per_episode);
  CHECK(m0["train"]["records"].get<std::size_t>() + m0["validation"]["records"].get<std::size_t>() == in);
}

namespace {
/// Every blob a bank's records reference, by sha256, with the field that names it.
std::map<std::string, std::string> referenced_blobs(const fs::path& file) {
  std::map<std::string, std::string> out;
  admit::for_each_derived(file, [&](DerivedRecord&& d) {
    for (const auto& [k, r] : d.observation_refs) out.emplace(r.sha256, "observation_refs." + k);
    for (const auto& [k, r] : d.raw_observation_refs) out.emplace(r.sha256, "raw_observation_refs." + k);
    if (d.nominal_action_chunk_ref) out.emplace(d.nominal_action_chunk_ref->sha256, "nominal_action_chunk_ref");
  });
  return out;
}
}  // namespace

// Issue 12 item 3: derive_store(--out elsewhere) -> admit_store -> merge_bank, called directly,
// used to give a bank with 0 blobs and no error (only loop::StoreStages linked the blobs in).
TEST_CASE("the public derive admit merge path carries every blob the bank references", "[bank][merge][blobs]") {
  const auto base = failbank::test::fresh_dir("public_path_blobs");
  records::synthetic::StoreSpec s;
  s.episodes = 12;
  s.steps_per_episode = 70;
  s.distinct_blobs_per_episode = 2;
  s.seed = 11;
  records::synthetic::write_store(base / "store", s);
  admit::derive_store(base / "store", {}, base / "derived");   // derived/ outside the store
  admit::admit_store(base / "derived", base / "admitted");
  const auto rep = bank::merge_bank({{"r1", base / "admitted"}}, base / "bank");
  const auto refs = referenced_blobs(base / "bank/derived/folds/offset_0/train.jsonl");
  REQUIRE(!refs.empty());
  CHECK(rep.blobs >= refs.size());
  const records::BlobStore bank_blobs(base / "bank" / "blobs");
  for (const auto& [sha, field] : refs) {
    INFO(field << " " << sha);
    CHECK(fs::is_regular_file(bank_blobs.path_of(sha)));
  }
}

TEST_CASE("merge refuses records whose blobs no round provides, naming the first missing blob", "[bank][merge][blobs]") {
  const auto base = failbank::test::fresh_dir("missing_blobs");
  records::synthetic::StoreSpec s;
  s.episodes = 12;
  s.steps_per_episode = 70;
  s.distinct_blobs_per_episode = 2;
  s.seed = 12;
  records::synthetic::write_store(base / "store", s);
  admit::derive_store(base / "store");
  // A round root that has the fold files but no blobs/ (what a hand-assembled path produces).
  fs::create_directories(base / "round" / "derived" / "folds");
  fs::copy(base / "store" / "derived", base / "round" / "derived", fs::copy_options::recursive | fs::copy_options::overwrite_existing);
  const fs::path train = base / "round/derived/folds/offset_0/train.jsonl";
  // The first reference in file order is the one the error must name.
  std::string first_sha, first_id;
  admit::for_each_derived(train, [&](DerivedRecord&& d) {
    if (!first_sha.empty()) return;
    first_id = d.record_id;
    first_sha = d.observation_refs.empty() ? d.nominal_action_chunk_ref.value().sha256 : d.observation_refs.begin()->second.sha256;
  });
  REQUIRE(!first_sha.empty());
  try {
    bank::merge_bank({{"r1", base / "round"}}, base / "bank");
    FAIL("merge_bank accepted records whose blobs are unreachable");
  } catch (const failbank::format_error& e) {
    const std::string msg = e.what();
    INFO(msg);
    CHECK(msg.find(first_sha) != std::string::npos);
    CHECK(msg.find(first_id) != std::string::npos);
    CHECK(msg.find("train.jsonl") != std::string::npos);
  }
  CHECK(!fs::exists(base / "bank"));
  // Only one blob missing: still refused, and that blob is named.
  fs::copy(base / "store" / "blobs", base / "round" / "blobs", fs::copy_options::recursive);
  const auto refs = referenced_blobs(train);
  const std::string victim = std::prev(refs.end())->first;
  fs::remove(records::BlobStore(base / "round" / "blobs").path_of(victim));
  try {
    bank::merge_bank({{"r1", base / "round"}}, base / "bank");
    FAIL("merge_bank accepted a record whose blob is missing");
  } catch (const failbank::format_error& e) {
    CHECK(std::string(e.what()).find(victim) != std::string::npos);
  }
  // verify_blobs = false is the explicit opt-out (records only, as the release's merge).
  bank::MergeOptions mo;
  mo.verify_blobs = false;
  CHECK_NOTHROW(bank::merge_bank({{"r1", base / "round"}}, base / "bank", mo));
}

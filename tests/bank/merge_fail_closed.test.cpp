// Issue 14 for Stage 3: merge never deletes an input or a folder it did not write, fails on a
// vanished episode, and publishes the bank as one unit (killed at every syscall).
#include <catch2/catch.hpp>

#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <optional>
#include <string>

#include "failbank/admit/admit_store.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/bank/merge.hpp"
#include "failbank/records/synthetic.hpp"
#include "test_support.hpp"
#include "../support/syscall_kill.hpp"

using namespace failbank;
namespace fs = std::filesystem;

namespace {
/// Two small derived rounds from two synthetic stores under `base` (r1, r2), blobs and episodes
/// linked in as the public path does.
std::pair<fs::path, fs::path> mfc_rounds(const fs::path& base, std::size_t episodes, std::size_t steps) {
  std::array<fs::path, 2> out;
  for (int i = 0; i < 2; ++i) {
    records::synthetic::StoreSpec s;
    s.episodes = episodes;
    s.steps_per_episode = steps;
    s.distinct_blobs_per_episode = 1;
    s.image_side = 4;
    s.seed = static_cast<std::uint64_t>(21 + i);
    s.label = "round" + std::to_string(i + 1);
    const fs::path store = base / ("store" + std::to_string(i + 1));
    records::synthetic::write_store(store, s);
    out[static_cast<std::size_t>(i)] = base / ("r" + std::to_string(i + 1));
    admit::derive_store(store, {}, out[static_cast<std::size_t>(i)]);
  }
  return {out[0], out[1]};
}
}  // namespace

TEST_CASE("merge refuses every output that overlaps a round or was not written by merge", "[bank][merge][fail_closed]") {
  const auto base = failbank::test::fresh_dir("merge-fc");
  const auto made = mfc_rounds(base, 12, 70);  // not a structured binding: lambdas capture r1, r2 (clang 14 lacks P1091)
  const fs::path r1 = made.first, r2 = made.second;
  // merge --out P --round r1=P/inner (the 184-file loss): out contains the round.
  const fs::path p = base / "P";
  fs::create_directories(p);
  fs::rename(r2, p / "inner");
  const fs::path inner = p / "inner";
  const auto r1_before = failbank::test::tree_digest(r1);
  const auto inner_before = failbank::test::tree_digest(inner);
  auto refused = [&](const std::vector<bank::RoundSource>& rounds, const fs::path& out, const std::string& needle) {
    INFO(out);
    REQUIRE_THROWS_WITH(bank::merge_bank(rounds, out), Catch::Contains(needle));
    CHECK(failbank::test::tree_digest(r1) == r1_before);
    CHECK(failbank::test::tree_digest(inner) == inner_before);
  };
  refused({{"r1", inner}}, p, "contains the input");
  refused({{"r1", r1}, {"r2", inner}}, p, "contains the input");
  refused({{"r1", r1}}, r1, "is the input");
  refused({{"r1", r1}}, r1 / "derived", "lies inside the input");       // out == a round's derived/
  refused({{"r1", r1}}, r1 / "blobs" / "x", "lies inside the input");   // inside a (symlinked) blobs/
  refused({{"r1", r1}}, base / "store1" / "episodes", "is the input");  // a round's episodes/ target
  refused({{"r1", r1}}, base, "contains the input");
  // An existing folder merge did not write is never replaced (was: moved aside and removed).
  const fs::path user = base / "user";
  fs::create_directories(user);
  std::ofstream(user / "notes.txt") << "mine\n";
  refused({{"r1", r1}}, user, "not written by failbank merge");
  CHECK(fs::is_regular_file(user / "notes.txt"));
  // Bad fold names are refused before anything is read or written.
  bank::MergeOptions bad;
  bad.fold = "../offset_0";
  CHECK_THROWS_AS(bank::merge_bank({{"r1", r1}}, base / "bank-bad", bad), failbank::invalid_argument);
  CHECK(!fs::exists(base / "bank-bad"));
  // An empty directory and merge's own bank are replaced.
  fs::create_directories(base / "empty");
  CHECK_NOTHROW(bank::merge_bank({{"r1", r1}, {"r2", inner}}, base / "empty"));
  CHECK(records::has_marker(base / "empty", "merge"));
  CHECK_NOTHROW(bank::merge_bank({{"r1", r1}}, base / "empty"));
}

TEST_CASE("merge fails when a record's episode is gone from its round", "[bank][merge][fail_closed]") {
  const auto base = failbank::test::fresh_dir("merge-fc-episode");
  const auto made = mfc_rounds(base, 12, 70);  // not a structured binding: lambdas capture r1, r2 (clang 14 lacks P1091)
  const fs::path r1 = made.first, r2 = made.second;
  const auto first = admit::read_derived(bank::bank_fold_dir(r1, "offset_0") / "train.jsonl").front();
  const fs::path ep = records::StoreLayout{base / "store1"}.episode_dir(first.episode_id);
  fs::remove_all(ep);
  REQUIRE_THROWS_WITH(bank::merge_bank({{"r1", r1}, {"r2", r2}}, base / "bank"),
                      Catch::Contains(first.episode_id) && Catch::Contains("gone"));
  CHECK(!fs::exists(base / "bank"));
  bank::MergeOptions unchecked;
  unchecked.verify_blobs = false;
  CHECK_NOTHROW(bank::merge_bank({{"r1", r1}, {"r2", r2}}, base / "bank", unchecked));
}

TEST_CASE("merge fails when a bank given as a round has lost a record's episode", "[bank][merge][fail_closed]") {
  const auto base = failbank::test::fresh_dir("merge-fc-bank-round");
  const auto made = mfc_rounds(base, 12, 70);  // not a structured binding: lambdas capture r1, r2 (clang 14 lacks P1091)
  const fs::path r1 = made.first, r2 = made.second;
  const fs::path bank1 = base / "bank1";
  bank::merge_bank({{"r1", r1}, {"r2", r2}}, bank1);
  // A bank of a bank whose episodes are all there merges (and a bank whose rounds had no
  // episodes/ has nothing to check).
  CHECK_NOTHROW(bank::merge_bank({{"b1", bank1}}, base / "bank2"));
  // An episode of round r2 is deleted from its store: merging bank1 as a round must notice it
  // (was: skipped for every round that is itself a bank).
  const auto rec = admit::read_derived(bank::bank_fold_dir(bank1, "offset_0") / "train.jsonl").back();
  REQUIRE(rec.bank_round == std::optional<std::string>("r2"));
  const fs::path ep = records::StoreLayout{base / "store2"}.episode_dir(rec.episode_id);
  fs::remove_all(ep);
  REQUIRE_THROWS_WITH(bank::merge_bank({{"b1", bank1}}, base / "bank3"),
                      Catch::Contains(rec.episode_id) && Catch::Contains("gone"));
  CHECK(!fs::exists(base / "bank3"));
  // A round's whole episodes/ gone (the bank's episodes/r2 link dangles): refused as well.
  fs::remove_all(base / "store2" / "episodes");
  REQUIRE_THROWS_WITH(bank::merge_bank({{"b1", bank1}}, base / "bank3"), Catch::Contains("gone"));
  bank::MergeOptions unchecked;
  unchecked.verify_blobs = false;
  CHECK_NOTHROW(bank::merge_bank({{"b1", bank1}}, base / "bank3", unchecked));
}

TEST_CASE("merge: a bank written before markers is refused with a clear message; --force replaces it",
          "[bank][merge][fail_closed]") {
  const auto base = failbank::test::fresh_dir("merge-fc-legacy");
  const auto made = mfc_rounds(base, 12, 70);  // not a structured binding: lambdas capture r1, r2 (clang 14 lacks P1091)
  const fs::path r1 = made.first, r2 = made.second;
  const fs::path out = base / "bank";
  bank::merge_bank({{"r1", r1}, {"r2", r2}}, out);
  fs::remove(out / records::kWriterMarkerFile);
  const auto before = failbank::test::tree_digest(out);
  REQUIRE_THROWS_WITH(bank::merge_bank({{"r1", r1}}, out), Catch::Contains("a merged bank written before failbank marked"));
  CHECK(failbank::test::tree_digest(out) == before);
  bank::MergeOptions force;
  force.replace_unmarked = true;
  CHECK_NOTHROW(bank::merge_bank({{"r1", r1}}, out, force));
  CHECK(records::has_marker(out, "merge"));
  // --force never lets the bank overlap a round.
  for (const fs::path& bad : {r1, r1 / "derived", base, base / "store1" / "episodes"}) {
    INFO(bad);
    REQUIRE_THROWS_AS(bank::merge_bank({{"r1", r1}}, bad, force), failbank::invalid_argument);
  }
}

TEST_CASE("merge killed at every syscall leaves the old bank or the new one, never a mix",
          "[bank][merge][fail_closed][crash]") {
  const auto base = failbank::test::fresh_dir("merge-fc-kill");
  const auto made = mfc_rounds(base, 2, 12);  // not a structured binding: lambdas capture r1, r2 (clang 14 lacks P1091)
  const fs::path r1 = made.first, r2 = made.second;
  const fs::path out = base / "bank";
  bank::MergeOptions mo;
  mo.threads = 1;
  mo.require_round_train = false;  // tiny rounds: the asserts are not what this test is about
  mo.require_triggered_s1 = false;
  auto run = [&](int target) {
    if (target == 0) bank::merge_bank({{"r1", r1}, {"r2", r2}}, out, mo);
    else bank::merge_bank({{"r2", r2}, {"r1", r1}}, out, mo);
  };
  auto state = [&] { return failbank::test::tree_digest(out); };
  run(0);
  const auto a = state();
  run(1);
  const auto b = state();
  REQUIRE(a != b);
  int current = 1;
  std::size_t old_left = 0, new_left = 0, k = 1;
  for (;; ++k) {
    const int target = 1 - current;
    const auto r = failbank::test::run_traced([&] { run(target); }, k);
    INFO("kill at syscall " << k);
    const auto now = state();
    REQUIRE((now == a || now == b));
    const int got = now == a ? 0 : 1;
    if (!r.killed) {
      REQUIRE(r.exit_code == 0);
      REQUIRE(got == target);
      break;
    }
    (got == current ? old_left : new_left) += 1;
    current = got;
    REQUIRE(k < 100000);
  }
  UNSCOPED_INFO("merge: " << old_left << " kills left the old bank, " << new_left << " the new one");
  CHECK(old_left >= 10);
  CHECK(new_left > 0);
  run(0);  // sweeps the killed runs' work directories
  std::size_t stray = 0;
  for (const auto& e : fs::directory_iterator(base)) stray += e.path().filename().string().rfind(".bank.", 0) == 0;
  CHECK(stray == 0);
}

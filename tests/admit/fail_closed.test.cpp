// Issue 14 for Stage 2: derive and admit never destroy or poison their inputs, never accept a
// damaged source by default, and publish each fold as one unit (killed at every syscall).
#include <catch2/catch.hpp>

#include <fcntl.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <map>
#include <string>

#include "failbank/admit/admit_store.hpp"
#include "failbank/admit/controls_store.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/records/synthetic.hpp"
#include "../records/test_support.hpp"
#include "../support/syscall_kill.hpp"

using namespace failbank::admit;
namespace records = failbank::records;
namespace fs = std::filesystem;

namespace {
fs::path fc_fresh(const std::string& tag) { return failbank::test::fresh_dir("admit-fc-" + tag); }

records::synthetic::StoreSpec fc_spec(std::size_t episodes, std::size_t steps) {
  records::synthetic::StoreSpec s;
  s.episodes = episodes;
  s.steps_per_episode = steps;
  s.seed = 11;
  s.offsets = 3;
  s.image_side = 4;
  s.distinct_blobs_per_episode = 1;
  return s;
}

std::vector<fs::path> blob_files(const fs::path& root) {
  std::vector<fs::path> out;
  for (const auto& f : fs::recursive_directory_iterator(root / "blobs"))
    if (f.is_regular_file()) out.push_back(f.path());
  std::sort(out.begin(), out.end());
  return out;
}

void flip_byte(const fs::path& p, std::size_t at) {
  std::string bytes = records::detail::read_file(p);
  REQUIRE(at < bytes.size());
  bytes[at] = static_cast<char>(bytes[at] ^ 0x5a);
  std::ofstream(p, std::ios::binary | std::ios::trunc) << bytes;
}

std::size_t count_entries(const fs::path& dir) {
  std::size_t n = 0;
  for ([[maybe_unused]] const auto& e : fs::recursive_directory_iterator(dir)) ++n;
  return n;
}
}  // namespace

TEST_CASE("derive verifies blobs by default and fails closed on a missing or damaged one", "[admit][fail_closed]") {
  REQUIRE(records::ReaderOptions{}.verify_blobs);  // the public default (was false)
  REQUIRE(DeriveOptions{}.verify_blobs);
  for (const char* damage : {"delete", "flip", "truncate", "no blobs/"}) {
    INFO(damage);
    const fs::path root = fc_fresh("blob");
    records::synthetic::write_store(root, fc_spec(6, 12));
    const auto blobs = blob_files(root);
    REQUIRE(!blobs.empty());
    const fs::path victim = blobs[blobs.size() / 2];
    const std::string d(damage);
    if (d == "delete") fs::remove(victim);
    else if (d == "flip") flip_byte(victim, fs::file_size(victim) - 1);
    else if (d == "truncate") fs::resize_file(victim, fs::file_size(victim) - 3);
    else fs::remove_all(root / "blobs");

    // The release's listing of refusals (fail_on_refusal = false, `--allow-refused`): the
    // damaged episode is refused, naming the blob; a store with every episode refused fails.
    DeriveOptions listing;
    listing.fail_on_refusal = false;
    if (d != "no blobs/") {
      const DeriveSummary listed = derive_store(root, listing);
      REQUIRE(!listed.refusals.empty());
      REQUIRE_THAT(listed.refusals[0], Catch::Contains(victim.filename().string()));
      REQUIRE(listed.episodes < 6);
    } else {
      REQUIRE_THROWS_WITH(derive_store(root, listing, fc_fresh("blob-none") / "r"), Catch::Contains("none derived"));
    }

    // The default (fail closed, the API as the CLI): nothing is published, the error names the
    // store and the episode.
    const fs::path out = fc_fresh("blob-out");
    REQUIRE(DeriveOptions{}.fail_on_refusal);
    REQUIRE_THROWS_WITH(derive_store(root, {}, out / "r"),
                        Catch::Contains("refused") && Catch::Contains("blob") && Catch::Contains(root.string()));
    REQUIRE(!fs::exists(out / "r" / "derived" / "folds" / "offset_0"));

    // The opt-out restores the unverified read (what every CLI path did before: identical output).
    DeriveOptions fast;
    fast.verify_blobs = false;
    REQUIRE(derive_store(root, fast, out / "fast").refusals.empty());
  }
}

TEST_CASE("derive refuses outputs that overlap the store or were not written by derive", "[admit][fail_closed]") {
  const fs::path root = fc_fresh("overlap");
  records::synthetic::write_store(root, fc_spec(4, 10));
  const auto before = failbank::test::tree_digest(root);
  for (const fs::path& bad : {root / "episodes", root / "episodes" / "x", root / "blobs", root.parent_path(),
                              root / "results"}) {
    INFO(bad);
    REQUIRE_THROWS_AS(derive_store(root, {}, bad), failbank::invalid_argument);
  }
  REQUIRE(failbank::test::tree_digest(root) == before);  // nothing written into the store
  REQUIRE(records::StoreReader(root).load_all().second.refusals.empty());

  // Held-out offsets are path components: no separators, '..' or empty names.
  for (const char* off : {"/../../../escape", "../x", "", ".."}) {
    DeriveOptions o;
    o.heldout_offsets = {off};
    REQUIRE_THROWS_AS(derive_store(root, o), failbank::invalid_argument);
  }
  REQUIRE(failbank::test::tree_digest(root) == before);

  // A folder with someone's file is not replaced; an empty one and derive's own output are.
  const fs::path user = fc_fresh("user");
  std::ofstream(user / "notes.txt") << "mine\n";
  REQUIRE_THROWS_WITH(derive_store(root, {}, user), Catch::Contains("not written by failbank derive"));
  REQUIRE(fs::is_regular_file(user / "notes.txt"));
  const fs::path fold_user = fc_fresh("fold-user");
  fs::create_directories(fold_user / "derived" / "folds" / "offset_0");
  std::ofstream(fold_user / "derived" / "folds" / "offset_0" / "keep.txt") << "mine\n";
  records::write_marker(fold_user, "derive");  // even inside a root derive owns
  REQUIRE_THROWS_AS(derive_store(root, {}, fold_user), failbank::invalid_argument);
  REQUIRE(fs::is_regular_file(fold_user / "derived" / "folds" / "offset_0" / "keep.txt"));
  const fs::path empty = fc_fresh("empty");
  REQUIRE(derive_store(root, {}, empty).episodes == 4);
  REQUIRE(derive_store(root, {}, empty).episodes == 4);  // its own output: replaced
  REQUIRE(derive_store(root).episodes == 4);             // into the store (the release's layout)
  REQUIRE(derive_store(root).episodes == 4);
}

TEST_CASE("admit refuses a destination overlapping its source and fails on a vanished episode", "[admit][fail_closed]") {
  const fs::path root = fc_fresh("admit");
  records::synthetic::write_store(root, fc_spec(6, 40));
  const fs::path derived = fc_fresh("admit-derived");
  derive_store(root, {}, derived);
  const auto before = failbank::test::tree_digest(derived);
  for (const fs::path& bad : {derived, derived / "inner", derived / "derived", derived.parent_path(), root / "episodes"}) {
    INFO(bad);
    REQUIRE_THROWS_AS(admit_store(derived, bad), failbank::invalid_argument);
  }
  REQUIRE(failbank::test::tree_digest(derived) == before);
  const fs::path user = fc_fresh("admit-user");
  std::ofstream(user / "notes.txt") << "mine\n";
  REQUIRE_THROWS_AS(admit_store(derived, user), failbank::invalid_argument);
  REQUIRE(fs::is_regular_file(user / "notes.txt"));
  REQUIRE_THROWS_AS(admit_store(derived, fc_fresh("admit-fold"), "../offset_0"), failbank::invalid_argument);

  const fs::path dst = fc_fresh("admit-dst");
  admit_store(derived, dst);
  admit_store(derived, dst);  // its own output: replaced

  // An episode the fold lists is deleted from the store: admit fails naming its directory.
  const auto d0 = read_derived(derived / "derived" / "folds" / "offset_0" / "train.jsonl").front();
  const fs::path ep = records::StoreLayout{root}.episode_dir(d0.episode_id);
  fs::remove_all(ep);
  REQUIRE_THROWS_WITH(admit_store(derived, fc_fresh("admit-gone")), Catch::Contains(d0.episode_id) && Catch::Contains("gone"));
  AdmitConfig unchecked;
  unchecked.verify_sources = false;
  REQUIRE_NOTHROW(admit_store(derived, fc_fresh("admit-gone2"), "offset_0", unchecked));
}

TEST_CASE("admit fails closed on a damaged blob of the source", "[admit][fail_closed]") {
  const fs::path root = fc_fresh("admit-blob");
  records::synthetic::write_store(root, fc_spec(6, 40));
  const fs::path derived = fc_fresh("admit-blob-derived");
  derive_store(root, {}, derived);
  const auto blobs = blob_files(root);
  for (const auto& b : blobs) flip_byte(b, 20);
  REQUIRE_THROWS_WITH(admit_store(derived, fc_fresh("admit-blob-dst")), Catch::Contains("sha256"));
}

TEST_CASE("derive fails naming the path of an episode folder deleted from the store", "[admit][fail_closed]") {
  const fs::path root = fc_fresh("gone-ep");
  records::synthetic::write_store(root, fc_spec(5, 10));
  REQUIRE(derive_store(root, {}, fc_fresh("gone-ep-ok")).episodes == 5);
  const auto dirs = records::StoreReader(root).episode_dirs();
  const fs::path victim = dirs[2];
  fs::remove_all(victim);
  const fs::path out = fc_fresh("gone-ep-out");
  REQUIRE_THROWS_WITH(derive_store(root, {}, out / "r"), Catch::Contains(victim.string()) && Catch::Contains("missing"));
  CHECK(!fs::exists(out / "r" / "derived" / "folds" / "offset_0"));
  // The fused pipeline (derive + admit in one pass) fails the same way.
  FusedAdmission fused;
  fused.round_root = out / "round";
  REQUIRE_THROWS_WITH(run_pipeline(root, {}, out / "r2", &fused), Catch::Contains(victim.string()));
  CHECK(!fs::exists(fused.round_root / "derived" / "folds" / "offset_0"));
  // --allow-refused: the rest is derived and the missing episode listed.
  DeriveOptions listing;
  listing.fail_on_refusal = false;
  const DeriveSummary s = derive_store(root, listing, out / "r3");
  CHECK(s.episodes == 4);
  REQUIRE(s.refusals.size() == 1);
  CHECK_THAT(s.refusals[0], Catch::Contains(victim.string()));
  // Without the committed/ index (a release-written or older store) the deletion is not seen.
  fs::remove_all(records::StoreLayout{root}.committed());
  CHECK(derive_store(root, {}, out / "r4").episodes == 4);
}

TEST_CASE("run_pipeline fails closed by default when episodes are refused", "[admit][fail_closed]") {
  const fs::path root = fc_fresh("all-refused");
  records::synthetic::write_store(root, fc_spec(4, 10));
  fs::remove_all(root / "blobs");  // every episode refused
  const auto dirs = records::StoreReader(root).episode_dirs();
  const fs::path out = fc_fresh("all-refused-out");
  FusedAdmission fused;
  fused.round_root = out / "round";
  // The error names the store and the first refused episode; nothing is published.
  REQUIRE_THROWS_WITH(run_pipeline(root, {}, out / "d", &fused),
                      Catch::Contains(root.string()) && Catch::Contains("the first: " + dirs[0].string()));
  CHECK(!fs::exists(out / "d" / "derived" / "folds" / "offset_0"));
  CHECK(!fs::exists(fused.round_root / "derived" / "folds" / "offset_0"));
  // Tolerating refusals does not turn a store with none derivable into an empty bank.
  DeriveOptions listing;
  listing.fail_on_refusal = false;
  REQUIRE_THROWS_WITH(run_pipeline(root, listing, out / "d", &fused), Catch::Contains("none derived"));
  CHECK(!fs::exists(fused.round_root / "derived" / "folds" / "offset_0"));
  // The explicit opt-out of the blob check (a store whose blobs are verified otherwise) derives.
  DeriveOptions unverified;
  unverified.verify_blobs = false;
  CHECK(run_pipeline(root, unverified, out / "d", &fused).derive.episodes == 4);
}

TEST_CASE("outputs written before the marker existed: a clear refusal, and replace_unmarked (--force)",
          "[admit][fail_closed]") {
  const fs::path root = fc_fresh("legacy");
  records::synthetic::write_store(root, fc_spec(6, 40));
  const fs::path derived = fc_fresh("legacy-derived");
  derive_store(root, {}, derived);
  const fs::path dst = fc_fresh("legacy-admitted");
  admit_store(derived, dst);
  // Strip the markers: what a failbank before markers (or the release) left.
  for (const fs::path& d : {derived, fold_dir(derived, "0"), dst, dst / "derived" / "folds" / "offset_0"})
    fs::remove(d / records::kWriterMarkerFile);
  const auto derived_before = failbank::test::tree_digest(derived);
  REQUIRE_THROWS_WITH(derive_store(root, {}, derived), Catch::Contains("written before failbank marked") &&
                                                          Catch::Contains("--force"));
  REQUIRE_THROWS_WITH(admit_store(derived, dst), Catch::Contains("written before failbank marked"));
  CHECK(failbank::test::tree_digest(derived) == derived_before);
  // Into the store itself (the release's layout): its fold is refused the same way.
  derive_store(root);
  fs::remove(fold_dir(root, "0") / records::kWriterMarkerFile);
  REQUIRE_THROWS_WITH(derive_store(root), Catch::Contains("a derived or admitted fold"));

  DeriveOptions force;
  force.replace_unmarked = true;
  CHECK(derive_store(root, force).episodes == 6);
  CHECK(records::has_marker(fold_dir(root, "0"), "derive"));
  CHECK(derive_store(root, force, derived).episodes == 6);
  CHECK(records::has_marker(derived, "derive"));
  AdmitConfig cforce;
  cforce.replace_unmarked = true;
  CHECK_NOTHROW(admit_store(derived, dst, "offset_0", cforce));
  CHECK(records::has_marker(dst / "derived" / "folds" / "offset_0", "admit"));
  // --force never lets an output overlap an input.
  for (const fs::path& bad : {root / "episodes", root / "blobs" / "x", root.parent_path()}) {
    INFO(bad);
    REQUIRE_THROWS_AS(derive_store(root, force, bad), failbank::invalid_argument);
  }
  for (const fs::path& bad : {derived, derived / "derived", derived.parent_path(), root / "episodes"}) {
    INFO(bad);
    REQUIRE_THROWS_AS(admit_store(derived, bad, "offset_0", cforce), failbank::invalid_argument);
  }
  REQUIRE(records::StoreReader(root).load_all().second.refusals.empty());
}

TEST_CASE("controls publishes its four banks as one unit and keeps the other folds", "[admit][fail_closed]") {
  const fs::path root = fc_fresh("controls");
  records::synthetic::write_store(root, fc_spec(6, 40));
  const fs::path derived = fc_fresh("controls-derived");
  DeriveOptions two;
  two.heldout_offsets = {"0", "1"};
  derive_store(root, two, derived);
  const fs::path admitted = fc_fresh("controls-admitted");
  admit_store(derived, admitted, "offset_0");
  admit_store(derived, admitted, "offset_1");
  const fs::path dst = fc_fresh("controls-dst") / "ctl";
  write_controls(admitted, dst, "offset_0", 17, 0.0);
  write_controls(admitted, dst, "offset_1", 17, 0.0);
  for (const char* c : {"sft0", "sham", "sftpos", "correction_only"})
    for (const char* f : {"offset_0", "offset_1"}) {
      INFO(c << " " << f);
      CHECK(fs::is_regular_file(dst / c / "derived" / "folds" / f / "train.jsonl"));
      CHECK(fs::is_regular_file(dst / c / "derived" / "folds" / f / "control.json"));
    }
  CHECK(records::has_marker(dst, "controls"));
  // No work directories are left beside it.
  std::size_t stray = 0;
  for (const auto& e : fs::directory_iterator(dst.parent_path()))
    stray += e.path().filename().string().rfind("." + dst.filename().string() + ".", 0) == 0;
  CHECK(stray == 0);
  // An unmarked controls folder: a clear refusal, --force replaces it, never the source.
  fs::remove(dst / records::kWriterMarkerFile);
  REQUIRE_THROWS_WITH(write_controls(admitted, dst, "offset_0", 17, 0.0), Catch::Contains("a folder of control banks"));
  CHECK_NOTHROW(write_controls(admitted, dst, "offset_0", 17, 0.0, {}, true));
  REQUIRE_THROWS_AS(write_controls(admitted, admitted / "ctl", "offset_0", 17, 0.0, {}, true), failbank::invalid_argument);
}

namespace {
/// Kill `run` at every syscall k = 1, 2, … until a run completes; after each kill `state()` must
/// be one of `a` or `b`. `run(target)` writes the target state (0 = a, 1 = b); each attempt aims
/// at the state the output is not in. Returns {kills that left the old state, that left the new}.
std::pair<std::size_t, std::size_t> kill_everywhere(const std::function<void(int)>& run,
                                                     const std::function<std::map<std::string, std::string>()>& state,
                                                     const std::map<std::string, std::string>& a,
                                                     const std::map<std::string, std::string>& b) {
  REQUIRE(a != b);
  int current = state() == a ? 0 : 1;
  REQUIRE(state() == (current == 0 ? a : b));
  std::size_t old_left = 0, new_left = 0, k = 1;
  for (;; ++k) {
    const int target = 1 - current;
    const auto r = failbank::test::run_traced([&] { run(target); }, k);
    const auto now = state();
    INFO("kill at syscall " << k);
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
  return {old_left, new_left};
}

std::size_t partial_siblings(const fs::path& dir) {
  std::size_t n = 0;
  for (const auto& e : fs::directory_iterator(dir)) n += e.path().filename().string().find(".partial-") != std::string::npos;
  return n;
}
}  // namespace

TEST_CASE("derive killed at every syscall leaves the old fold or the new one, never a mix", "[admit][fail_closed][crash]") {
  const fs::path root = fc_fresh("kill-derive");
  records::synthetic::write_store(root, fc_spec(3, 6));
  auto run = [&](int target) {
    DeriveOptions o;
    o.threads = 1;
    o.thresholds.risk_threshold = target == 0 ? 0.1087 : 0.3;  // different stages, same files
    derive_store(root, o);
  };
  const fs::path fold = fold_dir(root, "0");
  auto state = [&] { return failbank::test::tree_digest(fold); };
  run(0);
  const auto a = state();
  run(1);
  const auto b = state();
  const auto [old_left, new_left] = kill_everywhere(run, state, a, b);
  UNSCOPED_INFO("derive: " << old_left << " kills left the old fold, " << new_left << " the new one");
  CHECK(old_left >= 10);
  CHECK(new_left > 0);
  run(0);  // a finished run sweeps the killed runs' work directories
  CHECK(partial_siblings(fold.parent_path()) == 0);
}

TEST_CASE("admit killed at every syscall leaves the old round or the new one, never a mix", "[admit][fail_closed][crash]") {
  const fs::path root = fc_fresh("kill-admit");
  records::synthetic::write_store(root, fc_spec(3, 30));
  const fs::path derived = fc_fresh("kill-admit-derived");
  derive_store(root, {}, derived);
  const fs::path dst = fc_fresh("kill-admit-dst");
  auto run = [&](int target) {
    AdmitConfig cfg;
    cfg.mode = target == 0 ? AdmissionMode::s1s2 : AdmissionMode::s1;
    admit_store(derived, dst, "offset_0", cfg);
  };
  const fs::path fold = dst / "derived" / "folds" / "offset_0";
  auto state = [&] { return failbank::test::tree_digest(fold); };
  run(0);
  const auto a = state();
  run(1);
  const auto b = state();
  const auto [old_left, new_left] = kill_everywhere(run, state, a, b);
  UNSCOPED_INFO("admit: " << old_left << " kills left the old round, " << new_left << " the new one");
  CHECK(old_left >= 10);
  CHECK(new_left > 0);
  run(0);
  CHECK(partial_siblings(fold.parent_path()) == 0);
  CHECK(count_entries(dst) > 0);
}

TEST_CASE("controls killed at every syscall leaves the old four banks or the new four, never a mix",
          "[admit][fail_closed][crash]") {
  const fs::path root = fc_fresh("kill-controls");
  records::synthetic::write_store(root, fc_spec(3, 30));
  const fs::path derived = fc_fresh("kill-controls-derived");
  derive_store(root, {}, derived);
  const fs::path admitted = fc_fresh("kill-controls-admitted");
  admit_store(derived, admitted);
  const fs::path dst = fc_fresh("kill-controls-dst") / "ctl";
  // Two runs that differ in every bank: the SHAM seed and the quiet weight in control.json.
  auto run = [&](int target) { write_controls(admitted, dst, "offset_0", target == 0 ? 17 : 18, target == 0 ? 0.0 : 0.5); };
  auto state = [&] { return failbank::test::tree_digest(dst); };
  run(0);
  const auto a = state();
  run(1);
  const auto b = state();
  const auto [old_left, new_left] = kill_everywhere(run, state, a, b);
  UNSCOPED_INFO("controls: " << old_left << " kills left the old banks, " << new_left << " the new ones");
  CHECK(old_left >= 10);
  CHECK(new_left > 0);
  run(0);
  CHECK(partial_siblings(dst.parent_path()) == 0);
}

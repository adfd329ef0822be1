// records/output_guard.hpp (overlap refusal, writer markers, one-rename publish) and
// records/store_sweep.hpp (the temp-file sweep); parse positions in the reader's refusals.
#include <catch2/catch.hpp>

#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>

#include "failbank/records/episode_store.hpp"
#include "failbank/records/output_guard.hpp"
#include "failbank/records/store_sweep.hpp"
#include "failbank/records/synthetic.hpp"
#include "test_support.hpp"

using namespace failbank::records;
namespace fs = std::filesystem;

namespace {
/// A pid that is certainly not running: a child that has exited and been reaped.
long og_dead_pid() {
  const pid_t pid = ::fork();
  if (pid == 0) ::_exit(0);
  int st = 0;
  ::waitpid(pid, &st, 0);
  return static_cast<long>(pid);
}

void og_touch(const fs::path& p, std::chrono::seconds age) {
  fs::create_directories(p.parent_path());
  std::ofstream(p) << "x";
  fs::last_write_time(p, fs::file_time_type::clock::now() - age);
}
}  // namespace

TEST_CASE("refuse_overlap refuses an output that is, contains or lies inside an input", "[records][output_guard]") {
  const fs::path base = failbank::test::fresh_dir("og-overlap");
  fs::create_directories(base / "in" / "sub");
  fs::create_directories(base / "other");
  fs::create_directory_symlink(base / "in", base / "link");
  REQUIRE_THROWS_WITH(refuse_overlap("x", base / "in", {base / "in"}), Catch::Contains("is the input"));
  REQUIRE_THROWS_WITH(refuse_overlap("x", base / "in/sub/new", {base / "in"}), Catch::Contains("lies inside"));
  REQUIRE_THROWS_WITH(refuse_overlap("x", base, {base / "in"}), Catch::Contains("contains the input"));
  REQUIRE_THROWS_WITH(refuse_overlap("x", base / "link/sub", {base / "in"}), Catch::Contains("lies inside"));  // via a symlink
  REQUIRE_THROWS_WITH(refuse_overlap("x", base / "in/", {base / "in"}), Catch::Contains("is the input"));    // trailing '/'
  REQUIRE_THROWS_WITH(refuse_overlap("x", base / "other/../in/sub", {base / "in"}), Catch::Contains("lies inside"));
  REQUIRE_NOTHROW(refuse_overlap("x", base / "other", {base / "in"}));
  REQUIRE_NOTHROW(refuse_overlap("x", base / "in2", {base / "in"}));  // a name prefix is not containment
  for (const char* bad : {"", ".", "..", "a/b", "/abs"}) REQUIRE_THROWS(require_plain_name("fold", bad));
  REQUIRE_NOTHROW(require_plain_name("fold", "offset_0"));
}

TEST_CASE("check_output_dir accepts only absent, empty or own-marked directories", "[records][output_guard]") {
  const fs::path base = failbank::test::fresh_dir("og-marker");
  REQUIRE_NOTHROW(check_output_dir("merge", base / "absent"));
  fs::create_directories(base / "empty");
  REQUIRE_NOTHROW(check_output_dir("merge", base / "empty"));
  std::ofstream(base / "file") << "x";
  REQUIRE_THROWS(check_output_dir("merge", base / "file"));
  fs::create_directories(base / "user");
  std::ofstream(base / "user" / "notes.txt") << "mine";
  REQUIRE_THROWS_WITH(check_output_dir("merge", base / "user"), Catch::Contains("not written by failbank merge"));
  write_marker(base / "user", "derive");
  REQUIRE_THROWS(check_output_dir("merge", base / "user"));  // another command's output
  write_marker(base / "user", "merge");
  REQUIRE_NOTHROW(check_output_dir("merge", base / "user"));
}

TEST_CASE("publish_dir replaces a tree in one step and sweeps a killed run's work directory", "[records][output_guard]") {
  const fs::path base = failbank::test::fresh_dir("og-publish");
  const fs::path dest = base / "fold";
  fs::path w = make_work_dir(dest);
  std::ofstream(w / "a") << "old";
  publish_dir(w, dest);
  REQUIRE(detail::read_file(dest / "a") == "old");
  w = make_work_dir(dest);
  std::ofstream(w / "b") << "new";
  publish_dir(w, dest);  // non-empty destination: RENAME_EXCHANGE, then the old tree is removed
  REQUIRE(!fs::exists(dest / "a"));
  REQUIRE(detail::read_file(dest / "b") == "new");
  std::size_t siblings = 0;
  for ([[maybe_unused]] const auto& e : fs::directory_iterator(base)) ++siblings;
  REQUIRE(siblings == 1);
  // A work directory of a writer that died is swept by the next make_work_dir; a live one is not.
  const fs::path dead = base / (".fold.partial-" + std::to_string(og_dead_pid()) + "-1-2-3");
  const fs::path live = base / (".fold.partial-" + std::to_string(::getpid() == 1 ? 2 : 1) + "-1-2-3");  // pid 1 runs
  fs::create_directories(dead);
  fs::create_directories(live);
  w = make_work_dir(dest);
  CHECK(!fs::exists(dead));
  CHECK(fs::exists(live));
  REQUIRE_THROWS(publish_dir(w, dest, false, /*replace=*/false));
}

TEST_CASE("store gc removes dead writers' old temp files, never a live or young one", "[records][store_sweep]") {
  const fs::path root = failbank::test::fresh_dir("og-sweep");
  synthetic::StoreSpec spec;
  spec.episodes = 2;
  spec.steps_per_episode = 5;
  synthetic::write_store(root, spec);
  const auto before = failbank::test::tree_digest(root);
  const std::string dead = std::to_string(og_dead_pid());
  const std::string live = "1";  // init: always running
  const auto old = std::chrono::seconds(3600), young = std::chrono::seconds(5);
  const fs::path d_blob = root / "blobs/ab" / (".tmp-abcdef01-" + dead + "-7-0-123");
  const fs::path d_result = root / "results/x" / (".result.json.tmp-" + dead + "-7-1-123");
  const fs::path d_fold = root / "derived/folds" / (".offset_0.partial-" + dead + "-7-2-123") / "train.jsonl";
  const fs::path l_blob = root / "blobs/ab" / (".tmp-abcdef01-" + live + "-7-0-123");
  const fs::path y_result = root / "results/y" / (".result.json.tmp-" + dead + "-7-3-123");
  og_touch(d_blob, old);
  og_touch(d_result, old);
  og_touch(d_fold, old);
  fs::last_write_time(d_fold.parent_path(), fs::file_time_type::clock::now() - old);
  og_touch(l_blob, old);
  og_touch(y_result, young);
  fs::create_directories(root / ".partial/cd/cdcdcdcdcdcdcdcdcdcdcdcd");

  SweepOptions dry;
  dry.dry_run = true;
  CHECK(sweep_store(root, dry).removed.size() == 3);
  CHECK(fs::exists(d_blob));
  const SweepReport r = sweep_store(root);
  CHECK(r.removed.size() == 3);
  CHECK(r.kept_live == 1);
  CHECK(r.kept_young == 1);
  CHECK(r.partial_episodes == 1);
  CHECK(!fs::exists(d_blob));
  CHECK(!fs::exists(d_result));
  CHECK(!fs::exists(d_fold.parent_path()));
  CHECK(fs::exists(l_blob));
  CHECK(fs::exists(y_result));
  // Nothing else was touched: the store still reads whole.
  StoreReader reader(root);
  const auto [eps, scan] = reader.load_all();
  CHECK(eps.size() == 2);
  CHECK(scan.refusals.empty());
  const auto after = failbank::test::tree_digest(root);
  for (const auto& [path, digest] : before) CHECK(after.count(path) == 1);
  CHECK(detail::temp_name_pid(".tmp-abcdef01-4242-1-2-3") == 4242);
  CHECK(detail::temp_name_pid(".train.jsonl.tmp-4242-1-2-3") == 4242);
  CHECK(detail::temp_name_pid("train.jsonl") == 0);
  CHECK(detail::temp_name_pid("abcdef.npy") == 0);
}

TEST_CASE("a damaged COMPLETE is refused with its line and column", "[records][store]") {
  const fs::path root = failbank::test::fresh_dir("og-complete");
  synthetic::StoreSpec spec;
  spec.episodes = 1;
  spec.steps_per_episode = 3;
  synthetic::write_store(root, spec);
  StoreReader reader(root);
  const fs::path dir = reader.episode_dirs().at(0);
  std::ofstream(dir / kCompleteFile, std::ios::trunc) << "{\n  \"schema_version\": 1,\n  oops\n}\n";
  const auto load = reader.load(dir);
  REQUIRE(load.refusal);
  CHECK_THAT(load.refusal->message(), Catch::Contains(dir.string()) && Catch::Contains("line 3, column"));
}

TEST_CASE("the view reader's blob check refuses as the full reader does", "[records][store][blobs]") {
  const fs::path root = failbank::test::fresh_dir("og-viewblobs");
  synthetic::StoreSpec spec;
  spec.episodes = 4;
  spec.steps_per_episode = 6;
  spec.distinct_blobs_per_episode = 2;
  synthetic::write_store(root, spec);
  std::vector<fs::path> blobs;
  for (const auto& f : fs::recursive_directory_iterator(root / "blobs"))
    if (f.is_regular_file()) blobs.push_back(f.path());
  std::sort(blobs.begin(), blobs.end());
  REQUIRE(blobs.size() >= 4);
  fs::resize_file(blobs[0], fs::file_size(blobs[0]) - 1);  // size
  {
    std::string b = detail::read_file(blobs[1]);
    b.back() = static_cast<char>(b.back() ^ 1);
    std::ofstream(blobs[1], std::ios::binary | std::ios::trunc) << b;  // sha256
  }
  fs::remove(blobs[2]);  // missing
  std::size_t refused = 0;
  for (const auto& dir : StoreReader(root).episode_dirs()) {
    StoreReader full(root), view(root);
    ViewScratch vs;
    const auto a = full.load(dir);
    const auto b = view.load_view(dir, vs);
    REQUIRE(a.refusal.has_value() == b.has_value());
    if (b) {
      ++refused;
      CHECK(a.refusal->reason == b->reason);
    }
  }
  CHECK(refused >= 1);
  ReaderOptions off;
  off.verify_blobs = false;
  for (const auto& dir : StoreReader(root).episode_dirs()) {
    ViewScratch vs;
    CHECK_FALSE(StoreReader(root, off).load_view(dir, vs).has_value());
  }
}

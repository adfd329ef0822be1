// Issue 14: a store's committed/ index (records/episode_store.hpp) lets the reader notice an
// episode folder deleted from episodes/, which nothing else lists; a store without the index
// (the release's, or an older one of ours) still reads, with that deletion then not detectable.
#include <catch2/catch.hpp>

#include <filesystem>
#include <string>

#include "failbank/records/episode_store.hpp"
#include "failbank/records/synthetic.hpp"
#include "test_support.hpp"
#include "../support/syscall_kill.hpp"

namespace {
namespace ci_fs = std::filesystem;

failbank::records::synthetic::StoreSpec committed_index_spec() {
  failbank::records::synthetic::StoreSpec s;
  s.episodes = 4;
  s.steps_per_episode = 6;
  s.seed = 5;
  s.image_side = 4;
  s.distinct_blobs_per_episode = 1;
  return s;
}
}  // namespace

TEST_CASE("the committed/ index lists every committed episode; a deleted episode folder is refused by path",
          "[records][store][fail_closed]") {
  namespace rec = failbank::records;
  const ci_fs::path root = failbank::test::fresh_dir("committed-index");
  rec::synthetic::write_store(root, committed_index_spec());
  rec::StoreReader reader(root);
  const auto dirs = reader.episode_dirs();
  REQUIRE(dirs.size() == 4);
  REQUIRE(reader.committed_ids().size() == 4);
  for (const auto& d : dirs) CHECK(ci_fs::is_regular_file(rec::StoreLayout{root}.committed_entry(d.filename().string())));
  REQUIRE(reader.load_all().second.refusals.empty());

  // Delete one whole episode folder: every scan now refuses it, naming the folder.
  const ci_fs::path victim = dirs[1];
  ci_fs::remove_all(victim);
  const auto [eps, scan] = rec::StoreReader(root).load_all();
  CHECK(eps.size() == 3);
  REQUIRE(scan.refusals.size() == 1);
  CHECK(scan.refusals[0].path == victim);
  CHECK_THAT(scan.refusals[0].message(), Catch::Contains(victim.string()) && Catch::Contains("missing"));
  REQUIRE(reader.missing_episodes().size() == 1);

  // An episode left unfinished in .partial/ is neither indexed nor missing.
  {
    rec::EpisodeRaw h = rec::synthetic::make_episode_header(committed_index_spec(), 7);
    rec::EpisodeWriter w(root, h, rec::EpisodeWriterOptions{false});
    CHECK(reader.committed_ids().size() == 4);
    CHECK(reader.missing_episodes().size() == 1);
  }
  // A writer reports its index entry.
  rec::EpisodeRaw h = rec::synthetic::make_episode_header(committed_index_spec(), 8);
  rec::EpisodeWriter w(root, h, rec::EpisodeWriterOptions{false});
  w.commit(failbank::records::Json{{"init_state_offset", 0}});
  CHECK(w.indexed());
  CHECK(reader.committed_ids().size() == 5);
}

TEST_CASE("a store without the committed/ index still reads (a deleted folder is then not detectable)",
          "[records][store][interop]") {
  namespace rec = failbank::records;
  const ci_fs::path root = failbank::test::fresh_dir("committed-index-none");
  rec::synthetic::write_store(root, committed_index_spec());
  ci_fs::remove_all(rec::StoreLayout{root}.committed());  // as the release (or an older failbank) writes it
  rec::StoreReader reader(root);
  REQUIRE(reader.committed_ids().empty());
  ci_fs::remove_all(reader.episode_dirs()[0]);
  const auto [eps, scan] = reader.load_all();
  CHECK(eps.size() == 3);
  CHECK(scan.refusals.empty());  // what the index exists for: without it, nothing lists the episode
  // Stray names in committed/ are not episode ids and are ignored.
  ci_fs::create_directories(rec::StoreLayout{root}.committed() / "ab");
  { std::ofstream(rec::StoreLayout{root}.committed() / "ab" / "notes.txt") << "x\n"; }
  CHECK(reader.committed_ids().empty());
}

TEST_CASE("an episode writer killed at every syscall never leaves an index entry without its episode",
          "[records][store][crash]") {
  namespace rec = failbank::records;
  const ci_fs::path root = failbank::test::fresh_dir("committed-index-kill");
  auto spec = committed_index_spec();
  spec.steps_per_episode = 3;
  spec.durable = true;  // the fsyncs are syscalls to be killed at too
  std::size_t done = 0, kills = 0, committed_unindexed = 0;
  for (std::size_t k = 1;; ++k) {
    INFO("kill at syscall " << k);
    const std::size_t i = 100 + k;  // a fresh episode id per attempt
    const auto r = failbank::test::run_traced([&] { rec::synthetic::write_episode(root, spec, i); }, k);
    rec::StoreReader reader(root);
    const auto [eps, scan] = reader.load_all();
    // Never a half episode, never an index entry whose episode is not there.
    for (const auto& f : scan.refusals) INFO(f.message());
    REQUIRE(scan.refusals.empty());
    REQUIRE((eps.size() == done || eps.size() == done + 1));
    if (eps.size() == done + 1) {
      ++done;
      const std::string id = rec::synthetic::make_episode_header(spec, i).episode_id;
      if (!ci_fs::exists(rec::StoreLayout{root}.committed_entry(id))) ++committed_unindexed;
    }
    if (!r.killed) {
      REQUIRE(r.exit_code == 0);
      break;
    }
    ++kills;
    REQUIRE(k < 10000);
  }
  UNSCOPED_INFO("episode writer: " << kills << " kills, " << done << " episodes committed, " << committed_unindexed
                                   << " committed but not indexed");
  CHECK(kills >= 10);
  CHECK(committed_unindexed >= 1);  // a kill between the rename and the index entry: readable, not indexed
  CHECK(rec::StoreReader(root).committed_ids().size() == done - committed_unindexed);
}

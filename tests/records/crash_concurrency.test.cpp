// Crash safety (SIGKILL mid-write) and concurrent blob writers (threads and processes).
#include <catch2/catch.hpp>

#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <set>
#include <thread>
#include <vector>

#include "failbank/core/rng.hpp"
#include "failbank/records/blob_store.hpp"
#include "failbank/records/episode_store.hpp"
#include "failbank/records/synthetic.hpp"
#include "test_support.hpp"

using namespace failbank::records;
namespace fs = std::filesystem;

namespace {
// Episode directories in progress (<root>/.partial/<shard>/<id>). Listed with error codes: the
// writer renames them away while we look.
std::set<fs::path> partial_episodes(const fs::path& root) {
  std::set<fs::path> out;
  std::error_code ec;
  for (fs::directory_iterator s(root / ".partial", ec), end; !ec && s != end; s.increment(ec))
    for (fs::directory_iterator e(s->path(), ec), end2; !ec && e != end2; e.increment(ec)) out.insert(e->path());
  return out;
}
}  // namespace

TEST_CASE("a writer killed with SIGKILL mid write leaves only complete episodes", "[records][store][crash]") {
  const auto root = failbank::test::fresh_dir("crash");
  synthetic::StoreSpec spec;
  spec.episodes = 100000;  // far more than the child can finish before it is killed
  spec.steps_per_episode = 40;
  spec.distinct_blobs_per_episode = 2;
  failbank::Rng rng(2024);
  std::size_t next_episode = 0;
  std::size_t total_seen = 0;
  std::size_t interrupted = 0;
  for (int round = 0; round < 4; ++round) {
    // Alternate the fsync'd path (≈0.4 s per episode on this VM) and the page-cache path
    // (≈30 ms), killing at a random moment that usually falls inside an episode.
    spec.durable = round % 2 == 1;
    const useconds_t delay = spec.durable ? static_cast<useconds_t>(400000 + rng.uniform_index(1000000))
                                          : static_cast<useconds_t>(30000 + rng.uniform_index(150000));
    const std::size_t first = next_episode;
    const pid_t pid = ::fork();
    REQUIRE(pid >= 0);
    if (pid == 0) {
      try {
        for (std::size_t i = first;; ++i) synthetic::write_episode(root, spec, i);
      } catch (...) {
      }
      ::_exit(0);
    }
    // Kill at a random moment, but only while an episode is in progress: a kill that lands between
    // two episodes tests nothing (on a loaded machine that happened in all 4 rounds about once in
    // 12 runs, and the check that the kills interrupted episodes failed).
    const auto stale = partial_episodes(root);
    ::usleep(delay);
    for (int poll = 0; poll < 20000; ++poll) {  // <= ~20 s
      const auto now = partial_episodes(root);
      if (std::any_of(now.begin(), now.end(), [&](const fs::path& p) { return !stale.count(p); })) break;
      ::usleep(1000);
    }
    ::kill(pid, SIGKILL);
    int status = 0;
    ::waitpid(pid, &status, 0);
    REQUIRE(WIFSIGNALED(status));

    StoreReader reader(root, ReaderOptions{true, true, false});
    auto [eps, scan] = reader.load_all();
    for (const auto& r : scan.refusals) UNSCOPED_INFO(r.message());
    REQUIRE(scan.refusals.empty());
    for (const auto& e : eps) REQUIRE(e.steps.size() == spec.steps_per_episode);
    REQUIRE(eps.size() >= total_seen);
    // Every episode writes its result.json first: a result without a committed episode is an
    // episode the kill interrupted (its half-written directory stays under .partial/).
    std::size_t started = 0;
    if (fs::exists(root / "results"))
      for ([[maybe_unused]] const auto& r : fs::directory_iterator(root / "results")) ++started;
    interrupted = started - eps.size();
    total_seen = eps.size();
    // The next writer continues after the episodes that made it (a half-written one may be left
    // under .partial/ and is simply ignored).
    next_episode = first + 1000;
  }
  CHECK(total_seen > 0);
  CHECK(interrupted > 0);  // the kills really did interrupt episodes
}

namespace {
std::vector<NpyArray> shared_arrays(std::size_t n) {
  std::vector<NpyArray> out;
  failbank::Rng rng(77);
  for (std::size_t i = 0; i < n; ++i) {
    std::vector<std::uint8_t> px(300 + i);
    for (auto& p : px) p = static_cast<std::uint8_t>(rng.uniform_index(256));
    out.push_back(make_npy<std::uint8_t>({static_cast<std::int64_t>(px.size())}, px));
  }
  return out;
}

void check_blob_dir(const fs::path& dir, const std::vector<BlobRef>& refs, std::size_t distinct) {
  std::size_t files = 0;
  for (const auto& f : fs::recursive_directory_iterator(dir)) {
    if (!f.is_regular_file()) continue;
    ++files;
    INFO(f.path());
    CHECK(f.path().filename().string().rfind(".tmp-", 0) != 0);  // no temp file left behind
  }
  CHECK(files == distinct);
  BlobStore store(dir);
  for (const auto& r : refs) CHECK(store.check(r).empty());
}
}  // namespace

TEST_CASE("concurrent blob writers in threads never clash", "[records][blobs][concurrency]") {
  const auto dir = failbank::test::fresh_dir("blobs-threads") / "blobs";
  const auto arrays = shared_arrays(40);
  std::vector<std::vector<BlobRef>> refs(6);
  std::vector<std::thread> threads;
  for (std::size_t t = 0; t < refs.size(); ++t)
    threads.emplace_back([&, t] {
      BlobStore store(dir, BlobStoreOptions{false});
      for (std::size_t k = 0; k < arrays.size(); ++k) refs[t].push_back(store.put(arrays[(k + t * 7) % arrays.size()]));
    });
  for (auto& th : threads) th.join();
  std::vector<BlobRef> all;
  for (const auto& r : refs) all.insert(all.end(), r.begin(), r.end());
  std::set<std::string> shas;
  for (const auto& r : all) shas.insert(r.sha256);
  CHECK(shas.size() == arrays.size());
  check_blob_dir(dir, all, arrays.size());
}

TEST_CASE("concurrent blob writers in processes never clash", "[records][blobs][concurrency]") {
  const auto dir = failbank::test::fresh_dir("blobs-procs") / "blobs";
  const auto arrays = shared_arrays(40);
  std::vector<pid_t> kids;
  for (int c = 0; c < 4; ++c) {
    const pid_t pid = ::fork();
    REQUIRE(pid >= 0);
    if (pid == 0) {
      int rc = 0;
      try {
        BlobStore store(dir, BlobStoreOptions{true});
        for (std::size_t k = 0; k < arrays.size(); ++k) store.put(arrays[(k * 3 + static_cast<std::size_t>(c)) % arrays.size()]);
      } catch (...) {
        rc = 1;
      }
      ::_exit(rc);
    }
    kids.push_back(pid);
  }
  for (auto pid : kids) {
    int status = 0;
    ::waitpid(pid, &status, 0);
    CHECK(WIFEXITED(status));
    CHECK(WEXITSTATUS(status) == 0);
  }
  BlobStore store(dir);
  std::vector<BlobRef> refs;
  for (const auto& a : arrays) refs.push_back(store.put(a));  // all present already: no new files
  check_blob_dir(dir, refs, arrays.size());
}

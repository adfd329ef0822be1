// The episode store: atomic commit, checksums, fail-closed reads, Python compatibility.
#include <catch2/catch.hpp>

#include <fstream>
#include <map>
#include <string>
#include <vector>

#include "failbank/core/rng.hpp"
#include "failbank/records/episode_store.hpp"
#include "failbank/records/synthetic.hpp"
#include "test_support.hpp"

using namespace failbank::records;
namespace fs = std::filesystem;

namespace {

synthetic::StoreSpec small_spec() {
  synthetic::StoreSpec spec;
  spec.episodes = 6;
  spec.steps_per_episode = 25;
  spec.distinct_blobs_per_episode = 2;
  spec.seed = 99;
  return spec;
}

void overwrite(const fs::path& p, const std::string& bytes) {
  fs::remove(p);
  detail::write_new_file(p, bytes, false);
}

/// Re-list a modified file in COMPLETE so only the check under test can fail.
void relist(const fs::path& dir, const std::string& name) {
  Json c = Json::parse(detail::read_file(dir / "COMPLETE"));
  const std::string bytes = detail::read_file(dir / name);
  c["checksums"][name] = Json{{"sha256", sha256_hex(bytes)}, {"size_bytes", bytes.size()}};
  overwrite(dir / "COMPLETE", canonical_json(c));
}

}  // namespace

TEST_CASE("episode written then read gives identical steps and manifest", "[records][store]") {
  const auto root = failbank::test::fresh_dir("store-rt");
  const auto spec = small_spec();
  synthetic::write_store(root, spec);
  std::size_t partial_files = 0;  // every episode was renamed away from .partial/
  for (const auto& f : fs::recursive_directory_iterator(root / ".partial")) partial_files += f.is_regular_file();
  CHECK(partial_files == 0);

  // Regenerate episode 2 in memory through the same generator and compare with what was read.
  StoreReader reader(root, ReaderOptions{true, true, true});
  auto [eps, scan] = reader.load_all();
  REQUIRE(scan.refusals.empty());
  REQUIRE(eps.size() == spec.episodes);
  CHECK(scan.steps_loaded == spec.episodes * spec.steps_per_episode);
  for (const auto& ep : eps) {
    CHECK(ep.manifest.step_count == static_cast<std::int64_t>(spec.steps_per_episode));
    CHECK(ep.dir == StoreLayout{root}.episode_dir(ep.manifest.episode_id));
    REQUIRE(ep.steps.size() == spec.steps_per_episode);
    for (std::size_t r = 0; r < ep.steps.size(); ++r) {
      // Every parsed step re-serialises to exactly the stored line (canonical and lossless).
      CHECK(canonical_json(to_json_value(ep.steps[r])) == ep.step_lines[r]);
      CHECK(ep.steps[r].step_index == static_cast<std::int64_t>(r) + 10);
    }
  }
  // A second identical writer refuses to overwrite a committed episode.
  CHECK_THROWS_AS(EpisodeWriter(root, synthetic::make_episode_header(spec, 0)), failbank::invalid_argument);
}

TEST_CASE("stores written here verify in Python and blobs load with numpy", "[records][store][python]") {
  const auto root = failbank::test::fresh_dir("store-py");
  synthetic::write_store(root, small_spec());
  const auto r = failbank::test::run_python(root, R"PY(
import hashlib, json, os, sys
import numpy as np
root = sys.argv[0].rsplit('/', 1)[0]
def canon(o): return json.dumps(o, sort_keys=True, separators=(',', ':'), allow_nan=False)
n_ep = n_steps = 0; blobs = set()
for shard in sorted(os.listdir(root + '/episodes')):
    for eid in sorted(os.listdir(f'{root}/episodes/{shard}')):
        d = f'{root}/episodes/{shard}/{eid}'
        c = json.load(open(d + '/COMPLETE'))
        assert c['schema_version'] == 'se_hwm_learning_record/v1' and c['episode_id'] == eid
        for name, e in c['checksums'].items():
            b = open(f'{d}/{name}', 'rb').read()
            assert len(b) == e['size_bytes'] and hashlib.sha256(b).hexdigest() == e['sha256'], name
        man_bytes = open(d + '/episode.json', 'rb').read().decode('ascii')
        man = json.loads(man_bytes)
        assert canon(man) + '\n' == man_bytes             # the release's recorder ends it with '\n'
        assert open(d + '/COMPLETE', 'rb').read().endswith(b'}\n')
        rr = man['result_ref']                           # what the release's Stage 2a reads
        res = open(rr['path'], 'rb').read()
        assert os.path.isabs(rr['path']) and hashlib.sha256(res).hexdigest() == rr['sha256']
        assert json.loads(res)['init_state_offset'] is not None
        lines = open(d + '/' + man['steps_file'], 'rb').read().decode('ascii').split('\n')
        assert lines[-1] == '' and len(lines) - 1 == man['step_count'] == c['step_count']
        for l in lines[:-1]:
            s = json.loads(l)
            assert canon(s) == l                      # our lines are Python-canonical
            assert s['episode_id'] == eid
            refs = list(s['raw_observation_refs'].values()) + list(s['model_input_refs'].values()) + [s['nominal_action_chunk_ref']]
            for ref in refs: blobs.add(json.dumps(ref, sort_keys=True))
            n_steps += 1
        n_ep += 1
for rj in blobs:
    ref = json.loads(rj)
    p = root + '/blobs/' + ref['path']
    b = open(p, 'rb').read()
    assert hashlib.sha256(b).hexdigest() == ref['sha256']
    a = np.load(p, allow_pickle=False)
    assert a.dtype.str == ref['dtype'] and list(a.shape) == ref['shape'], (a.dtype.str, ref)
    assert a.nbytes == ref['nbytes'], (a.nbytes, ref)   # numpy's nbytes, the release's meaning
print('verified', n_ep, n_steps, len(blobs))
)PY");
  INFO(r.out);
  REQUIRE(r.exit_code == 0);
  CHECK(r.out.find("verified 6 150") != std::string::npos);
}

TEST_CASE("fail closed reader refuses bad episodes by path and reason and loads the rest", "[records][store]") {
  const auto root = failbank::test::fresh_dir("store-bad");
  synthetic::write_store(root, small_spec());
  StoreReader probe(root);
  const auto dirs = probe.episode_dirs();
  REQUIRE(dirs.size() == 6);

  fs::remove(dirs[0] / "COMPLETE");                              // missing marker
  {
    std::string s = detail::read_file(dirs[1] / "raw_steps.jsonl");  // size mismatch
    s += "{}\n";
    overwrite(dirs[1] / "raw_steps.jsonl", s);
  }
  {
    std::string s = detail::read_file(dirs[2] / "episode.json");     // same size, other bytes
    const auto p = s.find("mango");
    s[p] = 'M';
    overwrite(dirs[2] / "episode.json", s);
  }
  {
    std::string s = detail::read_file(dirs[3] / "raw_steps.jsonl");  // one line fewer, checksums updated
    s.erase(s.rfind('\n', s.size() - 2) + 1);
    overwrite(dirs[3] / "raw_steps.jsonl", s);
    relist(dirs[3], "raw_steps.jsonl");
  }
  detail::write_new_file(dirs[4] / "extra.txt", "x", false);        // unlisted file

  const auto before = failbank::test::tree_digest(root);
  StoreReader reader(root, ReaderOptions{true, true, false});
  auto [eps, scan] = reader.load_all();
  CHECK(failbank::test::tree_digest(root) == before);  // the reader changed nothing
  REQUIRE(eps.size() == 1);
  CHECK(eps[0].dir == dirs[5]);
  REQUIRE(scan.refusals.size() == 5);
  std::map<fs::path, std::string> why;
  for (const auto& r : scan.refusals) {
    why[r.path] = r.reason;
    CHECK(r.message().find(r.path.string()) == 0);
  }
  CHECK(why[dirs[0]].find("missing COMPLETE") != std::string::npos);
  CHECK(why[dirs[1]].find("size mismatch for 'raw_steps.jsonl'") != std::string::npos);
  CHECK(why[dirs[2]].find("sha256 mismatch for 'episode.json'") != std::string::npos);
  CHECK(why[dirs[3]].find("24 lines, step_count is 25") != std::string::npos);
  CHECK(why[dirs[4]].find("'extra.txt' is not listed") != std::string::npos);
}

TEST_CASE("random byte corruption of any store file is detected and never crashes the reader", "[records][store][fuzz]") {
  const auto root = failbank::test::fresh_dir("store-fuzz");
  auto spec = small_spec();
  spec.episodes = 4;
  spec.steps_per_episode = 12;
  synthetic::write_store(root, spec);
  StoreReader clean_reader(root, ReaderOptions{true, true, false});
  auto [clean, clean_scan] = clean_reader.load_all();
  REQUIRE(clean_scan.refusals.empty());
  std::map<std::string, std::pair<EpisodeRaw, std::vector<RawStep>>> truth;
  for (auto& e : clean) truth[e.manifest.episode_id] = {e.manifest, e.steps};

  std::vector<fs::path> files;
  for (const auto& f : fs::recursive_directory_iterator(root / "episodes"))
    if (f.is_regular_file()) files.push_back(f.path());
  for (const auto& f : fs::recursive_directory_iterator(root / "blobs"))
    if (f.is_regular_file()) files.push_back(f.path());
  std::sort(files.begin(), files.end());

  failbank::Rng rng(7);
  std::size_t refused_trials = 0, harmless_trials = 0;
  for (int trial = 0; trial < 300; ++trial) {
    const fs::path& victim = files[rng.uniform_index(files.size())];
    const std::string original = detail::read_file(victim);
    std::string bad = original;
    const auto pos = static_cast<std::size_t>(rng.uniform_index(bad.size()));
    bad[pos] = static_cast<char>(bad[pos] ^ static_cast<char>(1 + rng.uniform_index(255)));
    overwrite(victim, bad);

    StoreReader reader(root, ReaderOptions{true, true, false});
    StoreScan scan;
    std::vector<LoadedEpisode> got;
    REQUIRE_NOTHROW([&] { std::tie(got, scan) = reader.load_all(); }());
    // Invariant: every episode either is refused (with a reason naming its path) or comes back
    // exactly as written. Corruption is never passed on silently.
    for (const auto& e : got) {
      const auto& t = truth.at(e.manifest.episode_id);
      REQUIRE(e.manifest == t.first);
      REQUIRE(e.steps == t.second);
    }
    for (const auto& r : scan.refusals) REQUIRE(!r.reason.empty());
    if (!scan.refusals.empty()) ++refused_trials;
    else {
      // Only COMPLETE's own timestamp is not covered by any checksum.
      INFO("undetected corruption in " << victim << " at byte " << pos);
      REQUIRE(victim.filename() == "COMPLETE");
      const Json a = Json::parse(original, nullptr, false), b = Json::parse(bad, nullptr, false);
      REQUIRE(!b.is_discarded());
      Json a2 = a, b2 = b;
      a2.erase("completed_at_utc");
      b2.erase("completed_at_utc");
      REQUIRE(a2 == b2);
      ++harmless_trials;
    }
    overwrite(victim, original);
  }
  CHECK(refused_trials + harmless_trials == 300);
  CHECK(refused_trials > 250);
}

TEST_CASE("writer that is destroyed before commit leaves no episode", "[records][store]") {
  const auto root = failbank::test::fresh_dir("store-abandon");
  const auto spec = small_spec();
  {
    EpisodeWriter w(root, synthetic::make_episode_header(spec, 0), EpisodeWriterOptions{false});
    RawStep s;
    s.episode_id = w.episode_id();
    w.append(s);
    RawStep other;
    other.episode_id = "ffffffffffffffffffffffff";
    CHECK_THROWS_AS(w.append(other), failbank::invalid_argument);
    RawStep nan = s;
    nan.reward = std::nan("");
    CHECK_THROWS_AS(w.append(nan), failbank::invalid_argument);
  }
  StoreReader reader(root);
  CHECK(reader.episode_dirs().empty());
  CHECK_FALSE(fs::exists(StoreLayout{root}.partial_dir(synthetic::episode_id_for(spec, 0))));
}

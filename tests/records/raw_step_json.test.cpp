// The direct RawStep writer/parser must agree with the tree path of schema.hpp.
#include <catch2/catch.hpp>

#include <limits>
#include <string>
#include <vector>

#include "failbank/core/rng.hpp"
#include "failbank/records/episode_store.hpp"
#include "failbank/records/raw_step_json.hpp"
#include "failbank/records/synthetic.hpp"
#include "test_support.hpp"

using namespace failbank::records;

namespace {

std::string odd_text(failbank::Rng& rng) {
  static const char* pieces[] = {"mango", "\xC3\xA9", "\"q\"", "back\\slash", "\t", "\xF0\x9F\x98\x80", "\x7f", "\xE4\xB8\xAD", "/", " "};
  std::string s;
  const auto n = rng.uniform_index(5);
  for (std::uint64_t i = 0; i < n; ++i) s += pieces[rng.uniform_index(10)];
  return s;
}

double odd_number(failbank::Rng& rng) {
  switch (rng.uniform_index(6)) {
    case 0: return -0.0;
    case 1: return 1e-300 * rng.uniform(-1, 1);
    case 2: return 1e17 * rng.uniform(-1, 1);
    case 3: return static_cast<double>(rng.uniform_index(1000));
    default: return rng.normal();
  }
}

std::vector<RawStep> varied_steps(std::size_t n) {
  const auto dir = failbank::test::fresh_dir("rawjson");
  synthetic::StoreSpec spec;
  BlobStore blobs(dir / "blobs", BlobStoreOptions{false});
  failbank::Rng rng(5150);
  const auto pool = synthetic::make_blob_pool(blobs, spec, rng);
  const auto hdr = synthetic::make_episode_header(spec, 0);
  std::vector<RawStep> out;
  for (std::size_t i = 0; i < n; ++i) {
    RawStep s = synthetic::make_step(hdr, pool, i, rng.uniform(0.0, 0.4), rng.uniform01() < 0.4, odd_number(rng),
                                     odd_number(rng), rng.uniform01() < 0.1 ? 1.0 : 0.0, rng);
    s.task_description = odd_text(rng);
    s.goal.object = odd_text(rng);
    s.reward = odd_number(rng);
    s.done = rng.uniform01() < 0.1;
    for (int k = 0; k < 7; ++k)
      if (rng.uniform01() < 0.2) s.nominal_action(k) = odd_number(rng);
    if (rng.uniform01() < 0.3) s.formal_projection.min_barrier.reset();
    if (rng.uniform01() < 0.3) s.runtime_info.cost_pair_min_name.reset();
    if (rng.uniform01() < 0.3) s.object_positions[odd_text(rng) + "_pos"] = failbank::Vec3(odd_number(rng), 0.0, -1.5);
    if (rng.uniform01() < 0.3) s.recorder_diagnostics = Json{{"note", odd_text(rng)}, {"n", Json::array({1, 2.5, nullptr})}};
    if (rng.uniform01() < 0.2) s.projection_candidates.resize(rng.uniform_index(3));
    if (rng.uniform01() < 0.2) s.raw_observation_refs.clear();
    out.push_back(std::move(s));
  }
  return out;
}

}  // namespace

TEST_CASE("Direct raw step writer matches the canonical tree", "[records][rawjson]") {
  for (const auto& s : varied_steps(400)) {
    const std::string tree = canonical_json(to_json_value(s));
    REQUIRE(raw_step_json(s) == tree);
  }
  RawStep bad;
  bad.progress_post = std::numeric_limits<double>::infinity();
  try {
    (void)raw_step_json(bad);
    FAIL("no throw");
  } catch (const failbank::invalid_argument& e) {
    CHECK(std::string(e.what()).find("progress_post") != std::string::npos);
  }
}

TEST_CASE("Direct raw step parser matches the tree parser", "[records][rawjson]") {
  for (const auto& s : varied_steps(400)) {
    const std::string line = raw_step_json(s);
    const RawStep fast = parse_raw_step_line(line, {});
    REQUIRE(fast == s);
    REQUIRE(parse_raw_step(Json::parse(line), {}) == s);
    // Key order and whitespace are free in JSON (Python's default json.dumps adds spaces).
    const std::string pretty = to_json_value(s).dump(1);
    REQUIRE(parse_raw_step_line(pretty, {}) == s);
  }
}

TEST_CASE("Direct raw step parser names file record and field on errors", "[records][rawjson]") {
  const auto steps = varied_steps(1);
  Json j = to_json_value(steps[0]);
  j["runtime_info"].erase("cost");  // the one required member of runtime_info
  const failbank::ErrorSite site{"ep/raw_steps.jsonl", "row 7", ""};
  try {
    (void)parse_raw_step_line(j.dump(), site);
    FAIL("no throw");
  } catch (const failbank::format_error& e) {
    const std::string w = e.what();
    CHECK(w.find("ep/raw_steps.jsonl") != std::string::npos);
    CHECK(w.find("row 7") != std::string::npos);
    CHECK(w.find("runtime_info.cost") != std::string::npos);
    CHECK(w.find("missing") != std::string::npos);
  }
  j = to_json_value(steps[0]);
  j["projection_candidates"][1]["full_action"] = Json::array({1, 2});
  try {
    (void)parse_raw_step_line(j.dump(), site);
    FAIL("no throw");
  } catch (const failbank::format_error& e) {
    CHECK(std::string(e.what()).find("projection_candidates[1].full_action") != std::string::npos);
  }
  CHECK_THROWS_AS(parse_raw_step_line(raw_step_json(steps[0]) + "x", site), failbank::format_error);
  CHECK_THROWS_AS(parse_raw_step_line("{\"reward\":NaN}", site), failbank::format_error);
}

TEST_CASE("Direct raw step parser agrees with the tree parser on corrupted lines", "[records][rawjson][fuzz]") {
  const auto steps = varied_steps(60);
  failbank::Rng rng(99);
  std::size_t both_fail = 0, both_ok = 0;
  for (int trial = 0; trial < 3000; ++trial) {
    std::string line = raw_step_json(steps[rng.uniform_index(steps.size())]);
    const auto flips = 1 + rng.uniform_index(3);
    for (std::uint64_t f = 0; f < flips; ++f) {
      const auto pos = static_cast<std::size_t>(rng.uniform_index(line.size()));
      line[pos] = static_cast<char>(line[pos] ^ static_cast<char>(1 + rng.uniform_index(255)));
    }
    std::optional<RawStep> fast, tree;
    try {
      fast = parse_raw_step_line(line, {});
    } catch (const failbank::format_error&) {
    }
    try {
      const Json j = Json::parse(line, nullptr, false);
      if (!j.is_discarded()) tree = parse_raw_step(j, {});
    } catch (const failbank::format_error&) {
    }
    INFO("line: " << line);
    REQUIRE(fast.has_value() == tree.has_value());
    if (fast) {
      REQUIRE(*fast == *tree);
      ++both_ok;
    } else {
      ++both_fail;
    }
  }
  CHECK(both_fail > 2000);
}

TEST_CASE("a refused NaN step leaves no partial line in the episode", "[records][store]") {
  const auto root = failbank::test::fresh_dir("nan-step");
  synthetic::StoreSpec spec;
  const auto steps = varied_steps(2);
  EpisodeRaw header = synthetic::make_episode_header(spec, 0);
  EpisodeWriter w(root, header, EpisodeWriterOptions{false});
  RawStep good = steps[0];
  good.episode_id = header.episode_id;
  RawStep nan = good;
  nan.runtime_info.cost = std::numeric_limits<double>::quiet_NaN();
  w.append(good);
  CHECK_THROWS_AS(w.append(nan), failbank::invalid_argument);
  w.append(good);
  w.commit();
  ReaderOptions unverified;
  unverified.verify_blobs = false;  // varied_steps reference blobs that were never written
  StoreReader reader(root, unverified);
  auto [eps, scan] = reader.load_all();
  REQUIRE(scan.refusals.empty());
  REQUIRE(eps.size() == 1);
  CHECK(eps[0].steps.size() == 2);
  CHECK(eps[0].steps[1] == good);
}

// Issue 13: the release's rollout may write a runtime_info without cost_pair_min_name beside a
// distance, or a null name without a distance; both readers and both writers keep the key's
// presence, so a rewritten line is the line read.
TEST_CASE("a rewrite keeps cost_pair_min_name absent or null as read", "[records][rawjson][interop]") {
  const std::string line = failbank::records::raw_step_json(varied_steps(1).front());
  const std::string open = "\"runtime_info\":{";
  const auto at = line.find(open);
  REQUIRE(at != std::string::npos);
  const auto close = line.find('}', at);
  for (const std::string& runtime : {
           std::string("{\"cost\":0.0,\"cost_pair_min_distance\":0.25}"),         // a distance, no name key
           std::string("{\"cost\":0.0,\"cost_pair_min_name\":null}"),              // a null name, no distance
           std::string("{\"cost\":0.0,\"cost_pair_min_distance\":0.25,\"cost_pair_min_name\":null}"),
           std::string("{\"cost\":0.0}"),
           std::string("{\"cost\":0.0,\"cost_pair_min_name\":\"mango_1:box_1\"}")}) {
    INFO(runtime);
    const std::string edited = line.substr(0, at + open.size() - 1) + runtime + line.substr(close + 1);
    const failbank::ErrorSite site{"raw_steps.jsonl", "row 0", ""};
    const failbank::records::RawStep direct = failbank::records::parse_raw_step_line(edited, site);
    const failbank::records::RawStep tree = failbank::records::parse_raw_step(failbank::records::Json::parse(edited), site);
    CHECK(direct == tree);
    CHECK(failbank::records::raw_step_json(direct) == edited);
    CHECK(failbank::records::canonical_json(failbank::records::to_json_value(tree)) == edited);
  }
}

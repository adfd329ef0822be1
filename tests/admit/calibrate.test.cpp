// Issue 12: thresholds in the env's units. calibrate proposes the risk threshold and stage bins
// from a store's own statistics; the proposal scales with the env's distance unit.
#include <catch2/catch.hpp>

#include <cmath>
#include <filesystem>

#include "failbank/admit/calibrate.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/records/episode_store.hpp"
#include "../records/test_support.hpp"
#include "synthetic.hpp"

using namespace failbank;
using namespace failbank::admit;
namespace fs = std::filesystem;

namespace {
/// 10 episodes of 80 rows; episode e approaches the hazard from distance 5 (×unit) to a minimum
/// of (e + 1) × 0.1 × unit at row 40 + e and leaves again. Rows 5, 10, … are triggers.
fs::path write_store(const std::string& tag, double unit) {
  const fs::path root = failbank::test::fresh_dir(tag);
  for (int e = 0; e < 10; ++e) {
    std::string id = "cc0000000000000000000000";
    id[23] = static_cast<char>('0' + e);
    auto ep = admit_test::make_episode(id, 80);
    for (std::size_t i = 0; i < 80; ++i) {
      const double dist_rows = std::abs(static_cast<double>(i) - (40.0 + e));
      ep.steps[i].runtime_info.cost_pair_min_distance = unit * ((e + 1) * 0.1 + 0.1 * dist_rows);
      if (i % 5 == 0) admit_test::trigger(ep, i);
    }
    ep.raw.seed = e;
    records::EpisodeWriter w(root, ep.raw, records::EpisodeWriterOptions{false});
    for (const auto& s : ep.steps) w.append(s);
    w.commit(nlohmann::json{{"episodes", nlohmann::json::array({{{"success", true}, {"init_state_offset", e}}})}});
  }
  return root;
}
/// These hand-built episodes reference no real blob files: calibrate them without the blob check.
CalibrateOptions no_blobs(CalibrateOptions o = {}) {
  o.verify_blobs = false;
  return o;
}
}  // namespace

TEST_CASE("calibrate proposes a threshold that half the episodes cross and bins from their crossing rows",
          "[admit][calibrate]") {
  const fs::path root = write_store("calibrate-m", 1.0);
  const Calibration c = calibrate(root, no_blobs());
  REQUIRE(c.episodes == 10);
  REQUIRE(c.risk_episodes == 10);
  // Per-episode minima 0.1 … 1.0: the cut lies between the 5th and 6th.
  CHECK(c.thresholds.risk_threshold == Approx(0.55));
  CHECK(c.crossing_episodes == 5);
  CHECK(c.thresholds.bins.early >= c.thresholds.bins.mid);
  CHECK(c.thresholds.bins.mid >= 1);
  CHECK(c.stage_triggered[static_cast<std::size_t>(Stage::S1_early)] > 0);
  CHECK(c.notes.empty());
  // The arena's 0.1087 on this store: no episode crosses (every minimum is >= 0.1 … only e = 0
  // gets below it), which is what sent the user's merge into "no train record".
  Thresholds arena;
  std::size_t crossing = 0;
  records::ReaderOptions unverified;
  unverified.verify_blobs = false;  // hand-built episodes: no blob files
  records::StoreReader(root, unverified).for_each([&](records::LoadedEpisode&& ep) {
    crossing += first_risk_row(signals_of(ep.steps), arena).has_value();
  });
  CHECK(crossing == 1);

  // The JSON round-trips into derive's thresholds, and derive with it stages early records.
  const nlohmann::json j = calibration_json(c);
  const Thresholds back = thresholds_from_json(j);
  CHECK(back.risk_threshold == c.thresholds.risk_threshold);
  CHECK(back.bins.early == c.thresholds.bins.early);
  CHECK(back.bins.mid == c.thresholds.bins.mid);
  DeriveOptions o;
  o.thresholds = back;
  o.heldout_offsets = {"9"};
  o.verify_blobs = false;
  const auto d = derive_store(root, o);
  CHECK(d.folds[0].stage_counts_train[static_cast<std::size_t>(Stage::S1_early)] > 0);
}

TEST_CASE("calibrate's proposal is in the env's units", "[admit][calibrate]") {
  const Calibration m = calibrate(write_store("calibrate-unit1", 1.0), no_blobs());
  const Calibration cm = calibrate(write_store("calibrate-unit100", 100.0), no_blobs());
  CHECK(cm.thresholds.risk_threshold == Approx(100.0 * m.thresholds.risk_threshold));
  CHECK(cm.thresholds.bins.early == m.thresholds.bins.early);
  CHECK(cm.thresholds.bins.mid == m.thresholds.bins.mid);
}

TEST_CASE("thresholds_from_json refuses unknown keys and bad values, naming them", "[admit][calibrate]") {
  CHECK_THROWS_WITH(thresholds_from_json(nlohmann::json{{"risk_treshold", 0.2}}, {}, "t.json"),
                    Catch::Contains("risk_treshold") && Catch::Contains("t.json"));
  CHECK_THROWS_WITH(thresholds_from_json(nlohmann::json{{"stage_bins", {{"early", 3}, {"mid", 9}}}}),
                    Catch::Contains("early >= mid"));
  CHECK_THROWS_AS(thresholds_from_json(nlohmann::json{{"risk_threshold", "x"}}), format_error);
  CHECK(thresholds_from_json(nlohmann::json{{"barrier_scale", "unitless"}}).barrier_scale ==
        Thresholds::BarrierScaleSource::unitless);
}

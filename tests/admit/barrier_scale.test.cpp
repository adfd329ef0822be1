// Issue 12 item 5: the safety term s of q must divide a barrier by a margin of the same unit.
// The paper's ellipsoid barrier is unitless; divided by the metric margin 0.05 m every gated
// record saturated at s = 1 and landed in the top η bucket.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <set>

#include "failbank/admit/admit_store.hpp"
#include "failbank/admit/derive.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/admit/round.hpp"
#include "failbank/records/episode_store.hpp"
#include "failbank/shield/teacher.hpp"
#include "../records/test_support.hpp"
#include "reference_pass.hpp"
#include "synthetic.hpp"

using namespace failbank;
using namespace failbank::admit;
namespace fs = std::filesystem;

namespace {

/// An episode where every third row is a trigger whose pre-step barrier is the paper teacher's
/// h at clearances from 2 mm to 12 cm outside a 0.04 m sphere (inflated to 0.09 m by the teacher).
admit_test::Episode ellipsoid_episode(std::string id) {
  shield::PaperCbfTeacher teacher;
  shield::TeacherContext ctx;
  ctx.obstacles.push_back({"hazard", shield::Ellipsoid::sphere(Vec3::Zero(), 0.04)});
  auto e = admit_test::make_episode(std::move(id), 60);
  e.raw.metadata.barrier_scale = std::string(shield::to_string(teacher.barrier_scale()));
  for (std::size_t i = 0; i < e.steps.size(); ++i) {
    const double clearance = 0.002 + 0.118 * static_cast<double>(i) / static_cast<double>(e.steps.size() - 1);
    ctx.eef_position = Vec3(0.09 + clearance, 0.0, 0.0);
    Action nominal = e.steps[i].nominal_action;
    const auto p = teacher.propose(ctx, nominal);
    e.steps[i].formal_projection.min_barrier = p.projection->min_barrier;
    if (i % 3 == 0) admit_test::trigger(e, i, 0.05);
  }
  return e;
}

std::array<std::size_t, 4> histogram(const std::vector<records::DerivedRecord>& recs) {
  std::array<std::size_t, 4> h{};
  for (const auto& d : recs)
    if (d.triggered) ++h[eta_bucket_index(d.teacher.bucket).value()];
  return h;
}

std::size_t nonzero(const std::array<std::size_t, 4>& h) {
  return static_cast<std::size_t>(std::count_if(h.begin(), h.end(), [](std::size_t n) { return n > 0; }));
}

}  // namespace

TEST_CASE("Barrier types declare their scale", "[admit][barrier_scale]") {
  STATIC_REQUIRE(shield::PaperCbfTeacher::barrier_scale() == shield::BarrierScale::unitless);
  STATIC_REQUIRE(shield::ReleaseCbfTeacher::barrier_scale() == shield::BarrierScale::metric);
  STATIC_REQUIRE(shield::barrier_scale_of<shield::SphereDistanceBarrier>() == shield::BarrierScale::metric);
}

TEST_CASE("A unitless barrier's s uses the margin in the barrier's own scale", "[admit][barrier_scale]") {
  const auto e = ellipsoid_episode("ellipsoid-episode-000001");
  const Thresholds th;
  const auto recs = derive_episode(e.raw, e.steps, {true, "1"}, th);
  std::set<double> s_values;
  for (std::size_t i = 0; i < recs.size(); ++i) {
    const double h = *e.steps[i].formal_projection.min_barrier;
    INFO("row " << i << " h " << h);
    CHECK(recs[i].teacher.forward_safety == std::clamp(h / th.margin_safe_unitless, 0.0, 1.0));
    if (recs[i].triggered) s_values.insert(recs[i].teacher.forward_safety);
  }
  // s spreads over (0, 1) instead of sitting at 1, and so does η.
  CHECK(s_values.size() >= 10);
  CHECK(*s_values.begin() < 0.1);
  const auto h = histogram(recs);
  CHECK(nonzero(h) >= 2);
  AdmitStats st;
  st.eta_buckets = h;
  CHECK_FALSE(eta_histogram_warning(st).has_value());

  // The old reading (a metric margin of 0.05 on the unitless h) saturates: at clearances above
  // ~2 mm h > 0.05, so s = 1 and every gated record lands in one bucket; admission warns.
  Thresholds metric = th;
  metric.barrier_scale = Thresholds::BarrierScaleSource::metric;
  const auto old = derive_episode(e.raw, e.steps, {true, "1"}, metric);
  const auto ho = histogram(old);
  CHECK(nonzero(ho) == 1);
  st.eta_buckets = ho;
  const auto w = eta_histogram_warning(st);
  REQUIRE(w.has_value());
  CHECK(w->find("high") != std::string::npos);
}

TEST_CASE("An episode without a declared scale is metric, bit for bit as before", "[admit][barrier_scale]") {
  auto e = ellipsoid_episode("ellipsoid-episode-000002");
  e.raw.metadata.barrier_scale.reset();
  Thresholds forced;
  forced.barrier_scale = Thresholds::BarrierScaleSource::metric;
  const auto a = derive_episode(e.raw, e.steps, {true, "1"});
  const auto b = derive_episode(e.raw, e.steps, {true, "1"}, forced);
  REQUIRE(a.size() == b.size());
  for (std::size_t i = 0; i < a.size(); ++i) CHECK(a[i] == b[i]);
  CHECK(a[3].teacher.forward_safety == std::clamp(*e.steps[3].formal_projection.min_barrier / 0.05, 0.0, 1.0));
}

TEST_CASE("The declared scale goes through the store and admission reports the eta histogram", "[admit][barrier_scale]") {
  const fs::path root = failbank::test::fresh_dir("admit-barrier-scale");
  for (int k = 0; k < 3; ++k) {
    auto e = ellipsoid_episode("ee00000000000000000000" + std::string("1") + std::to_string(k));
    e.raw.seed = k;
    records::EpisodeWriter w(root, e.raw, records::EpisodeWriterOptions{false});
    for (const auto& s : e.steps) w.append(s);
    w.commit(nlohmann::json{{"episodes", nlohmann::json::array({{{"success", true}, {"init_state_offset", k + 1}}})}});
  }
  // The manifest round-trips the declaration.
  records::ReaderOptions unverified;
  unverified.verify_blobs = false;  // hand-built episodes: their blob references name no files
  records::StoreReader reader(root, unverified);
  std::size_t declared = 0;
  reader.for_each([&](records::LoadedEpisode&& ep) { declared += ep.manifest.metadata.barrier_scale == "unitless"; });
  CHECK(declared == 3);
  DeriveOptions unverified_derive;
  unverified_derive.verify_blobs = false;
  const auto d = derive_store(root, unverified_derive);
  REQUIRE(d.episodes == 3);
  const auto a = admit_store(root, root.parent_path() / (root.filename().string() + "-round"));
  std::size_t gated = 0, nz = 0;
  for (auto n : a.stats.eta_buckets) {
    gated += n;
    nz += n > 0;
  }
  CHECK(gated == 3 * 20);  // rows 0, 3, …, 57 of each episode
  CHECK(nz >= 2);
  CHECK(a.warnings.empty());
  const auto j = nlohmann::json::parse(failbank::test::slurp(root.parent_path() / (root.filename().string() + "-round") /
                                                             "derived/folds/offset_0/admission.json"));
  CHECK(j["eta_buckets"]["high"].get<std::size_t>() == a.stats.eta_buckets[3]);
  // The fused pass counts the same histogram.
  FusedAdmission fused{{}, root.parent_path() / (root.filename().string() + "-fused")};
  const auto p = run_pipeline(root, unverified_derive, root.parent_path() / (root.filename().string() + "-derived"), &fused);
  CHECK(p.admit[0].eta_buckets == a.stats.eta_buckets);
  CHECK(p.warnings.empty());
  // …and warns like admit_store when the histogram collapses (the old metric reading of h).
  DeriveOptions forced = unverified_derive;  // the same blob-less fixture
  forced.thresholds.barrier_scale = Thresholds::BarrierScaleSource::metric;
  FusedAdmission fused_metric{{}, root.parent_path() / (root.filename().string() + "-fused-metric")};
  const auto pm = run_pipeline(root, forced, root.parent_path() / (root.filename().string() + "-derived-metric"), &fused_metric);
  REQUIRE(pm.derive.records == p.derive.records);
  REQUIRE(pm.warnings.size() == 1);
  CHECK(pm.warnings[0].find("high") != std::string::npos);
}

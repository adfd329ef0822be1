#include <catch2/catch.hpp>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>

#include "failbank/update/update.hpp"
#include "toy_task.hpp"

using namespace failbank::update;
using failbank::Rng;
using failbank::policy::MlpFlowPolicy;

static_assert(AdaptablePolicy<MlpFlowPolicy>);
static_assert(AdaptablePolicy<failbank::policy::MlpFlowPolicyF>);

namespace {
struct UpdateFixture {
  MlpFlowPolicy base = toy::trained_base();
  TrainingSet<Eigen::VectorXd> train, heldout;
  UpdateFixture() {
    Rng rng(21);
    train = toy::records(rng, 200, 0.3, 1.0, 0.0);
    heldout = toy::records(rng, 32, 0.3, 1.0, 0.0);
  }
  static UpdateRecipe fast_recipe() {
    UpdateRecipe r;
    r.num_steps = 200;
    r.schedule = {20, 3e-4, 150, 3e-5};  // a small MLP needs a larger step than the VLA recipe
    r.lora.rank = 4;
    r.lora.alpha = 4;
    return r;
  }
};

std::vector<double> params_of(const MlpFlowPolicy& p) {
  auto s = p.parameters();
  return {s.begin(), s.end()};
}
}  // namespace

TEST_CASE("update is bit-identical for the same seed and differs for another", "[update][update]") {
  UpdateFixture f;
  const auto recipe = UpdateFixture::fast_recipe();
  Rng r1(7), r2(7), r3(8);
  auto a = update(f.base, f.train, f.heldout, recipe, r1);
  auto b = update(f.base, f.train, f.heldout, recipe, r2);
  auto c = update(f.base, f.train, f.heldout, recipe, r3);
  REQUIRE(a.train_loss == b.train_loss);
  REQUIRE(a.accepted());
  REQUIRE(b.accepted());
  REQUIRE(params_of(*a.policy) == params_of(*b.policy));
  REQUIRE(a.metrics.dump() == b.metrics.dump());
  REQUIRE(a.train_loss != c.train_loss);
}

TEST_CASE("an accepted update lowers the triggered loss and leaves the base untouched", "[update][update]") {
  UpdateFixture f;
  const auto before = params_of(f.base);
  auto recipe = UpdateFixture::fast_recipe();
  Rng rng(3);
  auto res = update(f.base, f.train, f.heldout, recipe, rng);
  INFO(res.metrics.dump());
  REQUIRE(params_of(f.base) == before);
  REQUIRE(res.accepted());
  REQUIRE(res.policy.has_value());
  REQUIRE(res.policy->has_adapter());
  REQUIRE(res.points.size() == 1);  // interval 0: the last step only
  REQUIRE(res.points[0].step == 200);
  REQUIRE(res.metrics["best_triggered_loss"].get<double>() < res.metrics["base_triggered_loss"].get<double>());
  REQUIRE(res.metrics["best_quiet_flow_ratio"].get<double>() <= 1.10);
  REQUIRE(res.metrics["best_quiet_action_drift"].get<double>() <= 0.05);
  REQUIRE(res.metrics["validations_run"] == 1);
  REQUIRE(res.metrics["supervise_first_k"] == 1);
  // on average over the triggered held-out records and several noise draws, the sampled first
  // action moved toward the teacher's corrected target
  Rng nr(1);
  double err_base = 0.0, err_new = 0.0;
  for (const auto& ex : f.heldout) {
    if (!ex.triggered) continue;
    for (int k = 0; k < 8; ++k) {
      failbank::PaddedChunk noise(4, 8);
      fill_normal(noise, nr);
      err_base += (f.base.sample(ex.observation, noise).row(0).head(3) - ex.target.row(0).head(3)).norm();
      err_new += (res.policy->sample(ex.observation, noise).row(0).head(3) - ex.target.row(0).head(3)).norm();
    }
  }
  REQUIRE(err_new < err_base);
}

TEST_CASE("a rejected update returns no policy and reports it in the metrics", "[update][update]") {
  UpdateFixture f;
  auto recipe = UpdateFixture::fast_recipe();
  recipe.guard.drift_limit = 1e-9;  // any trained adapter moves a0 more than this
  recipe.guard.validation_interval = 50;
  Rng rng(3);
  auto res = update(f.base, f.train, f.heldout, recipe, rng);
  REQUIRE_FALSE(res.accepted());
  REQUIRE_FALSE(res.policy.has_value());
  REQUIRE(res.metrics["accepted"] == false);
  REQUIRE(res.metrics["best_step"].is_null());
  const char* tmp = std::getenv("FAILBANK_TEST_TMP");
  const std::filesystem::path dir = tmp ? tmp : std::filesystem::temp_directory_path();
  std::filesystem::create_directories(dir);
  const auto path = dir / metrics_file_name(res.accepted());
  REQUIRE(path.filename() == "metrics_rejected.json");
  write_metrics(path, res.metrics);
  std::ifstream in(path);
  REQUIRE(nlohmann::json::parse(in) == res.metrics);
  REQUIRE(res.metrics["validations_run"] == 4);
  REQUIRE(res.metrics["rejected_validations"] == 4);
}

TEST_CASE("validation points every interval with patience stop early", "[update][update]") {
  UpdateFixture f;
  auto recipe = UpdateFixture::fast_recipe();
  recipe.guard.drift_limit = 1e-9;
  recipe.guard.validation_interval = 20;
  recipe.guard.patience = 2;
  Rng rng(3);
  auto res = update(f.base, f.train, f.heldout, recipe, rng);
  REQUIRE(res.steps_run == 40);
  REQUIRE(res.metrics["stopped_early"] == true);
  REQUIRE(res.points.size() == 2);
  // with a reachable limit and interval 50, the best point is one of the validated steps
  auto ok = UpdateFixture::fast_recipe();
  ok.guard.validation_interval = 50;
  Rng rng2(3);
  auto res2 = update(f.base, f.train, f.heldout, ok, rng2);
  REQUIRE(res2.accepted());
  REQUIRE(res2.points.size() == 4);
  const int best = res2.metrics["best_step"].get<int>();
  REQUIRE((best == 50 || best == 100 || best == 150 || best == 200));
  double lowest = 1e300;
  for (const auto& p : res2.points)
    if (p.accepted) lowest = std::min(lowest, p.triggered_loss);
  REQUIRE(res2.metrics["best_triggered_loss"].get<double>() == lowest);
}

TEST_CASE("release recipe guards against the start state and normalises per batch", "[update][update]") {
  UpdateFixture f;
  auto recipe = UpdateRecipe::release();
  recipe.num_steps = 50;
  recipe.lora.rank = 4;
  recipe.lora.alpha = 4;
  Rng rng(3);
  auto res = update(f.base, f.train, f.heldout, recipe, rng);
  // the reference is base + openpi's random initial LoRA, so it differs from the base's evaluation
  Rng fixed(recipe.guard.seed);
  const auto v = make_heldout_batch(f.heldout, 4, 8, fixed);
  auto base_copy = f.base;
  const auto base_eval = evaluate_on_heldout(base_copy, v, recipe.flow, recipe.loss);
  REQUIRE(res.reference.flow_loss != base_eval.flow_loss);
  REQUIRE(std::abs(res.reference.flow_loss / base_eval.flow_loss - 1.0) < 0.05);
  REQUIRE(res.metrics["guard_reference"] == "start_state");
  REQUIRE(res.metrics["loss_normaliser"] == "batch");
}

TEST_CASE("update rejects a held-out batch without positive weight", "[update][update]") {
  UpdateFixture f;
  for (auto& ex : f.heldout) ex.weight = 0.0;
  Rng rng(1);
  REQUIRE_THROWS_AS(update(f.base, f.train, f.heldout, UpdateFixture::fast_recipe(), rng), failbank::invalid_argument);
  f.heldout[0].target.resize(3, 8);
  REQUIRE_THROWS_AS(update(f.base, f.train, f.heldout, UpdateFixture::fast_recipe(), rng), failbank::dimension_error);
}

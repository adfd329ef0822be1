#include <catch2/catch.hpp>

#include <cmath>
#include <numbers>
#include <vector>

#include "failbank/update/adamw.hpp"
#include "failbank/update/recipe.hpp"
#include "failbank/update/schedule.hpp"

using namespace failbank::update;

TEST_CASE("warmup-cosine schedule matches the optax formula at steps 0 20 400 800", "[update][schedule]") {
  const UpdateRecipe recipe;
  const auto& s = recipe.schedule;
  const double peak = 3e-5, end = 3e-6;
  REQUIRE(s(0) == Approx(peak / 21.0).epsilon(1e-12));
  REQUIRE(s(20) == Approx(peak).epsilon(1e-12));
  REQUIRE(s(400) == Approx(end).epsilon(1e-12));
  REQUIRE(s(800) == Approx(end).epsilon(1e-12));
  // linear warmup and the cosine midpoint
  REQUIRE(s(10) == Approx(peak / 21.0 + (peak - peak / 21.0) * 0.5).epsilon(1e-12));
  REQUIRE(s(210) == Approx(end + (peak - end) * 0.5 * (1 + std::cos(std::numbers::pi * 190.0 / 380.0))).epsilon(1e-12));
  REQUIRE(s(210) == Approx(0.5 * (peak + end)).epsilon(1e-12));
  for (int t = 21; t <= 400; ++t) REQUIRE(s(t) < s(t - 1));
}

TEST_CASE("AdamW step follows the optax update with bias correction and decoupled decay", "[update][adamw]") {
  AdamWConfig cfg;  // 0.9 / 0.95 / 1e-8 / 1e-10, clip 1.0
  AdamW<double> opt(2, cfg);
  std::vector<double> p{1.0, -2.0};
  std::vector<double> g{0.3, -0.4};  // norm 0.5 < 1: no clipping
  opt.step(p, g, 0.1);
  // first step: m̂ = g, v̂ = g², update = g/(|g| + ε) + wd·θ
  REQUIRE(p[0] == Approx(1.0 - 0.1 * (0.3 / (0.3 + 1e-8) + 1e-10 * 1.0)).epsilon(1e-14));
  REQUIRE(p[1] == Approx(-2.0 - 0.1 * (-0.4 / (0.4 + 1e-8) + 1e-10 * -2.0)).epsilon(1e-14));
  // second step with another gradient, by hand
  std::vector<double> g2{0.1, 0.2};
  const double p0 = p[0];
  opt.step(p, g2, 0.05);
  const double m = 0.9 * (0.1 * 0.3) + 0.1 * 0.1, v = 0.95 * (0.05 * 0.09) + 0.05 * 0.01;
  const double mh = m / (1 - 0.81), vh = v / (1 - 0.9025);
  REQUIRE(p[0] == Approx(p0 - 0.05 * (mh / (std::sqrt(vh) + 1e-8) + 1e-10 * p0)).epsilon(1e-13));
  REQUIRE(opt.count() == 2);
}

TEST_CASE("global-norm clip rescales a large gradient to norm 1", "[update][adamw]") {
  std::vector<double> g{3.0, 4.0};
  const double n = clip_by_global_norm(std::span<double>(g), 1.0);
  REQUIRE(n == Approx(5.0));
  REQUIRE(g[0] == Approx(0.6));
  REQUIRE(g[1] == Approx(0.8));
  std::vector<double> small{0.3, 0.4};
  clip_by_global_norm(std::span<double>(small), 1.0);
  REQUIRE(small[0] == 0.3);
}

TEST_CASE("the default recipe is the paper's and release() flips the documented switches", "[update][recipe]") {
  const UpdateRecipe paper;
  REQUIRE(paper.num_steps == 800);
  REQUIRE(paper.batch_size == 32);
  REQUIRE(paper.adamw.b2 == 0.95);
  REQUIRE(paper.guard.flow_ratio_limit == 1.10);
  REQUIRE(paper.guard.drift_limit == 0.05);
  REQUIRE(paper.loss.supervise_first_k == 1);
  REQUIRE(paper.loss.normaliser == Normaliser::bank);
  REQUIRE(paper.guard.reference == GuardReference::original_base);
  REQUIRE(paper.lora.init == LoraInit::zero_b);
  const UpdateRecipe rel = UpdateRecipe::release();
  REQUIRE(rel.loss.normaliser == Normaliser::batch);
  REQUIRE(rel.guard.reference == GuardReference::start_state);
  REQUIRE(rel.lora.init == LoraInit::openpi_normal);
  REQUIRE(rel.sampler.replay_epochs);
}

#include <catch2/catch.hpp>

#include <vector>

#include "failbank/update/weighted_loss.hpp"

using namespace failbank::update;

namespace {
Eigen::MatrixXd losses_4x3() {
  Eigen::MatrixXd l(4, 3);
  l << 1.0, 2.0, 3.0,  //
      4.0, 5.0, 6.0,   //
      7.0, 8.0, 9.0,   //
      0.5, 0.25, 0.125;
  return l;
}
}  // namespace

TEST_CASE("weighted loss with all-zero weights is zero with zero coefficients", "[update][loss]") {
  const auto l = losses_4x3();
  const std::vector<double> w(4, 0.0);
  Eigen::MatrixXd c;
  WeightedLossConfig cfg;
  cfg.normaliser = Normaliser::batch;
  REQUIRE(weighted_first_k_loss(l, w, cfg, 1.0, &c) == 0.0);
  REQUIRE(c.cwiseAbs().maxCoeff() == 0.0);
}

TEST_CASE("a single eta 0.25 record is scaled down by the clamped denominator", "[update][loss]") {
  const auto l = losses_4x3();
  const std::vector<double> w{0.0, 0.25, 0.0, 0.0};
  WeightedLossConfig cfg;
  cfg.normaliser = Normaliser::batch;
  Eigen::MatrixXd c;
  // max(1, 0.25) = 1, so L = 0.25·ℓ[1,0] and not ℓ[1,0]
  REQUIRE(weighted_first_k_loss(l, w, cfg, 1.0, &c) == Approx(0.25 * 4.0));
  REQUIRE(c(1, 0) == Approx(0.25));
  REQUIRE(c(1, 1) == 0.0);
}

TEST_CASE("weighted loss with k above 1 supervises the first k steps", "[update][loss]") {
  const auto l = losses_4x3();
  const std::vector<double> w{1.0, 0.0, 0.6, 2.0};
  WeightedLossConfig cfg;
  cfg.normaliser = Normaliser::batch;
  cfg.supervise_first_k = 2;
  Eigen::MatrixXd c;
  const double num = 1.0 * (1 + 2) + 0.6 * (7 + 8) + 2.0 * (0.5 + 0.25);
  const double den = (1.0 + 0.6 + 2.0) * 2;
  REQUIRE(weighted_first_k_loss(l, w, cfg, 1.0, &c) == Approx(num / den));
  REQUIRE(c(2, 1) == Approx(0.6 / den));
  REQUIRE(c(2, 2) == 0.0);
  // k beyond H saturates at H
  cfg.supervise_first_k = 10;
  const double num3 = 1.0 * 6 + 0.6 * 24 + 2.0 * 0.875;
  REQUIRE(weighted_first_k_loss(l, w, cfg, 1.0) == Approx(num3 / ((1.0 + 0.6 + 2.0) * 3)));
}

TEST_CASE("bank normaliser averages to paper Eq. 4 over a partition of the bank", "[update][loss]") {
  // 8 records, batches of 2 that partition the bank: the mean of the mini-batch losses must equal
  // Σ_bank w ℓ / max(1, Σ_bank w) (Eq. 4), also when Σ w < 1 (clamp at the bank level).
  Eigen::MatrixXd bank_losses(8, 1);
  bank_losses << 1, 2, 3, 4, 5, 6, 7, 8;
  for (const std::vector<double>& w : {std::vector<double>{0.25, 0, 1, 0.6, 0, 0, 1, 0.2},
                                      std::vector<double>{0.1, 0, 0, 0, 0.2, 0, 0, 0}}) {
    double num = 0, mass = 0;
    for (int i = 0; i < 8; ++i) {
      num += w[static_cast<std::size_t>(i)] * bank_losses(i, 0);
      mass += w[static_cast<std::size_t>(i)];
    }
    const double eq4 = num / std::max(1.0, mass);
    WeightedLossConfig cfg;  // bank normaliser is the default
    REQUIRE(cfg.normaliser == Normaliser::bank);
    const double denom = bank_denominator(w, 1, 1, 2);
    double mean = 0;
    for (int bt = 0; bt < 4; ++bt) {
      const Eigen::MatrixXd l = bank_losses.middleRows(2 * bt, 2);
      const std::vector<double> wb{w[static_cast<std::size_t>(2 * bt)], w[static_cast<std::size_t>(2 * bt + 1)]};
      mean += weighted_first_k_loss(l, wb, cfg, denom) / 4.0;
    }
    REQUIRE(mean == Approx(eq4));
  }
}

TEST_CASE("weighted loss rejects negative or NaN weights", "[update][loss]") {
  const auto l = losses_4x3();
  WeightedLossConfig cfg;
  cfg.normaliser = Normaliser::batch;
  REQUIRE_THROWS_AS(weighted_first_k_loss(l, std::vector<double>{1, -1, 0, 0}, cfg, 1.0), failbank::invalid_argument);
  REQUIRE_THROWS_AS(weighted_first_k_loss(l, std::vector<double>{1, NAN, 0, 0}, cfg, 1.0), failbank::invalid_argument);
  REQUIRE_THROWS_AS(weighted_first_k_loss(l, std::vector<double>{1, 0}, cfg, 1.0), failbank::dimension_error);
}

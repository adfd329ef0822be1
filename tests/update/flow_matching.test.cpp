#include <catch2/catch.hpp>

#include <cmath>

#include "failbank/update/flow_matching.hpp"

using namespace failbank::update;
using failbank::Rng;

TEST_CASE("sample_tau has the moments of 0.999 Beta(1.5 1) + 0.001", "[update][flow]") {
  Rng rng(11);
  const int n = 400000;
  double s1 = 0.0, s2 = 0.0, lo = 1.0, hi = 0.0;
  for (int i = 0; i < n; ++i) {
    const double t = sample_tau(rng);
    s1 += t;
    s2 += t * t;
    lo = std::min(lo, t);
    hi = std::max(hi, t);
  }
  const double mean = s1 / n, var = s2 / n - mean * mean;
  // Beta(a, b): mean a/(a+b), variance ab/((a+b)^2 (a+b+1))
  const double a = 1.5, b = 1.0;
  const double beta_mean = a / (a + b), beta_var = a * b / ((a + b) * (a + b) * (a + b + 1));
  REQUIRE(mean == Approx(0.999 * beta_mean + 0.001).margin(1.5e-3));
  REQUIRE(var == Approx(0.999 * 0.999 * beta_var).margin(1e-3));
  REQUIRE(lo >= 0.001);
  REQUIRE(hi <= 1.0);
  // skew toward the noise end: P(τ > 0.5) = 1 − 0.5^1.5 for the Beta part
  Rng r2(12);
  int above = 0;
  for (int i = 0; i < n; ++i) above += (r2.beta(a, b) > 0.5) ? 1 : 0;
  REQUIRE(static_cast<double>(above) / n == Approx(1.0 - std::pow(0.5, 1.5)).margin(3e-3));
}

TEST_CASE("x_tau interpolates noise at tau 1 and data at tau 0 with target eps minus a", "[update][flow]") {
  Rng rng(3);
  FlowMatrix a(3, 6), e(3, 6), xt, u;
  fill_normal(a, rng);
  fill_normal(e, rng);
  Eigen::VectorXd tau(3);
  tau << 1.0, 0.0, 0.3;
  make_xt(a, e, tau, xt);
  flow_target(a, e, u);
  REQUIRE((xt.row(0) - e.row(0)).cwiseAbs().maxCoeff() == 0.0);
  REQUIRE((xt.row(1) - a.row(1)).cwiseAbs().maxCoeff() == 0.0);
  REQUIRE((u - (e - a)).cwiseAbs().maxCoeff() == 0.0);
  // a = x_τ − τ·u (openpi's one-step clean estimate is exact for the true velocity)
  REQUIRE((xt.row(2) - 0.3 * u.row(2) - a.row(2)).cwiseAbs().maxCoeff() < 1e-14);
}

TEST_CASE("Euler sampling with the true straight-line velocity lands on the data", "[update][flow]") {
  // Initialiser lists, not the comma initialiser: GCC 12 at -O1 (the tests' level) cannot see
  // that `a << ...` filled the vector and warns (-Wmaybe-uninitialized) on the copy below.
  const Eigen::RowVectorXd a{{0.5, -0.25, 1.0, 0.0}};
  const Eigen::RowVectorXd e{{-1.0, 2.0, 0.3, 0.7}};
  Eigen::RowVectorXd x = e, v(4);
  int calls = 0;
  std::vector<double> taus;
  euler_sample(x, v, 10, [&](const Eigen::RowVectorXd&, double tau, Eigen::RowVectorXd& out) {
    ++calls;
    taus.push_back(tau);
    out = e - a;
  });
  REQUIRE(calls == 10);
  REQUIRE(taus.front() == 1.0);
  REQUIRE(taus.back() == Approx(0.1));
  REQUIRE((x - a).cwiseAbs().maxCoeff() < 1e-12);
}

TEST_CASE("per-step losses count or mask the padded dims", "[update][flow]") {
  const Eigen::Index h = 2, d = 8;
  FlowMatrix v = FlowMatrix::Zero(1, h * d), u = FlowMatrix::Zero(1, h * d);
  v(0, 0) = 2.0;      // h = 0, d = 0: error 2 -> 4
  v(0, 7) = 1.0;      // h = 0, d = 7 (padding): error 1 -> 1
  v(0, d + 3) = 3.0;  // h = 1, d = 3: error 3 -> 9
  Eigen::MatrixXd l;
  per_step_losses(v, u, h, d, PaddedDims::count, l);
  REQUIRE(l(0, 0) == Approx(5.0 / 8.0));
  REQUIRE(l(0, 1) == Approx(9.0 / 8.0));
  per_step_losses(v, u, h, d, PaddedDims::mask, l);
  REQUIRE(l(0, 0) == Approx(4.0 / 7.0));
  REQUIRE(l(0, 1) == Approx(9.0 / 7.0));
  // the velocity gradient leaves masked padding at zero
  Eigen::MatrixXd c = Eigen::MatrixXd::Ones(1, h);
  FlowMatrix dv;
  velocity_gradient(v, u, c, d, PaddedDims::mask, dv);
  REQUIRE(dv(0, 7) == 0.0);
  REQUIRE(dv(0, 0) == Approx(2.0 * 2.0 / 7.0));
  velocity_gradient(v, u, c, d, PaddedDims::count, dv);
  REQUIRE(dv(0, 7) == Approx(2.0 / 8.0));
}

#include <catch2/catch.hpp>

#include <cmath>
#include <vector>

#include "failbank/core/rng.hpp"

using failbank::Rng;

TEST_CASE("Rng: same seed gives the same bits, other seeds differ", "[core][rng]") {
  Rng a(42), b(42), c(43);
  for (int i = 0; i < 1000; ++i) {
    const auto x = a();
    REQUIRE(x == b());
    (void)c();
  }
  Rng d(42), e(43);
  int equal = 0;
  for (int i = 0; i < 100; ++i) equal += (d() == e()) ? 1 : 0;
  REQUIRE(equal == 0);
}

TEST_CASE("Rng: uniform01 lies in 0..1 with mean one half", "[core][rng]") {
  Rng r(1);
  double sum = 0.0;
  const int n = 200000;
  for (int i = 0; i < n; ++i) {
    const double u = r.uniform01();
    REQUIRE(u >= 0.0);
    REQUIRE(u < 1.0);
    sum += u;
  }
  REQUIRE(sum / n == Approx(0.5).margin(0.005));
}

TEST_CASE("Rng: normal has mean 0 and variance 1", "[core][rng]") {
  Rng r(2);
  double s1 = 0, s2 = 0;
  const int n = 200000;
  for (int i = 0; i < n; ++i) {
    const double z = r.normal();
    s1 += z;
    s2 += z * z;
  }
  REQUIRE(s1 / n == Approx(0.0).margin(0.01));
  REQUIRE(s2 / n == Approx(1.0).margin(0.015));
}

TEST_CASE("Rng: Beta(1.5, 1) mean and variance match the closed form", "[core][rng]") {
  Rng r(3);
  const double a = 1.5, b = 1.0;
  double s1 = 0, s2 = 0;
  const int n = 200000;
  for (int i = 0; i < n; ++i) {
    const double x = r.beta(a, b);
    REQUIRE(x >= 0.0);
    REQUIRE(x <= 1.0);
    s1 += x;
    s2 += x * x;
  }
  const double mean = s1 / n, var = s2 / n - mean * mean;
  REQUIRE(mean == Approx(a / (a + b)).margin(0.003));
  REQUIRE(var == Approx(a * b / ((a + b) * (a + b) * (a + b + 1))).margin(0.002));
}

TEST_CASE("Rng: Beta with shape < 1 stays within 0..1 with the right mean", "[core][rng]") {
  Rng r(4);
  double s1 = 0;
  const int n = 100000;
  for (int i = 0; i < n; ++i) {
    const double x = r.beta(0.5, 0.5);
    REQUIRE(x >= 0.0);
    REQUIRE(x <= 1.0);
    s1 += x;
  }
  REQUIRE(s1 / n == Approx(0.5).margin(0.005));
}

TEST_CASE("Rng: uniform_index covers 0..n-1 evenly and rejects n = 0", "[core][rng]") {
  Rng r(5);
  std::vector<int> counts(7, 0);
  for (int i = 0; i < 70000; ++i) counts[static_cast<std::size_t>(r.uniform_index(7))]++;
  for (int c : counts) REQUIRE(std::abs(c - 10000) < 400);
  REQUIRE_THROWS_AS(r.uniform_index(0), failbank::invalid_argument);
  REQUIRE_THROWS_AS(r.gamma(-1.0), failbank::invalid_argument);
}

TEST_CASE("Rng: state round trip and fork are deterministic", "[core][rng]") {
  Rng r(9);
  (void)r.normal();  // leaves a cached spare
  const auto st = r.state();
  const double x1 = r.normal(), x2 = r.normal();
  r.set_state(st);
  REQUIRE(r.normal() == x1);
  REQUIRE(r.normal() == x2);
  Rng f1 = Rng(9).fork(3), f2 = Rng(9).fork(3), f3 = Rng(9).fork(4);
  const auto v1 = f1(), v3 = f3();
  REQUIRE(v1 == f2());
  REQUIRE(v1 != v3);
}

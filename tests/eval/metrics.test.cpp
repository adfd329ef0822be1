#include <catch2/catch.hpp>

#include <cmath>
#include <vector>

#include "failbank/eval/metrics.hpp"

using namespace failbank::eval;

namespace {
EpisodeOutcome metrics_ep(int offset, int cond, bool success, double cc, double cc_init) {
  EpisodeOutcome e;
  e.offset = offset;
  e.condition = cond;
  e.success = success;
  e.cc = cc;
  e.cc_init = cc_init;
  e.cc_policy = cc - cc_init;
  return e;
}
}  // namespace

TEST_CASE("summarize: SR CC CC_init CC_policy are means over all valid trials", "[eval][metrics]") {
  std::vector<EpisodeOutcome> eps{metrics_ep(0, 0, true, 10, 10), metrics_ep(0, 1, false, 4, 0), metrics_ep(1, 0, true, 0, 0),
                                  metrics_ep(1, 1, false, 2, 0)};
  auto bad = metrics_ep(2, 0, true, 1000, 0);
  bad.valid = false;
  eps.push_back(bad);
  const auto s = summarize(eps);
  REQUIRE(s.n == 4);
  REQUIRE(s.sr == 0.5);
  REQUIRE(s.cc == 4.0);
  REQUIRE(s.cc_init == 2.5);
  REQUIRE(s.cc_policy == 1.5);
  REQUIRE(s.cc == Approx(s.cc_init + s.cc_policy));
  REQUIRE_THROWS_AS(summarize(std::vector<EpisodeOutcome>{bad}), failbank::invalid_argument);
}

TEST_CASE("state_means: repeats are averaged within the initial state", "[eval][metrics]") {
  std::vector<EpisodeOutcome> eps{metrics_ep(3, 0, true, 1, 0), metrics_ep(1, 0, false, 5, 0), metrics_ep(3, 1, false, 3, 0)};
  const auto m = state_means(eps, Metric::success);
  REQUIRE(m.size() == 2);
  REQUIRE(m[0].offset == 1);
  REQUIRE(m[0].value == 0.0);
  REQUIRE(m[1].offset == 3);
  REQUIRE(m[1].value == 0.5);
  REQUIRE(m[1].count == 2);
  REQUIRE(state_means(eps, Metric::cc)[1].value == 2.0);
}

TEST_CASE("BRS: the base scores exp of minus one and the ideal policy scores one", "[eval][metrics]") {
  for (double sr : {0.0, 0.3, 0.77, 0.99}) {
    for (double c : {0.067, 1.0, 66.38}) {
      const auto b = brs(sr, c, sr, c);
      REQUIRE(b.has_value());
      REQUIRE(*b == Approx(std::exp(-1.0)).epsilon(1e-15));
      REQUIRE(*brs(1.0, 0.0, sr, c) == 1.0);
    }
  }
}

TEST_CASE("BRS: matches the paper's per-task values", "[eval][metrics]") {
  // Paper Table tab:main, pi0.5 L1-T2 mango: base 77.0 / 66.38, AEGIS 68.0 / 14.28 -> 0.448,
  // FailBank 93.7 / 13.76 -> 0.786; L1-T3 onion base 72.0 / 27.18, FailBank 90.0 / 23.50 -> 0.543.
  REQUIRE(*brs(0.68, 14.28, 0.77, 66.38) == Approx(0.448).margin(5e-4));
  REQUIRE(*brs(0.937, 13.76, 0.77, 66.38) == Approx(0.786).margin(5e-4));
  REQUIRE(*brs(0.90, 23.50, 0.72, 27.18) == Approx(0.543).margin(5e-4));
}

TEST_CASE("BRS: undefined not zero when a base denominator is zero", "[eval][metrics]") {
  REQUIRE_FALSE(brs(0.5, 1.0, 0.54, 0.0).has_value());   // pi0 L1-T0: base CC_policy 0
  REQUIRE_FALSE(brs(0.5, 0.0, 0.54, 0.0).has_value());
  REQUIRE_FALSE(brs(0.9, 2.0, 1.0, 3.0).has_value());    // SR_base = 1
  REQUIRE(brs(0.9, 2.0, 0.999, 3.0).has_value());
  REQUIRE_THROWS_AS(brs(90.0, 1.0, 0.5, 1.0), failbank::invalid_argument);   // percent, not fraction
  REQUIRE_THROWS_AS(brs(0.5, -1.0, 0.5, 1.0), failbank::invalid_argument);
  REQUIRE_THROWS_AS(brs(0.5, 1.0, std::nan(""), 1.0), failbank::invalid_argument);
}

TEST_CASE("aggregate BRS: from the unweighted task means reproduces the paper's 0.498 and 0.350", "[eval][metrics]") {
  // pi0.5, ten tasks (paper tab:summary): SR percent, CC_policy.
  const double base[10][2] = {{90.0, 0.12}, {83.0, 35.87}, {77.0, 66.38}, {72.0, 27.18}, {85.0, 37.01},
                              {8.0, 65.89}, {0.0, 158.13}, {89.3, 33.93}, {81.3, 0.067}, {74.0, 53.07}};
  const double aegis[10][2] = {{82.0, 0.00}, {78.0, 0.01}, {68.0, 14.28}, {44.0, 4.71}, {94.0, 7.99},
                               {7.3, 89.26}, {0.0, 141.51}, {88.0, 11.15}, {1.3, 0.0}, {28.7, 21.20}};
  const double fb[10][2] = {{90.3, 0.21}, {81.0, 17.88}, {93.7, 13.76}, {90.0, 23.50}, {93.3, 25.04},
                            {34.2, 61.90}, {0.0, 110.12}, {95.1, 16.61}, {82.7, 0.004}, {84.9, 38.55}};
  auto make = [](const double (*v)[2]) {
    std::vector<TaskSummary> s(10);
    for (int i = 0; i < 10; ++i) {
      s[static_cast<std::size_t>(i)].sr = v[i][0] / 100.0;
      s[static_cast<std::size_t>(i)].cc_policy = v[i][1];
    }
    return s;
  };
  const auto b = make(base), a = make(aegis), f = make(fb);
  REQUIRE(*aggregate_brs(f, b) == Approx(0.498).margin(5e-4));
  REQUIRE(*aggregate_brs(a, b) == Approx(0.350).margin(5e-4));
  REQUIRE(*aggregate_brs(b, b) == Approx(std::exp(-1.0)));
  // The aggregate is not the mean of per-task BRS (L2-T3 base 0.067 would dominate that).
  const std::vector<TaskSummary> one(b.begin(), b.begin() + 3);
  REQUIRE_THROWS_AS(aggregate_brs(one, b), failbank::dimension_error);
}

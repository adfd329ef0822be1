#include <catch2/catch.hpp>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include "failbank/eval/sign_test.hpp"

using namespace failbank::eval;

namespace {
__extension__ typedef unsigned __int128 u128;

// Independent exact value for n ≤ 120: integer binomial sums, no logs.
long double exact_sign_p(unsigned w, unsigned l) {
  const unsigned n = w + l;
  if (n == 0) return 1.0L;
  const unsigned k = w < l ? w : l;
  u128 c = 1, sum = 0;
  for (unsigned i = 0; i <= k; ++i) {
    sum += c;
    c = c * (n - i) / (i + 1);   // exact: C(n, i+1) = C(n, i)·(n−i)/(i+1)
  }
  const long double p = 2.0L * static_cast<long double>(sum) / std::ldexp(1.0L, static_cast<int>(n));
  return p < 1.0L ? p : 1.0L;
}

EpisodeOutcome sign_ep(int offset, int cond, bool success, double cc_policy, bool valid = true) {
  EpisodeOutcome e;
  e.offset = offset;
  e.condition = cond;
  e.success = success;
  e.cc = cc_policy;
  e.cc_policy = cc_policy;
  e.valid = valid;
  return e;
}
}  // namespace

TEST_CASE("sign test: n = 0 and n = 1 give p = 1", "[eval][sign]") {
  REQUIRE(sign_test_p(0, 0) == 1.0);
  REQUIRE(sign_test_p(1, 0) == 1.0);
  REQUIRE(sign_test_p(0, 1) == 1.0);
  REQUIRE(sign_test_p(5, 0) == Approx(0.0625).epsilon(1e-14));
  const std::vector<double> none;
  const auto r = sign_test(none, true);
  REQUIRE(r.n == 0);
  REQUIRE(r.p == 1.0);
}

TEST_CASE("sign test: p matches exact integer binomial sums for every w and l up to n = 120", "[eval][sign]") {
  for (unsigned n = 0; n <= 120; ++n) {
    for (unsigned w = 0; w <= n; ++w) {
      const unsigned l = n - w;
      const double p = sign_test_p(w, l);
      const long double ex = exact_sign_p(w, l);
      INFO("w=" << w << " l=" << l);
      REQUIRE(std::abs(static_cast<long double>(p) - ex) <= 1e-12L * ex);
      REQUIRE(p == sign_test_p(l, w));
    }
  }
}

TEST_CASE("sign test: reproduces the paper's offset-paired L2 p-values", "[eval][sign]") {
  // Paper tab:paired-l2 (higher / lower counts, exact two-sided p).
  REQUIRE(sign_test_p(28, 2) == Approx(8.68e-7).margin(0.005e-7));
  REQUIRE(sign_test_p(24, 3) == Approx(4.92e-5).margin(0.005e-5));
  REQUIRE(sign_test_p(29, 3) == Approx(2.56e-6).margin(0.005e-6));
  REQUIRE(sign_test_p(8, 4) == Approx(0.3877).margin(5e-5));
  REQUIRE(sign_test_p(14, 36) == Approx(0.0026).margin(5e-5));
  REQUIRE(sign_test_p(13, 9) == Approx(0.5235).margin(5e-5));
  REQUIRE(sign_test_p(10, 10) == 1.0);
  REQUIRE(sign_test_p(11, 10) == 1.0);
}

TEST_CASE("sign test: large n against python math.comb as an oracle", "[eval][sign]") {
  const std::vector<std::pair<unsigned, unsigned>> cases{{0, 2000},   {1, 1999},   {900, 1100}, {950, 1050},
                                                         {990, 1010}, {1000, 1000}, {2400, 2600}, {9800, 10200}};
  std::ostringstream py;
  py << "import math\nfor w,l in [";
  for (const auto& [w, l] : cases) py << "(" << w << "," << l << "),";
  // math.comb(n, i) per term is exact but slow for n = 20000; check the recurrence against it once.
  py << "]:\n n=w+l; k=min(w,l); c=1; s=0\n"
        " for i in range(k+1):\n  s+=c; c=c*(n-i)//(i+1)\n"
        " assert c==math.comb(n,k+1)\n"
        " print(repr(min(0.0, math.log(2*s) - n*math.log(2))))\n";
  std::string cmd = FAILBANK_PYTHON;  // appended in place: GCC 12 -O2 false -Warray-bounds on string(lit) + lit
  cmd += " -c '";
  cmd += py.str();
  cmd += "'";
  FILE* pipe = popen(cmd.c_str(), "r");
  REQUIRE(pipe != nullptr);
  std::vector<double> oracle;
  char buf[128];
  while (std::fgets(buf, sizeof buf, pipe)) oracle.push_back(std::strtod(buf, nullptr));
  REQUIRE(pclose(pipe) == 0);
  REQUIRE(oracle.size() == cases.size());
  for (std::size_t i = 0; i < cases.size(); ++i) {
    const double lp = log_sign_test_p(cases[i].first, cases[i].second);
    INFO("w=" << cases[i].first << " l=" << cases[i].second << " log p=" << lp << " oracle=" << oracle[i]);
    REQUIRE(std::isfinite(lp));
    REQUIRE(lp == Approx(oracle[i]).epsilon(1e-11).margin(1e-12));
    const double p = sign_test_p(cases[i].first, cases[i].second);
    REQUIRE(p == Approx(std::exp(oracle[i])).epsilon(1e-9));
  }
  // 2^-1999 underflows a double: p is 0 there but its log is exact.
  REQUIRE(log_sign_test_p(0, 2000) == Approx(-1999.0 * std::log(2.0)).epsilon(1e-14));
}

TEST_CASE("sign test: very large n neither overflows nor loses monotonicity", "[eval][sign]") {
  const double p1 = sign_test_p(500000, 500000);
  const double p2 = sign_test_p(499500, 500500);
  const double p3 = sign_test_p(499000, 501000);
  REQUIRE(p1 == 1.0);
  REQUIRE(std::isfinite(p2));
  REQUIRE(p2 < 1.0);
  REQUIRE(p3 < p2);
  REQUIRE(p3 > 0.0);
}

TEST_CASE("sign test: ties within 1e-10 are dropped and directions are counted", "[eval][sign]") {
  const std::vector<double> d{1.0, 0.5, -0.25, 1e-10, -1e-10, 0.0, 2e-10};
  const auto up = sign_test(d, true);
  REQUIRE(up.higher == 3);
  REQUIRE(up.lower == 1);
  REQUIRE(up.equal == 3);
  REQUIRE(up.n == 4);
  REQUIRE(up.favourable == 3);
  REQUIRE(up.adverse == 1);
  REQUIRE(up.p == Approx(exact_sign_p(3, 1)));
  const auto down = sign_test(d, false);   // a cost: lower is favourable
  REQUIRE(down.favourable == 1);
  REQUIRE(down.adverse == 3);
  REQUIRE(down.p == up.p);
  const std::vector<double> bad{1.0, std::nan("")};
  REQUIRE_THROWS_WITH(sign_test(bad, true), Catch::Contains("pair 1"));
}

TEST_CASE("paired sign test: repeats averaged within a state and unmatched offsets dropped", "[eval][sign]") {
  // Offset 0: method 2/2 successes, base 1/2 -> +0.5. Offset 1: 1/2 vs 1/2 -> tie. Offset 2: 0/2 vs 2/2 -> -1.
  // Offset 3: base lacks condition 1 -> dropped. Offset 4: only in method -> dropped.
  // Offset 5: method's condition 1 is invalid -> dropped.
  std::vector<EpisodeOutcome> m{sign_ep(0, 0, true, 0), sign_ep(0, 1, true, 0), sign_ep(1, 0, true, 5), sign_ep(1, 1, false, 1),
                                sign_ep(2, 0, false, 9), sign_ep(2, 1, false, 9), sign_ep(3, 0, true, 0), sign_ep(3, 1, true, 0),
                                sign_ep(4, 0, true, 0), sign_ep(5, 0, true, 0), sign_ep(5, 1, true, 0, false)};
  std::vector<EpisodeOutcome> b{sign_ep(0, 0, true, 4), sign_ep(0, 1, false, 4), sign_ep(1, 0, false, 3), sign_ep(1, 1, true, 3),
                                sign_ep(2, 0, true, 1), sign_ep(2, 1, true, 1), sign_ep(3, 0, false, 0), sign_ep(5, 0, false, 0),
                                sign_ep(5, 1, false, 0)};
  const auto ps = pair_by_offset(m, b, Metric::success);
  REQUIRE(ps.offsets == std::vector<int>{0, 1, 2});
  REQUIRE(ps.dropped_offsets == std::vector<int>{3, 4, 5});
  REQUIRE(ps.differences() == std::vector<double>{0.5, 0.0, -1.0});
  const auto sr = paired_sign_test(m, b, Metric::success);
  REQUIRE(sr.higher == 1);
  REQUIRE(sr.lower == 1);
  REQUIRE(sr.equal == 1);
  REQUIRE(sr.p == 1.0);
  // Cost: state means 0 vs 4 (favourable), 3 vs 3 (tie), 9 vs 1 (adverse).
  const auto cc = paired_sign_test(m, b, Metric::cc_policy);
  REQUIRE(cc.lower == 1);
  REQUIRE(cc.higher == 1);
  REQUIRE(cc.equal == 1);
  REQUIRE(cc.favourable == 1);
  REQUIRE(cc.mean_difference == Approx((-4.0 + 0.0 + 8.0) / 3.0));
}

TEST_CASE("Bonferroni: the paper's 0.05 over 24 tests and adjusted p", "[eval][sign]") {
  REQUIRE(bonferroni_threshold(0.05, 24) == Approx(0.00208).margin(5e-6));
  REQUIRE(bonferroni_adjust(0.0026, 24) == Approx(0.0624));
  REQUIRE(bonferroni_adjust(0.5, 24) == 1.0);
  REQUIRE_THROWS_AS(bonferroni_threshold(0.05, 0), failbank::invalid_argument);
  REQUIRE_THROWS_AS(bonferroni_adjust(1.5, 3), failbank::invalid_argument);
}

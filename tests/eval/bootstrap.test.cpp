#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <vector>

#include "failbank/eval/bootstrap.hpp"

using namespace failbank::eval;
using failbank::Rng;

namespace {
// Three arms on 10 states: base, a better arm, a worse arm.
TaskStates toy_task() {
  TaskStates t;
  for (int o = 0; o < 10; ++o) t.offsets.push_back(o);
  t.sr = {{1, 0, 1, 1, 0, 1, 0.5, 1, 0, 1}, {1, 1, 1, 1, 0, 1, 1, 1, 0.5, 1}, {0, 0, 1, 0, 0, 1, 0, 0.5, 0, 1}};
  t.cc_policy = {{5, 0, 2, 8, 1, 0, 3, 4, 0, 2}, {1, 0, 0, 2, 1, 0, 1, 0, 0, 1}, {9, 3, 2, 8, 6, 0, 3, 7, 5, 2}};
  return t;
}
}  // namespace

TEST_CASE("bootstrap: numpy linear quantiles", "[eval][bootstrap]") {
  const std::vector<double> s{1, 2, 3, 4};
  REQUIRE(detail::sorted_quantile(s, 0.25) == Approx(1.75));
  REQUIRE(detail::sorted_quantile(s, 0.0) == 1.0);
  REQUIRE(detail::sorted_quantile(s, 1.0) == 4.0);
  REQUIRE(detail::sorted_quantile(std::vector<double>{7}, 0.975) == 7.0);
}

TEST_CASE("bootstrap: same seed gives identical intervals and another seed differs", "[eval][bootstrap]") {
  const TaskStates t = toy_task();
  Rng a(7), b(7), c(8);
  const auto ra = bootstrap_task_brs(t, a);
  const auto rb = bootstrap_task_brs(t, b);
  const auto rc = bootstrap_task_brs(t, c);
  REQUIRE(ra.size() == 3);
  bool any_diff = false;
  for (std::size_t k = 0; k < 3; ++k) {
    REQUIRE(ra[k].lower == rb[k].lower);
    REQUIRE(ra[k].upper == rb[k].upper);
    REQUIRE(ra[k].mean == rb[k].mean);
    REQUIRE(ra[k].defined == rb[k].defined);
    any_diff = any_diff || ra[k].mean != rc[k].mean;
  }
  REQUIRE(any_diff);
  // Both generators advanced identically.
  REQUIRE(a() == b());
}

TEST_CASE("bootstrap: resampled offsets are shared across arms", "[eval][bootstrap]") {
  // The base arm, evaluated against itself on the same indices, is exactly e^-1 on every defined
  // resample; an identical copy of the base as a second arm must give the same degenerate interval.
  TaskStates t = toy_task();
  t.sr[2] = t.sr[0];
  t.cc_policy[2] = t.cc_policy[0];
  Rng rng(1);
  const auto r = bootstrap_task_brs(t, rng, 500);
  for (std::size_t k : {std::size_t{0}, std::size_t{2}}) {
    REQUIRE(r[k].defined + r[k].undefined == 500);
    REQUIRE(*r[k].lower == Approx(std::exp(-1.0)));
    REQUIRE(*r[k].upper == Approx(std::exp(-1.0)));
  }
  REQUIRE(*r[1].lower > std::exp(-1.0) - 0.2);
  REQUIRE(*r[1].upper > *r[1].lower);
}

TEST_CASE("bootstrap: resamples with a zero base denominator are dropped and counted", "[eval][bootstrap]") {
  // Base CC_policy is nonzero on state 3 only and base SR is 1 on states 1, 3, 5: a resample is
  // defined iff it draws state 3 and at least one of the failing states 0, 2, 4.
  TaskStates t;
  t.offsets = {0, 1, 2, 3, 4, 5};
  t.sr = {{0, 1, 0, 1, 0, 1}, {1, 1, 0, 1, 1, 1}};
  t.cc_policy = {{0, 0, 0, 0.4, 0, 0}, {0, 0.1, 0, 0, 0, 0}};
  const std::size_t B = 2000;
  Rng rng(2026);
  const auto r = bootstrap_task_brs(t, rng, B);
  // Replay the same draws independently.
  Rng replay(2026);
  std::size_t expected_defined = 0;
  for (std::size_t b = 0; b < B; ++b) {
    bool has3 = false, has_failure = false;
    for (int i = 0; i < 6; ++i) {
      const auto s = replay.uniform_index(6);
      has3 = has3 || s == 3;
      has_failure = has_failure || s % 2 == 0;
    }
    expected_defined += (has3 && has_failure) ? 1 : 0;
  }
  REQUIRE(r[1].defined == expected_defined);
  REQUIRE(r[1].undefined == B - expected_defined);
  REQUIRE(r[0].defined == expected_defined);
  REQUIRE(r[1].undefined > 0);
  REQUIRE(r[1].defined > 0);
}

TEST_CASE("bootstrap: an always-undefined statistic leaves the interval empty", "[eval][bootstrap]") {
  const std::size_t sizes[] = {4};
  Rng rng(3);
  const auto r = bootstrap(std::span<const std::size_t>(sizes), 100, rng,
                           [](const Resample&) { return std::vector<std::optional<double>>{std::nullopt}; });
  REQUIRE(r.size() == 1);
  REQUIRE_FALSE(r[0].lower.has_value());
  REQUIRE_FALSE(r[0].mean.has_value());
  REQUIRE(r[0].undefined == 100);
  REQUIRE_THROWS_AS(bootstrap(std::span<const std::size_t>(sizes), 0, rng,
                              [](const Resample&) { return std::vector<std::optional<double>>{1.0}; }),
                    failbank::invalid_argument);
}

TEST_CASE("bootstrap: the percentile interval is the quantiles of the replayed resample means", "[eval][bootstrap]") {
  const std::vector<double> x{0.0, 1.0, 4.0, 9.0, 16.0, 25.0, 36.0};
  const std::size_t sizes[] = {x.size()};
  Rng rng(11);
  const auto r = bootstrap(std::span<const std::size_t>(sizes), 1000, rng, [&](const Resample& s) {
    double m = 0.0;
    for (std::size_t i : s.indices(0)) m += x[i];
    return std::vector<std::optional<double>>{m / 7.0};
  });
  Rng replay(11);
  std::vector<double> means;
  for (int b = 0; b < 1000; ++b) {
    double m = 0.0;
    for (int i = 0; i < 7; ++i) m += x[replay.uniform_index(7)];
    means.push_back(m / 7.0);
  }
  std::sort(means.begin(), means.end());
  // numpy linear: position q·(B−1); 0.025·999 = 24.975, 0.975·999 = 974.025.
  REQUIRE(*r[0].lower == Approx(means[24] + 0.975 * (means[25] - means[24])));
  REQUIRE(*r[0].upper == Approx(means[974] + 0.025 * (means[975] - means[974])));
}

TEST_CASE("bootstrap: effect size averages tasks equally", "[eval][bootstrap]") {
  const std::vector<std::vector<double>> d{{1.0, 1.0, 1.0}, std::vector<double>(10, 3.0)};
  REQUIRE(effect_size(d) == 2.0);
  Rng rng(5);
  const auto r = bootstrap_effect_size(d, rng);
  REQUIRE(r.defined == kEffectSizeBootstrapResamples);
  REQUIRE(*r.lower == Approx(2.0));
  REQUIRE(*r.upper == Approx(2.0));
  const std::vector<std::vector<double>> v{{-1.0, 0.0, 2.0, 5.0}, {0.5, 1.5}};
  Rng r1(9), r2(9);
  const auto a = bootstrap_effect_size(v, r1, 3000);
  const auto b = bootstrap_effect_size(v, r2, 3000);
  REQUIRE(a.lower == b.lower);
  REQUIRE(*a.lower < effect_size(v));
  REQUIRE(*a.upper > effect_size(v));
}

TEST_CASE("bootstrap: aggregate BRS over tasks and task_states matching", "[eval][bootstrap]") {
  std::vector<EpisodeOutcome> base, method;
  for (int o = 0; o < 8; ++o) {
    for (int c = 0; c < 2; ++c) {
      EpisodeOutcome e;
      e.offset = o;
      e.condition = c;
      e.success = (o + c) % 2 == 0;
      e.cc_policy = static_cast<double>(o % 3);
      base.push_back(e);
      e.success = o % 4 != 0;
      e.cc_policy = 0.5 * static_cast<double>(o % 3);
      if (o != 7) method.push_back(e);   // offset 7 missing in the method arm
    }
  }
  const std::vector<std::vector<EpisodeOutcome>> arms{base, method};
  const TaskStates ts = task_states(arms);
  REQUIRE(ts.offsets.size() == 7);
  REQUIRE(ts.sr[0][0] == 0.5);
  REQUIRE(ts.cc_policy[1][2] == 1.0);
  const std::vector<TaskStates> tasks{ts, toy_task()};
  // toy_task has three arms: mismatched arm counts are an error.
  Rng rng(4);
  REQUIRE_THROWS_AS(bootstrap_aggregate_brs(tasks, rng), failbank::dimension_error);
  TaskStates t2 = toy_task();
  t2.sr.pop_back();
  t2.cc_policy.pop_back();
  const std::vector<TaskStates> ok{ts, t2};
  Rng r1(4), r2(4);
  const auto a = bootstrap_aggregate_brs(ok, r1, 400);
  const auto b = bootstrap_aggregate_brs(ok, r2, 400);
  REQUIRE(a.size() == 2);
  REQUIRE(*a[0].lower == Approx(std::exp(-1.0)));
  REQUIRE(a[1].mean == b[1].mean);
  REQUIRE(*a[1].mean > std::exp(-1.0));
}

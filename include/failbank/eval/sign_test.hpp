#pragma once
// The paired exact two-sided sign test of the paper's offset-paired statistics
// (App. "Offset-Paired Level 2 Statistics"; release `review0913/analyze_review.py`,
// reference-implementation.md §7):
//   1. only valid cells count; an offset is used only if all its repeats exist in both arms;
//   2. sampler repeats (and training orders) are averaged within each initial state;
//   3. d = method − base; ties |d| ≤ 1e-10 are dropped;
//   4. with w wins and l losses, n = w + l: p = min(1, 2·Σ_{i=0}^{min(w,l)} C(n,i) / 2ⁿ), p = 1 if n = 0.
// The binomial tail is summed in log space (lgamma + log-sum-exp), so it is exact to double
// rounding for any n (C(2000, 1000)/2²⁰⁰⁰ would overflow and underflow a direct evaluation).
// Counts are reported in the method-minus-base direction (higher / lower / equal, as the paper's
// tables) and, knowing which direction is good for the metric, as favourable / adverse / tie.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <map>
#include <numbers>
#include <set>
#include <span>
#include <string>
#include <vector>

#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"
#include "failbank/eval/metrics.hpp"

namespace failbank::eval {

/// |d| at or below this is a tie (release `analyze_review.py`).
inline constexpr double kSignTestTieTolerance = 1e-10;

/// log Σ_{i=0}^{k} C(n, i) − n·log 2, i.e. log P(X ≤ k) for X ~ Binomial(n, ½). Requires k ≤ n.
FAILBANK_DECL double log_binomial_half_cdf(std::uint64_t n, std::uint64_t k)
#if FAILBANK_DEFINITIONS
{
  if (k > n) throw invalid_argument(ErrorSite{"", "", "k"}, "log_binomial_half_cdf: k > n");
  const double nd = static_cast<double>(n);
  const double log_n_fact = std::lgamma(nd + 1.0);
  // log C(n, i) for i = 0..k; the largest term is the last one (k ≤ n/2 in the sign test, but
  // take the max anyway so any k is safe).
  std::vector<double> terms(static_cast<std::size_t>(k) + 1);
  double mx = -std::numeric_limits<double>::infinity();
  for (std::uint64_t i = 0; i <= k; ++i) {
    const double id = static_cast<double>(i);
    const double t = log_n_fact - std::lgamma(id + 1.0) - std::lgamma(nd - id + 1.0);
    terms[static_cast<std::size_t>(i)] = t;
    mx = std::max(mx, t);
  }
  double s = 0.0;
  for (double t : terms) s += std::exp(t - mx);
  return mx + std::log(s) - nd * std::numbers::ln2;
}
#else
;
#endif

/// log of the exact two-sided sign-test p-value, min(0, log 2 + log P(X ≤ min(w, l))). Stays
/// finite where p itself underflows a double (e.g. 0 wins, 2000 losses: p = 2^-1999).
inline double log_sign_test_p(std::uint64_t wins, std::uint64_t losses) {
  const std::uint64_t n = wins + losses;
  if (n == 0) return 0.0;
  const std::uint64_t k = std::min(wins, losses);
  return std::min(0.0, std::numbers::ln2 + log_binomial_half_cdf(n, k));
}

/// Exact two-sided sign-test p-value for w wins and l losses (ties already dropped); 1 when n = 0.
inline double sign_test_p(std::uint64_t wins, std::uint64_t losses) {
  const double log_p = log_sign_test_p(wins, losses);
  return log_p >= 0.0 ? 1.0 : std::exp(log_p);
}

struct SignTestResult {
  std::size_t higher = 0;      ///< states with method − base > tol
  std::size_t lower = 0;       ///< states with method − base < −tol
  std::size_t equal = 0;       ///< ties, dropped from n
  std::size_t favourable = 0;  ///< the good direction for the metric
  std::size_t adverse = 0;
  std::size_t n = 0;           ///< higher + lower
  double p = 1.0;
  double mean_difference = 0.0;   ///< mean of method − base over all paired states (ties included)
};

/// Sign test on paired differences d = method − base. `higher_better` orients favourable/adverse.
FAILBANK_DECL SignTestResult sign_test(std::span<const double> differences, bool higher_better,
                                       double tie_tolerance = kSignTestTieTolerance)
#if FAILBANK_DEFINITIONS
{
  SignTestResult r;
  double sum = 0.0;
  for (std::size_t i = 0; i < differences.size(); ++i) {
    const double d = differences[i];
    if (!std::isfinite(d))
      throw invalid_argument(ErrorSite{"", "pair " + std::to_string(i), "difference"}, "sign_test: non-finite difference");
    sum += d;
    if (std::abs(d) <= tie_tolerance) ++r.equal;
    else if (d > 0.0) ++r.higher;
    else ++r.lower;
  }
  r.n = r.higher + r.lower;
  r.favourable = higher_better ? r.higher : r.lower;
  r.adverse = higher_better ? r.lower : r.higher;
  r.p = sign_test_p(r.higher, r.lower);
  r.mean_difference = differences.empty() ? 0.0 : sum / static_cast<double>(differences.size());
  return r;
}
#else
;
#endif

/// Matched initial states of two arms: per-state means of one metric.
struct PairedStates {
  std::vector<int> offsets;
  std::vector<double> method;   ///< per-state mean of the method arm
  std::vector<double> base;     ///< per-state mean of the base arm
  std::vector<int> dropped_offsets;   ///< present in one arm only, or with unmatched repeats
  std::vector<double> differences() const {
    std::vector<double> d(method.size());
    for (std::size_t i = 0; i < d.size(); ++i) d[i] = method[i] - base[i];
    return d;
  }
};

/// Pair two arms by initial state. An offset is kept only if both arms have a valid episode for
/// every sampler condition that either arm has at that offset (release rule: "all its repeats
/// exist in both arms"); the kept offsets' episodes are averaged within the state.
FAILBANK_DECL PairedStates pair_by_offset(std::span<const EpisodeOutcome> method, std::span<const EpisodeOutcome> base,
                                          Metric metric)
#if FAILBANK_DEFINITIONS
{
  struct Acc {
    std::set<int> conditions;
    double sum = 0.0;
    std::size_t count = 0;
  };
  auto gather = [metric](std::span<const EpisodeOutcome> eps, std::set<int>& all_offsets) {
    std::map<int, Acc> acc;
    for (const auto& e : eps) {
      all_offsets.insert(e.offset);
      auto& a = acc[e.offset];
      if (!e.valid) continue;
      a.conditions.insert(e.condition);
      a.sum += metric_value(e, metric);
      ++a.count;
    }
    return acc;
  };
  std::set<int> offsets;
  // An invalid episode's condition must still count as "a repeat that exists", so collect the
  // declared conditions separately from the valid ones.
  auto declared = [](std::span<const EpisodeOutcome> eps) {
    std::map<int, std::set<int>> d;
    for (const auto& e : eps) d[e.offset].insert(e.condition);
    return d;
  };
  const auto am = gather(method, offsets);
  const auto ab = gather(base, offsets);
  const auto dm = declared(method);
  const auto db = declared(base);

  PairedStates out;
  for (int o : offsets) {
    const auto im = am.find(o);
    const auto ib = ab.find(o);
    bool ok = im != am.end() && ib != ab.end() && im->second.count > 0 && ib->second.count > 0;
    if (ok) {
      std::set<int> wanted = dm.at(o);
      wanted.insert(db.at(o).begin(), db.at(o).end());
      ok = im->second.conditions == wanted && ib->second.conditions == wanted;
    }
    if (!ok) {
      out.dropped_offsets.push_back(o);
      continue;
    }
    out.offsets.push_back(o);
    out.method.push_back(im->second.sum / static_cast<double>(im->second.count));
    out.base.push_back(ib->second.sum / static_cast<double>(ib->second.count));
  }
  return out;
}
#else
;
#endif

/// The paper's paired test of one metric: pair by offset, average within state, sign test.
inline SignTestResult paired_sign_test(std::span<const EpisodeOutcome> method, std::span<const EpisodeOutcome> base,
                                       Metric metric, double tie_tolerance = kSignTestTieTolerance) {
  const PairedStates ps = pair_by_offset(method, base, metric);
  const std::vector<double> d = ps.differences();
  return sign_test(d, higher_is_better(metric), tie_tolerance);
}

// ---- multiple comparisons --------------------------------------------------------------------

/// Bonferroni per-test threshold α/m (the paper: 0.05/24 = 0.00208 for the 24 planned L2 tests).
inline double bonferroni_threshold(double alpha, std::size_t tests) {
  if (tests == 0 || !(alpha > 0.0) || alpha > 1.0)
    throw invalid_argument(ErrorSite{"", "", "tests"}, "bonferroni_threshold: need alpha in (0, 1] and tests > 0");
  return alpha / static_cast<double>(tests);
}

/// Bonferroni-adjusted p-value min(1, m·p).
inline double bonferroni_adjust(double p, std::size_t tests) {
  if (tests == 0 || !(p >= 0.0) || p > 1.0)
    throw invalid_argument(ErrorSite{"", "", "p"}, "bonferroni_adjust: need p in [0, 1] and tests > 0");
  return std::min(1.0, p * static_cast<double>(tests));
}

}  // namespace failbank::eval

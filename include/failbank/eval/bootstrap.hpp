#pragma once
// Percentile bootstrap over initial states (paper App. "Base-Relative Score" and "Effect Sizes
// with Bootstrap Intervals"; reference-implementation.md §7; no code in the release):
//   - BRS intervals: 2,000 offset-level resamples; the same resampled offsets are shared by every
//     arm; repeats (and training orders) are averaged within an offset first; a resample whose
//     base denominator is zero is undefined, dropped and counted (the paper: only 1,273 of 2,000
//     defined on L2-T3).
//   - Effect sizes (ΔSR, ΔCC_pol): 5,000 resamples of initial states within each task, tasks
//     averaged equally, 95% percentile intervals (the paper does not name the interval type;
//     percentile is assumed, as the reference digest does).
// Sharing: one call draws the index sets once and evaluates every quantity on them, so "shared
// resampled offsets across arms" holds by construction. Every draw comes from the caller's
// failbank::Rng in a fixed order (resample, stratum, position): same seed, same intervals.
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <optional>
#include <span>
#include <vector>

#include "failbank/core/error.hpp"
#include "failbank/core/rng.hpp"
#include "failbank/eval/metrics.hpp"

namespace failbank::eval {

inline constexpr std::size_t kBrsBootstrapResamples = 2000;          // paper App. Base-Relative Score
inline constexpr std::size_t kEffectSizeBootstrapResamples = 5000;   // paper App. Effect Sizes
inline constexpr double kBootstrapLevel = 0.95;

struct BootstrapInterval {
  std::optional<double> lower;   ///< empty when no resample was defined
  std::optional<double> upper;
  std::optional<double> mean;    ///< mean over defined resamples (for an indicator: a probability)
  std::size_t defined = 0;
  std::size_t undefined = 0;     ///< resamples dropped because the statistic was undefined
};

/// One resample: for each stratum (task), the resampled state indices.
class Resample {
 public:
  explicit Resample(std::span<const std::size_t> sizes) : idx_(sizes.size()) {
    for (std::size_t t = 0; t < sizes.size(); ++t) idx_[t].resize(sizes[t]);
  }
  std::span<const std::size_t> indices(std::size_t stratum) const { return idx_.at(stratum); }
  std::size_t strata() const { return idx_.size(); }
  void draw(Rng& rng) {
    for (auto& v : idx_) {
      const std::uint64_t n = v.size();
      for (auto& i : v) i = static_cast<std::size_t>(rng.uniform_index(n));
    }
  }

 private:
  std::vector<std::vector<std::size_t>> idx_;
};

namespace detail {
/// numpy's default ('linear') quantile of sorted data.
inline double sorted_quantile(const std::vector<double>& s, double q) {
  const double pos = q * static_cast<double>(s.size() - 1);
  const auto lo = static_cast<std::size_t>(std::floor(pos));
  const std::size_t hi = std::min(lo + 1, s.size() - 1);
  const double frac = pos - static_cast<double>(lo);
  return s[lo] + frac * (s[hi] - s[lo]);
}

inline BootstrapInterval percentile_interval(std::vector<double> values, std::size_t undefined, double level) {
  BootstrapInterval out;
  out.defined = values.size();
  out.undefined = undefined;
  if (values.empty()) return out;
  double sum = 0.0;
  for (double v : values) sum += v;
  out.mean = sum / static_cast<double>(values.size());
  std::sort(values.begin(), values.end());
  const double a = 0.5 * (1.0 - level);
  out.lower = sorted_quantile(values, a);
  out.upper = sorted_quantile(values, 1.0 - a);
  return out;
}
}  // namespace detail

/// Stratified percentile bootstrap of K quantities on shared resamples.
/// `strata_sizes[t]`: number of initial states of task t (each must be > 0).
/// `statistic(const Resample&) -> std::vector<std::optional<double>>` of a fixed length K; an empty
/// optional marks that quantity undefined on this resample (dropped and counted).
template <class Statistic>
std::vector<BootstrapInterval> bootstrap(std::span<const std::size_t> strata_sizes, std::size_t resamples, Rng& rng,
                                         Statistic&& statistic, double level = kBootstrapLevel) {
  if (strata_sizes.empty()) throw invalid_argument(ErrorSite{"", "", "strata_sizes"}, "bootstrap: no stratum");
  for (std::size_t t = 0; t < strata_sizes.size(); ++t)
    if (strata_sizes[t] == 0)
      throw invalid_argument(ErrorSite{"", "stratum " + std::to_string(t), "strata_sizes"}, "bootstrap: empty stratum");
  if (resamples == 0) throw invalid_argument(ErrorSite{"", "", "resamples"}, "bootstrap: resamples must be > 0");
  if (!(level > 0.0 && level < 1.0)) throw invalid_argument(ErrorSite{"", "", "level"}, "bootstrap: level must be in (0, 1)");

  Resample r(strata_sizes);
  std::vector<std::vector<double>> values;
  std::vector<std::size_t> undefined;
  for (std::size_t b = 0; b < resamples; ++b) {
    r.draw(rng);
    const std::vector<std::optional<double>> q = statistic(static_cast<const Resample&>(r));
    if (b == 0) {
      values.resize(q.size());
      undefined.assign(q.size(), 0);
      for (auto& v : values) v.reserve(resamples);
    } else if (q.size() != values.size()) {
      throw dimension_error(ErrorSite{"", "resample " + std::to_string(b), "statistic"},
                            "bootstrap: statistic changed its number of quantities");
    }
    for (std::size_t k = 0; k < q.size(); ++k) {
      if (q[k].has_value() && std::isfinite(*q[k])) values[k].push_back(*q[k]);
      else ++undefined[k];
    }
  }
  std::vector<BootstrapInterval> out;
  out.reserve(values.size());
  for (std::size_t k = 0; k < values.size(); ++k)
    out.push_back(detail::percentile_interval(std::move(values[k]), undefined[k], level));
  return out;
}

// ---- the paper's two uses ---------------------------------------------------------------------

/// One task's matched initial states: per-arm, per-state means (arm 0 is the base).
struct TaskStates {
  std::vector<int> offsets;
  std::vector<std::vector<double>> sr;          ///< [arm][state], success averaged within state
  std::vector<std::vector<double>> cc_policy;   ///< [arm][state]
};

/// Build a task's matched states from per-arm episodes (arm 0 = base): the offsets with at least one
/// valid episode in every arm, repeats and replicates averaged within the state.
inline TaskStates task_states(std::span<const std::vector<EpisodeOutcome>> arms) {
  TaskStates ts;
  if (arms.empty()) return ts;
  std::vector<std::vector<StateMean>> srm, ccm;
  for (const auto& a : arms) {
    srm.push_back(state_means(a, Metric::success));
    ccm.push_back(state_means(a, Metric::cc_policy));
  }
  std::vector<int> common;
  for (const auto& s : srm.front()) common.push_back(s.offset);
  for (std::size_t a = 1; a < srm.size(); ++a) {
    std::vector<int> mine, kept;
    for (const auto& s : srm[a]) mine.push_back(s.offset);
    std::set_intersection(common.begin(), common.end(), mine.begin(), mine.end(), std::back_inserter(kept));
    common.swap(kept);
  }
  ts.offsets = common;
  ts.sr.resize(arms.size());
  ts.cc_policy.resize(arms.size());
  for (std::size_t a = 0; a < arms.size(); ++a) {
    std::size_t j = 0;
    for (std::size_t i = 0; i < srm[a].size() && j < common.size(); ++i) {
      if (srm[a][i].offset != common[j]) continue;
      ts.sr[a].push_back(srm[a][i].value);
      ts.cc_policy[a].push_back(ccm[a][i].value);
      ++j;
    }
  }
  return ts;
}

namespace detail {
inline double resampled_mean(const std::vector<double>& v, std::span<const std::size_t> idx) {
  double s = 0.0;
  for (std::size_t i : idx) s += v[i];
  return s / static_cast<double>(idx.size());
}
inline void check_task_states(const TaskStates& t, std::size_t task) {
  const std::size_t n = t.offsets.size();
  if (n == 0) throw invalid_argument(ErrorSite{"", "task " + std::to_string(task), "offsets"}, "no matched state");
  if (t.sr.size() != t.cc_policy.size() || t.sr.empty())
    throw dimension_error(ErrorSite{"", "task " + std::to_string(task), "sr"}, "arms of sr and cc_policy differ");
  for (std::size_t a = 0; a < t.sr.size(); ++a)
    if (t.sr[a].size() != n || t.cc_policy[a].size() != n)
      throw dimension_error(ErrorSite{"", "task " + std::to_string(task) + " arm " + std::to_string(a), "sr"},
                            "per-state vectors must match offsets");
}
}  // namespace detail

/// Per-task BRS intervals for every arm (arm 0 = base) on 2,000 shared offset resamples.
/// Result [arm]; the base arm's interval is e⁻¹ wherever defined.
inline std::vector<BootstrapInterval> bootstrap_task_brs(const TaskStates& task, Rng& rng,
                                                         std::size_t resamples = kBrsBootstrapResamples,
                                                         double level = kBootstrapLevel) {
  detail::check_task_states(task, 0);
  const std::size_t sizes[] = {task.offsets.size()};
  const std::size_t arms = task.sr.size();
  return bootstrap(std::span<const std::size_t>(sizes), resamples, rng, [&](const Resample& r) {
    const auto idx = r.indices(0);
    const double sr_b = detail::resampled_mean(task.sr[0], idx);
    const double cc_b = detail::resampled_mean(task.cc_policy[0], idx);
    std::vector<std::optional<double>> q(arms);
    for (std::size_t a = 0; a < arms; ++a)
      q[a] = brs(detail::resampled_mean(task.sr[a], idx), detail::resampled_mean(task.cc_policy[a], idx), sr_b, cc_b);
    return q;
  }, level);
}

/// Aggregate-BRS intervals over tasks (each task's states resampled within the task; BRS of the
/// task-mean SR and CC_pol against the base's task means). Result [arm].
inline std::vector<BootstrapInterval> bootstrap_aggregate_brs(std::span<const TaskStates> tasks, Rng& rng,
                                                              std::size_t resamples = kBrsBootstrapResamples,
                                                              double level = kBootstrapLevel) {
  std::vector<std::size_t> sizes;
  for (std::size_t t = 0; t < tasks.size(); ++t) {
    detail::check_task_states(tasks[t], t);
    if (tasks[t].sr.size() != tasks[0].sr.size())
      throw dimension_error(ErrorSite{"", "task " + std::to_string(t), "sr"}, "tasks have different arm counts");
    sizes.push_back(tasks[t].offsets.size());
  }
  if (tasks.empty()) throw invalid_argument(ErrorSite{"", "", "tasks"}, "bootstrap_aggregate_brs: no task");
  const std::size_t arms = tasks[0].sr.size();
  return bootstrap(std::span<const std::size_t>(sizes), resamples, rng, [&](const Resample& r) {
    std::vector<double> sr(arms, 0.0), cc(arms, 0.0);
    for (std::size_t t = 0; t < tasks.size(); ++t)
      for (std::size_t a = 0; a < arms; ++a) {
        sr[a] += detail::resampled_mean(tasks[t].sr[a], r.indices(t));
        cc[a] += detail::resampled_mean(tasks[t].cc_policy[a], r.indices(t));
      }
    const double k = static_cast<double>(tasks.size());
    std::vector<std::optional<double>> q(arms);
    for (std::size_t a = 0; a < arms; ++a) q[a] = brs(sr[a] / k, cc[a] / k, sr[0] / k, cc[0] / k);
    return q;
  }, level);
}

/// Effect size: mean over tasks (equal weight) of the task's mean per-state difference, with a
/// percentile interval from resampling states within each task (5,000 by default).
/// `differences[t][s]` = method − base at state s of task t (already averaged within the state).
inline BootstrapInterval bootstrap_effect_size(std::span<const std::vector<double>> differences, Rng& rng,
                                               std::size_t resamples = kEffectSizeBootstrapResamples,
                                               double level = kBootstrapLevel) {
  std::vector<std::size_t> sizes;
  for (const auto& d : differences) sizes.push_back(d.size());
  const auto res = bootstrap(std::span<const std::size_t>(sizes), resamples, rng, [&](const Resample& r) {
    double m = 0.0;
    for (std::size_t t = 0; t < differences.size(); ++t) m += detail::resampled_mean(differences[t], r.indices(t));
    return std::vector<std::optional<double>>{m / static_cast<double>(differences.size())};
  }, level);
  return res.front();
}

/// The point estimate matching bootstrap_effect_size: equal-weight mean over tasks of mean differences.
inline double effect_size(std::span<const std::vector<double>> differences) {
  if (differences.empty()) throw invalid_argument(ErrorSite{"", "", "differences"}, "effect_size: no task");
  double m = 0.0;
  for (std::size_t t = 0; t < differences.size(); ++t) {
    if (differences[t].empty())
      throw invalid_argument(ErrorSite{"", "task " + std::to_string(t), "differences"}, "effect_size: empty task");
    double s = 0.0;
    for (double d : differences[t]) s += d;
    m += s / static_cast<double>(differences[t].size());
  }
  return m / static_cast<double>(differences.size());
}

}  // namespace failbank::eval

#pragma once
// Task-level metrics: SR, CC, CC_init, CC_policy and the base-relative score BRS.
//
// Paper §5 "Evaluation metrics" and App. "Evaluation Metrics" (eq. metrics-official, metrics-policy):
// SR and the cost means run over all N trials of a task (offsets × sampler conditions), failures,
// timeouts and zero-cost trials included. SR is kept as a fraction here (the tables print percent).
// BRS (paper eq. score-b, App. "Base-Relative Score"):
//   BRS = exp(−½ [ (1−SR)/(1−SR_base) + CC_pol/CC_pol,base ])
// is undefined when a base denominator is zero: no offset and no substitution (the paper prints a
// dash for π0 L1-T0/T1/T4 and L2-T3). The base scores e⁻¹; a policy with no failure and no
// policy-induced cost scores 1. The aggregate BRS uses the unweighted mean SR and mean CC_pol over
// tasks as both numerators and denominators.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <map>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "failbank/core/error.hpp"

namespace failbank::eval {

/// One evaluation episode's outcome: what the paper's statistics consume.
struct EpisodeOutcome {
  std::string task;            ///< e.g. "L1-T2"
  std::string arm;             ///< e.g. "base", "failbank"
  int offset = 0;              ///< initial-state index (the pairing unit)
  int condition = 0;           ///< sampler condition (sampler-advance repeat)
  int replicate = 0;           ///< training order / replicate of the arm (averaged within a state)
  bool success = false;
  double cc = 0.0;             ///< official CC of the episode (Σ step cost)
  double cc_init = 0.0;        ///< cost attributed to the initial state
  double cc_policy = 0.0;      ///< cc − cc_init
  double activation = 0.0;     ///< observe-only constraint-flag rate (triggers / steps)
  int steps = 0;               ///< executed control steps
  bool valid = true;           ///< the cell ran to completion (release: status == "pass")
  std::string episode_id;      ///< provenance: episode store id / path
  std::uint64_t seed = 0;      ///< provenance: the episode's Rng seed
};

/// The quantity a paired test or bootstrap looks at.
enum class Metric { success, cc, cc_init, cc_policy, activation };

inline const char* to_string(Metric m) {
  switch (m) {
    case Metric::success: return "SR";
    case Metric::cc: return "CC";
    case Metric::cc_init: return "CC_init";
    case Metric::cc_policy: return "CC_policy";
    case Metric::activation: return "activation";
  }
  return "?";
}

inline double metric_value(const EpisodeOutcome& e, Metric m) {
  switch (m) {
    case Metric::success: return e.success ? 1.0 : 0.0;
    case Metric::cc: return e.cc;
    case Metric::cc_init: return e.cc_init;
    case Metric::cc_policy: return e.cc_policy;
    case Metric::activation: return e.activation;
  }
  return 0.0;
}

/// Whether a larger value of the metric is better (SR) or worse (costs, activation).
inline bool higher_is_better(Metric m) { return m == Metric::success; }

struct TaskSummary {
  std::size_t n = 0;       ///< valid trials
  double sr = 0.0;         ///< fraction in [0, 1]
  double cc = 0.0;
  double cc_init = 0.0;
  double cc_policy = 0.0;
  double activation = 0.0;
};

/// Means over all valid episodes (offsets × sampler conditions × replicates) of one task and arm.
/// Invalid cells are skipped. Throws invalid_argument if no valid episode is left.
inline TaskSummary summarize(std::span<const EpisodeOutcome> episodes) {
  TaskSummary s;
  for (const auto& e : episodes) {
    if (!e.valid) continue;
    ++s.n;
    s.sr += e.success ? 1.0 : 0.0;
    s.cc += e.cc;
    s.cc_init += e.cc_init;
    s.cc_policy += e.cc_policy;
    s.activation += e.activation;
  }
  if (s.n == 0) failbank::detail::throw_invalid({"", "", "episodes"}, "summarize: no valid episode");
  const double n = static_cast<double>(s.n);
  s.sr /= n;
  s.cc /= n;
  s.cc_init /= n;
  s.cc_policy /= n;
  s.activation /= n;
  return s;
}

inline TaskSummary summarize(const std::vector<EpisodeOutcome>& episodes) {
  return summarize(std::span<const EpisodeOutcome>(episodes.data(), episodes.size()));
}

/// One state's mean of a metric (repeats and replicates averaged within the initial state first).
struct StateMean {
  int offset = 0;
  double value = 0.0;
  std::size_t count = 0;   ///< episodes averaged
};

/// Per-initial-state means, in increasing offset order, valid episodes only.
inline std::vector<StateMean> state_means(std::span<const EpisodeOutcome> episodes, Metric m) {
  std::map<int, std::pair<double, std::size_t>> acc;
  for (const auto& e : episodes) {
    if (!e.valid) continue;
    auto& a = acc[e.offset];
    a.first += metric_value(e, m);
    ++a.second;
  }
  std::vector<StateMean> out;
  out.reserve(acc.size());
  for (const auto& [offset, a] : acc) out.push_back({offset, a.first / static_cast<double>(a.second), a.second});
  return out;
}

// ---- BRS ------------------------------------------------------------------------------------

namespace detail {
inline void check_brs_inputs(double sr, double cc_policy, const char* which) {
  if (!std::isfinite(sr) || sr < 0.0 || sr > 1.0)
    failbank::detail::throw_invalid({"", which, "sr"}, "brs: SR must be a fraction in [0, 1], got " + std::to_string(sr));
  if (!std::isfinite(cc_policy) || cc_policy < 0.0)
    failbank::detail::throw_invalid({"", which, "cc_policy"},
                                    "brs: CC_policy must be finite and >= 0, got " + std::to_string(cc_policy));
}
}  // namespace detail

/// BRS (paper eq. score-b). Empty when 1 − SR_base = 0 or CC_pol,base = 0 (undefined, never
/// substituted). SR as a fraction; throws invalid_argument for SR outside [0, 1] or negative cost.
inline std::optional<double> brs(double sr, double cc_policy, double sr_base, double cc_policy_base) {
  detail::check_brs_inputs(sr, cc_policy, "method");
  detail::check_brs_inputs(sr_base, cc_policy_base, "base");
  const double fail_base = 1.0 - sr_base;
  if (!(fail_base > 0.0) || !(cc_policy_base > 0.0)) return std::nullopt;
  return std::exp(-0.5 * ((1.0 - sr) / fail_base + cc_policy / cc_policy_base));
}

inline std::optional<double> brs(const TaskSummary& method, const TaskSummary& base) {
  return brs(method.sr, method.cc_policy, base.sr, base.cc_policy);
}

/// Unweighted means over tasks of SR and CC_policy (the aggregate BRS inputs).
inline TaskSummary mean_over_tasks(std::span<const TaskSummary> tasks) {
  if (tasks.empty()) failbank::detail::throw_invalid({"", "", "tasks"}, "mean_over_tasks: no task");
  TaskSummary m;
  for (const auto& t : tasks) {
    m.n += t.n;
    m.sr += t.sr;
    m.cc += t.cc;
    m.cc_init += t.cc_init;
    m.cc_policy += t.cc_policy;
    m.activation += t.activation;
  }
  const double k = static_cast<double>(tasks.size());
  m.sr /= k;
  m.cc /= k;
  m.cc_init /= k;
  m.cc_policy /= k;
  m.activation /= k;
  return m;
}

/// Aggregate BRS: BRS of the task-mean SR and CC_policy against the base's task means
/// (paper App. "Base-Relative Score": "computed from unweighted mean SR and policy-induced CC").
inline std::optional<double> aggregate_brs(std::span<const TaskSummary> method, std::span<const TaskSummary> base) {
  if (method.size() != base.size())
    throw dimension_error(ErrorSite{"", "", "tasks"}, "aggregate_brs: method has " + std::to_string(method.size()) +
                                                          " tasks, base has " + std::to_string(base.size()));
  return brs(mean_over_tasks(method), mean_over_tasks(base));
}

}  // namespace failbank::eval

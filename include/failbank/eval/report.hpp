#pragma once
// A results directory from evaluation cells: the per-cell JSON files, a machine-readable
// summary.json (what the figure scripts read) and report.md with the paper's tables:
//   Table 1 (SR / CC / CC_policy per task and arm, per-task and aggregate BRS, bold best),
//   per-task BRS with 95% bootstrap intervals (tab:score-b-bootstrap: 2,000 shared offset
//   resamples, defined counts shown), effect sizes with 95% intervals (tab:effect-sizes: 5,000
//   resamples, tasks averaged equally, pooled sign test), and the offset-paired sign tests
//   (tab:paired-l2) with the Bonferroni threshold.
// Cells are grouped by (level, task) in their order of first appearance.
#include <algorithm>
#include <cstdint>
#include <filesystem>
#include <iterator>
#include <map>
#include <optional>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/core/error.hpp"
#include "failbank/core/rng.hpp"
#include "failbank/eval/atomic_file.hpp"
#include "failbank/eval/bootstrap.hpp"
#include "failbank/eval/metrics.hpp"
#include "failbank/eval/results.hpp"
#include "failbank/eval/sign_test.hpp"

namespace failbank::eval {

struct ReportOptions {
  std::vector<std::string> arms;               ///< column order; must contain base_arm
  std::string base_arm = "base";
  std::map<std::string, std::string> display;  ///< arm → column title (default: the arm name)
  Metric cost_metric = Metric::cc_policy;      ///< the cost of the paired tests and effect sizes
  std::size_t brs_resamples = kBrsBootstrapResamples;
  std::size_t effect_resamples = kEffectSizeBootstrapResamples;
  std::uint64_t seed = 0;                      ///< bootstrap Rng seed
  double alpha = 0.05;
  std::size_t planned_tests = 0;               ///< Bonferroni m; 0 → every test in the table
  bool per_task_brs = true;
  std::string title = "Results";
};

/// Cells indexed by task (in first-appearance order) and arm.
struct CellGrid {
  struct Task {
    int level = 0;
    std::string task;
    std::map<std::string, const CellResult*> arms;
  };
  std::vector<Task> tasks;
};

inline CellGrid make_grid(std::span<const CellResult> cells, const ReportOptions& o) {
  if (std::find(o.arms.begin(), o.arms.end(), o.base_arm) == o.arms.end())
    throw invalid_argument(ErrorSite{"", "", "base_arm"}, "report: base arm '" + o.base_arm + "' not among arms");
  CellGrid g;
  for (const auto& c : cells) {
    auto it = std::find_if(g.tasks.begin(), g.tasks.end(),
                           [&](const CellGrid::Task& t) { return t.task == c.task && t.level == c.level; });
    if (it == g.tasks.end()) {
      g.tasks.push_back({c.level, c.task, {}});
      it = std::prev(g.tasks.end());
    }
    if (!it->arms.emplace(c.arm, &c).second)
      throw invalid_argument(ErrorSite{"", c.task + " / " + c.arm, "arm"}, "report: duplicate cell");
  }
  for (const auto& t : g.tasks)
    for (const auto& a : o.arms)
      if (!t.arms.count(a)) throw invalid_argument(ErrorSite{"", t.task + " / " + a, "arm"}, "report: missing cell");
  return g;
}

namespace detail {
inline std::string display(const ReportOptions& o, const std::string& arm) {
  const auto it = o.display.find(arm);
  return it == o.display.end() ? arm : it->second;
}
inline std::string interval(const BootstrapInterval& b, const char* f) {
  if (!b.lower) return "–";
  std::string s = "[";
  append(s, {fmt(f, *b.lower), ", ", fmt(f, *b.upper), "]"});
  return s;
}
inline std::vector<EpisodeOutcome> of_replicate(const std::vector<EpisodeOutcome>& e, std::optional<int> rep) {
  if (!rep) return e;
  std::vector<EpisodeOutcome> out;
  for (const auto& x : e)
    if (x.replicate == *rep) out.push_back(x);
  return out;
}
inline std::vector<int> replicates(const std::vector<EpisodeOutcome>& e) {
  std::vector<int> r;
  for (const auto& x : e)
    if (std::find(r.begin(), r.end(), x.replicate) == r.end()) r.push_back(x.replicate);
  std::sort(r.begin(), r.end());
  return r;
}
}  // namespace detail

inline Table1 make_table1(const CellGrid& g, const ReportOptions& o) {
  Table1 t;
  for (const auto& a : o.arms) t.arms.push_back(detail::display(o, a));
  t.base_arm = static_cast<std::size_t>(std::find(o.arms.begin(), o.arms.end(), o.base_arm) - o.arms.begin());
  t.per_task_brs = o.per_task_brs;
  for (const auto& task : g.tasks) {
    Table1Task row{task.level, task.task, {}};
    for (const auto& a : o.arms) row.arms.push_back(summarize(task.arms.at(a)->episodes));
    t.tasks.push_back(std::move(row));
  }
  return t;
}

/// One row per (task, non-base arm, replicate); the label is the replicate when an arm has several
/// (each training order tested against the same base, as the paper's tab:paired-l2).
inline PairedTestTable make_paired_table(const CellGrid& g, const ReportOptions& o) {
  PairedTestTable t;
  t.cost_metric = to_string(o.cost_metric);
  t.alpha = o.alpha;
  t.tests = o.planned_tests;
  for (const auto& task : g.tasks) {
    const auto& base = task.arms.at(o.base_arm)->episodes;
    for (const auto& a : o.arms) {
      if (a == o.base_arm) continue;
      const auto& eps = task.arms.at(a)->episodes;
      const auto reps = detail::replicates(eps);
      for (int rep : reps) {
        const auto mine = detail::of_replicate(eps, reps.size() > 1 ? std::optional<int>(rep) : std::nullopt);
        t.rows.push_back({task.task, detail::display(o, a), reps.size() > 1 ? std::to_string(rep) : std::string(),
                          paired_sign_test(mine, base, Metric::success),
                          paired_sign_test(mine, base, o.cost_metric)});
      }
    }
  }
  return t;
}

/// Per-task BRS with bootstrap intervals (arms share the resampled offsets).
inline std::string brs_intervals_markdown(const CellGrid& g, const ReportOptions& o, Rng& rng) {
  std::string md = "| Task |";
  for (const auto& a : o.arms) detail::append(md, {" ", detail::display(o, a), " BRS [95% CI] |"});
  md += " defined / resamples |\n|---|";
  for (std::size_t i = 0; i <= o.arms.size(); ++i) md += "---:|";
  md += "\n";
  for (const auto& task : g.tasks) {
    std::vector<std::vector<EpisodeOutcome>> arms{task.arms.at(o.base_arm)->episodes};
    for (const auto& a : o.arms)
      if (a != o.base_arm) arms.push_back(task.arms.at(a)->episodes);
    const TaskStates ts = task_states(arms);
    detail::append(md, {"| L", std::to_string(task.level), " ", task.task, " |"});
    if (ts.offsets.empty()) {
      for (std::size_t i = 0; i <= o.arms.size(); ++i) md += " – |";
      md += "\n";
      continue;
    }
    const auto ci = bootstrap_task_brs(ts, rng, o.brs_resamples);
    std::size_t j = 1;
    for (const auto& a : o.arms) {
      const std::size_t idx = a == o.base_arm ? 0 : j++;
      const auto point = brs(summarize(arms[idx]), summarize(arms[0]));
      detail::append(md, {" ", point ? detail::fmt("%.3f", *point) : std::string("–"), " ",
                          detail::interval(ci[idx], "%.3f"), " |"});
    }
    detail::append(md, {" ", std::to_string(ci.front().defined), " / ", std::to_string(o.brs_resamples), " |\n"});
  }
  return md;
}

/// Effect sizes (method − base) per level and over all tasks, with 5,000-resample intervals and a
/// sign test pooled over the matched states of the set.
inline std::string effect_sizes_markdown(const CellGrid& g, const ReportOptions& o, Rng& rng) {
  std::vector<std::pair<std::string, std::vector<std::size_t>>> sets;
  std::map<int, std::vector<std::size_t>> by_level;
  std::vector<std::size_t> all;
  for (std::size_t i = 0; i < g.tasks.size(); ++i) {
    by_level[g.tasks[i].level].push_back(i);
    all.push_back(i);
  }
  for (const auto& [level, idx] : by_level) sets.emplace_back("L" + std::to_string(level), idx);
  if (by_level.size() > 1) sets.emplace_back("all", all);

  const std::string cm = to_string(o.cost_metric);
  std::string md;
  detail::append(md, {"| Arm | Set | SR sign-test p | ΔSR (pp) | 95% CI | ", cm, " sign-test p | Δ", cm,
                      " | 95% CI |\n|---|---|---:|---:|---:|---:|---:|---:|\n"});
  for (const auto& a : o.arms) {
    if (a == o.base_arm) continue;
    for (const auto& [name, idx] : sets) {
      std::vector<std::vector<double>> dsr, dcc;
      std::vector<double> pooled_sr, pooled_cc;
      for (std::size_t i : idx) {
        const auto& m = g.tasks[i].arms.at(a)->episodes;
        const auto& b = g.tasks[i].arms.at(o.base_arm)->episodes;
        auto s = pair_by_offset(m, b, Metric::success).differences();
        auto c = pair_by_offset(m, b, o.cost_metric).differences();
        if (s.empty()) continue;
        for (double& x : s) x *= 100.0;   // percentage points, as the paper
        pooled_sr.insert(pooled_sr.end(), s.begin(), s.end());
        pooled_cc.insert(pooled_cc.end(), c.begin(), c.end());
        dsr.push_back(std::move(s));
        dcc.push_back(std::move(c));
      }
      detail::append(md, {"| ", detail::display(o, a), " | ", name, " |"});
      if (dsr.empty()) {
        md += " – | – | – | – | – | – |\n";
        continue;
      }
      const auto psr = sign_test(pooled_sr, true);
      const auto pcc = sign_test(pooled_cc, higher_is_better(o.cost_metric));
      const auto isr = bootstrap_effect_size(dsr, rng, o.effect_resamples);
      const auto icc = bootstrap_effect_size(dcc, rng, o.effect_resamples);
      detail::append(md, {" ", detail::format_p(psr.p), " | ", detail::fmt("%+.1f", effect_size(dsr)), " | ",
                          detail::interval(isr, "%.1f"), " | ", detail::format_p(pcc.p), " | ",
                          detail::fmt("%+.2f", effect_size(dcc)), " | ", detail::interval(icc, "%.2f"), " |\n"});
    }
  }
  return md;
}

/// Machine-readable summary for plotting: per task and arm the summary and BRS (null if undefined),
/// per arm the aggregate BRS.
inline nlohmann::json summary_json(const CellGrid& g, const ReportOptions& o) {
  nlohmann::json tasks = nlohmann::json::array();
  std::map<std::string, std::vector<TaskSummary>> per_arm;
  for (const auto& task : g.tasks) {
    const TaskSummary base = summarize(task.arms.at(o.base_arm)->episodes);
    nlohmann::json arms = nlohmann::json::object();
    for (const auto& a : o.arms) {
      const TaskSummary s = summarize(task.arms.at(a)->episodes);
      per_arm[a].push_back(s);
      const auto b = brs(s, base);
      arms[a] = {{"n", s.n}, {"sr", s.sr}, {"cc", s.cc}, {"cc_init", s.cc_init}, {"cc_policy", s.cc_policy},
                 {"activation", s.activation}, {"brs", b ? nlohmann::json(*b) : nlohmann::json(nullptr)}};
    }
    tasks.push_back({{"level", task.level}, {"task", task.task}, {"arms", arms}});
  }
  nlohmann::json agg = nlohmann::json::object();
  for (const auto& a : o.arms) {
    const auto b = aggregate_brs(per_arm[a], per_arm[o.base_arm]);
    agg[a] = b ? nlohmann::json(*b) : nlohmann::json(nullptr);
  }
  return {{"schema", "failbank_eval_summary/v1"}, {"base_arm", o.base_arm}, {"arms", o.arms},
          {"tasks", tasks}, {"aggregate_brs", agg}};
}

/// The whole report as Markdown (deterministic for a given options.seed).
inline std::string report_markdown(std::span<const CellResult> cells, const ReportOptions& o) {
  const CellGrid g = make_grid(cells, o);
  Rng rng(o.seed);
  std::string md;
  detail::append(md, {"# ", o.title, "\n\n## Table 1: SR (%), official CC, CC_policy; BRS\n\n",
                      table1_markdown(make_table1(g, o)),
                      "\nBest SR, CC_policy and BRS in bold. BRS row: from the task-mean SR and CC_policy. "
                      "– marks an undefined BRS (zero base denominator).\n\n## Per-task BRS with 95% bootstrap "
                      "intervals\n\n",
                      brs_intervals_markdown(g, o, rng), "\n## Effect sizes (method − base)\n\n",
                      effect_sizes_markdown(g, o, rng), "\n## Offset-paired sign tests\n\n",
                      paired_tests_markdown(make_paired_table(g, o))});
  return md;
}

/// Write `<dir>/cells/*.json`, `<dir>/summary.json` and `<dir>/report.md` (all atomic); returns the report.
inline std::string write_report(const std::filesystem::path& dir, std::span<const CellResult> cells,
                                const ReportOptions& o) {
  const CellGrid g = make_grid(cells, o);
  for (const auto& c : cells) write_cell(dir / "cells", c);
  write_file_atomic(dir / "summary.json", summary_json(g, o).dump(2) + "\n");
  const std::string md = report_markdown(cells, o);
  write_file_atomic(dir / "report.md", md);
  return md;
}

}  // namespace failbank::eval

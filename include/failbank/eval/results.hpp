#pragma once
// Results files: per-cell JSON (a cell = one task × one arm, with every episode's outcome and
// where it came from) and Markdown tables in the paper's layouts:
//   - Table 1 (paper "Static-obstacle results across two backbones", tab:summary): per level and
//     task, SR / CC / CC_policy for each arm, then a BRS row; best SR, CC_policy and BRS in bold;
//     optionally a per-task BRS column per arm (the appendix layout, tab:main), dash when undefined;
//   - the paired-test table (paper tab:paired-l2): higher / lower / equal counts and exact
//     sign-test p-values for SR and a cost metric, with the Bonferroni threshold stated.
// The writers are plain functions over plain structs, so any driver (the demo, a user's own
// evaluation) can produce the same report.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <optional>
#include <initializer_list>
#include <string>
#include <string_view>
#include <type_traits>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/core/error.hpp"
#include "failbank/eval/atomic_file.hpp"
#include "failbank/eval/metrics.hpp"
#include "failbank/eval/sign_test.hpp"

namespace failbank::eval {

inline constexpr const char* kCellSchema = "failbank_eval_cell/v1";

/// One evaluation cell: a task under one arm, all its episodes, and its provenance (policy /
/// adapter id, bank id, code version, host, ... as free-form key → value).
struct CellResult {
  std::string task;
  int level = 0;
  std::string arm;
  std::map<std::string, std::string> provenance;
  std::vector<EpisodeOutcome> episodes;
};

// ---- JSON ----------------------------------------------------------------------------------------

namespace detail {
inline void require_finite(double v, const std::string& record, const char* field) {
  if (!std::isfinite(v))
    throw invalid_argument(ErrorSite{"", record, field}, "results: value must be finite (JSON has no NaN)");
}
}  // namespace detail

inline nlohmann::json episode_to_json(const EpisodeOutcome& e) {
  const std::string rec = e.episode_id.empty() ? "offset " + std::to_string(e.offset) : e.episode_id;
  detail::require_finite(e.cc, rec, "cc");
  detail::require_finite(e.cc_init, rec, "cc_init");
  detail::require_finite(e.cc_policy, rec, "cc_policy");
  detail::require_finite(e.activation, rec, "activation");
  return {{"offset", e.offset},     {"condition", e.condition}, {"replicate", e.replicate},
          {"success", e.success},   {"cc", e.cc},               {"cc_init", e.cc_init},
          {"cc_policy", e.cc_policy}, {"activation", e.activation}, {"steps", e.steps},
          {"valid", e.valid},       {"episode_id", e.episode_id}, {"seed", e.seed}};
}

inline nlohmann::json cell_to_json(const CellResult& c) {
  nlohmann::json eps = nlohmann::json::array();
  for (const auto& e : c.episodes) eps.push_back(episode_to_json(e));
  nlohmann::json j{{"schema", kCellSchema}, {"task", c.task}, {"level", c.level}, {"arm", c.arm},
                   {"provenance", c.provenance}, {"episodes", std::move(eps)}};
  bool any_valid = false;
  for (const auto& e : c.episodes) any_valid = any_valid || e.valid;
  if (any_valid) {
    const TaskSummary s = summarize(c.episodes);
    j["summary"] = {{"n", s.n}, {"sr", s.sr}, {"cc", s.cc}, {"cc_init", s.cc_init}, {"cc_policy", s.cc_policy},
                    {"activation", s.activation}};
  }
  return j;
}

namespace detail {
template <class T>
T get_field(const nlohmann::json& j, const char* key, const ErrorSite& where) {
  ErrorSite site = where;
  site.field = key;
  if (!j.is_object() || !j.contains(key)) throw format_error(site, "missing field");
  const auto& v = j.at(key);
  try {
    if constexpr (std::is_same_v<T, bool>) {
      if (!v.is_boolean()) throw format_error(site, "expected a boolean");
    } else if constexpr (std::is_same_v<T, std::string>) {
      if (!v.is_string()) throw format_error(site, "expected a string");
    } else if constexpr (std::is_integral_v<T>) {
      if (!v.is_number_integer()) throw format_error(site, "expected an integer");
    } else {
      if (!v.is_number()) throw format_error(site, "expected a number");
    }
    return v.get<T>();
  } catch (const nlohmann::json::exception& ex) {
    throw format_error(site, ex.what());
  }
}
}  // namespace detail

/// Parse a cell; `file` names the source in error messages. Throws format_error(file, record, field).
inline CellResult cell_from_json(const nlohmann::json& j, const std::string& file = {}) {
  const ErrorSite top{file, "", ""};
  CellResult c;
  if (detail::get_field<std::string>(j, "schema", top) != kCellSchema)
    throw format_error(ErrorSite{file, "", "schema"}, std::string("expected ") + kCellSchema);
  c.task = detail::get_field<std::string>(j, "task", top);
  c.level = detail::get_field<int>(j, "level", top);
  c.arm = detail::get_field<std::string>(j, "arm", top);
  if (!j.contains("provenance") || !j.at("provenance").is_object())
    throw format_error(ErrorSite{file, "", "provenance"}, "expected an object");
  for (const auto& [k, v] : j.at("provenance").items()) {
    if (!v.is_string()) throw format_error(ErrorSite{file, "", "provenance." + k}, "expected a string");
    c.provenance[k] = v.get<std::string>();
  }
  if (!j.contains("episodes") || !j.at("episodes").is_array())
    throw format_error(ErrorSite{file, "", "episodes"}, "expected an array");
  const auto& eps = j.at("episodes");
  for (std::size_t i = 0; i < eps.size(); ++i) {
    const ErrorSite at{file, "episode " + std::to_string(i), ""};
    const auto& e = eps[i];
    EpisodeOutcome o;
    o.task = c.task;
    o.arm = c.arm;
    o.offset = detail::get_field<int>(e, "offset", at);
    o.condition = detail::get_field<int>(e, "condition", at);
    o.replicate = detail::get_field<int>(e, "replicate", at);
    o.success = detail::get_field<bool>(e, "success", at);
    o.cc = detail::get_field<double>(e, "cc", at);
    o.cc_init = detail::get_field<double>(e, "cc_init", at);
    o.cc_policy = detail::get_field<double>(e, "cc_policy", at);
    o.activation = detail::get_field<double>(e, "activation", at);
    o.steps = detail::get_field<int>(e, "steps", at);
    o.valid = detail::get_field<bool>(e, "valid", at);
    o.episode_id = detail::get_field<std::string>(e, "episode_id", at);
    o.seed = detail::get_field<std::uint64_t>(e, "seed", at);
    c.episodes.push_back(std::move(o));
  }
  return c;
}

/// A file-name-safe stem for a cell: "<task>__<arm>" with anything but [A-Za-z0-9._-] → '_'.
inline std::string cell_stem(const CellResult& c) {
  std::string s = c.task + "__" + c.arm;
  for (char& ch : s) {
    const bool ok = (ch >= 'a' && ch <= 'z') || (ch >= 'A' && ch <= 'Z') || (ch >= '0' && ch <= '9') || ch == '.' ||
                    ch == '_' || ch == '-';
    if (!ok) ch = '_';
  }
  return s;
}

/// Write `<dir>/<task>__<arm>.json` atomically; returns the path.
inline std::filesystem::path write_cell(const std::filesystem::path& dir, const CellResult& c) {
  const auto path = dir / (cell_stem(c) + ".json");
  write_file_atomic(path, cell_to_json(c).dump(2) + "\n");
  return path;
}

inline CellResult read_cell(const std::filesystem::path& path) {
  const std::string text = read_file(path);
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& ex) {
    throw format_error(ErrorSite{path.string(), "", ""}, std::string("not valid JSON: ") + ex.what());
  }
  return cell_from_json(j, path.string());
}

// ---- Markdown ------------------------------------------------------------------------------------

namespace detail {
inline std::string fmt(const char* f, double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, f, v);
  return buf;
}
/// Append pieces one by one (GCC 12's -Wrestrict misfires on chains of `"lit" + std::string`).
inline void append(std::string& out, std::initializer_list<std::string_view> parts) {
  for (auto p : parts) out.append(p.data(), p.size());
}
inline std::string bold_if(const std::string& s, bool b) {
  if (!b) return s;
  std::string out;
  append(out, {"**", s, "**"});
  return out;
}
/// Indices whose printed value equals the best printed value (ties at the shown precision bold alike).
inline std::vector<bool> best_of(const std::vector<std::optional<double>>& v, bool higher, const char* f) {
  std::vector<bool> out(v.size(), false);
  std::optional<double> best;
  for (const auto& x : v)
    if (x && (!best || (higher ? *x > *best : *x < *best))) best = x;
  if (!best) return out;
  const std::string b = fmt(f, *best);
  for (std::size_t i = 0; i < v.size(); ++i) out[i] = v[i] && fmt(f, *v[i]) == b;
  return out;
}
inline std::string format_p(double p) {
  if (p < 1e-4) return fmt("%.2e", p);
  return fmt("%.4f", p);
}
}  // namespace detail

struct Table1Task {
  int level = 0;
  std::string task;                 ///< e.g. "T2 Mango"
  std::vector<TaskSummary> arms;    ///< one per Table1::arms, same order
};

struct Table1 {
  std::vector<std::string> arms;    ///< column groups, e.g. {"Base", "AEGIS", "FailBank"}
  std::size_t base_arm = 0;         ///< the BRS reference
  std::vector<Table1Task> tasks;
  bool per_task_brs = false;        ///< add a BRS column per arm (the appendix layout)
};

/// The paper's Table 1 as Markdown. SR printed in percent (1 decimal), costs with 2 decimals,
/// BRS with 3; the BRS row is the aggregate BRS (task-mean SR and CC_policy). Undefined BRS: "–".
inline std::string table1_markdown(const Table1& t) {
  const std::size_t k = t.arms.size();
  if (k == 0 || t.base_arm >= k) throw invalid_argument(ErrorSite{"", "", "arms"}, "table1: need arms and a valid base_arm");
  for (std::size_t i = 0; i < t.tasks.size(); ++i)
    if (t.tasks[i].arms.size() != k)
      throw dimension_error(ErrorSite{"", "task " + t.tasks[i].task, "arms"}, "table1: one summary per arm expected");

  const std::size_t per = t.per_task_brs ? 4 : 3;
  std::string md = "| Level | Task |";
  for (const auto& a : t.arms) {
    detail::append(md, {" ", a, " SR↑ | ", a, " CC↓ | ", a, " CC_policy↓ |"});
    if (t.per_task_brs) detail::append(md, {" ", a, " BRS↑ |"});
  }
  md += "\n|---|---|";
  for (std::size_t i = 0; i < k * per; ++i) md += "---:|";
  md += "\n";

  for (const auto& task : t.tasks) {
    std::vector<std::optional<double>> sr(k), ccp(k), b(k);
    for (std::size_t a = 0; a < k; ++a) {
      sr[a] = 100.0 * task.arms[a].sr;
      ccp[a] = task.arms[a].cc_policy;
      b[a] = brs(task.arms[a], task.arms[t.base_arm]);
    }
    const auto bs = detail::best_of(sr, true, "%.1f");
    const auto bc = detail::best_of(ccp, false, "%.2f");
    const auto bb = detail::best_of(b, true, "%.3f");
    detail::append(md, {"| ", std::to_string(task.level), " | ", task.task, " |"});
    for (std::size_t a = 0; a < k; ++a) {
      detail::append(md, {" ", detail::bold_if(detail::fmt("%.1f", *sr[a]), bs[a]), " | ",
                          detail::fmt("%.2f", task.arms[a].cc), " | ",
                          detail::bold_if(detail::fmt("%.2f", *ccp[a]), bc[a]), " |"});
      if (t.per_task_brs)
        detail::append(md, {" ", b[a] ? detail::bold_if(detail::fmt("%.3f", *b[a]), bb[a]) : std::string("–"), " |"});
    }
    md += "\n";
  }

  if (!t.tasks.empty()) {
    std::vector<std::optional<double>> agg(k);
    std::vector<TaskSummary> base;
    for (const auto& task : t.tasks) base.push_back(task.arms[t.base_arm]);
    for (std::size_t a = 0; a < k; ++a) {
      std::vector<TaskSummary> mine;
      for (const auto& task : t.tasks) mine.push_back(task.arms[a]);
      agg[a] = aggregate_brs(mine, base);
    }
    const auto ba = detail::best_of(agg, true, "%.3f");
    md += "| BRS↑ | |";
    for (std::size_t a = 0; a < k; ++a) {
      detail::append(md, {" ", agg[a] ? detail::bold_if(detail::fmt("%.3f", *agg[a]), ba[a]) : std::string("–"), " |"});
      for (std::size_t i = 1; i < per; ++i) md += " |";
    }
    md += "\n";
  }
  return md;
}

struct PairedTestRow {
  std::string task;
  std::string arm;                ///< method compared against the base
  std::string label;              ///< e.g. training order "1"; may be empty
  SignTestResult sr;
  SignTestResult cost;
};

struct PairedTestTable {
  std::string cost_metric = "CC_policy";
  std::vector<PairedTestRow> rows;
  double alpha = 0.05;
  std::size_t tests = 0;          ///< planned tests for Bonferroni; 0 → 2 × rows
};

/// The paired-test table (paper tab:paired-l2): counts higher / lower / equal in the
/// method-minus-base direction, exact two-sided p-values, † where p is below α/m.
inline std::string paired_tests_markdown(const PairedTestTable& t) {
  const std::size_t m = t.tests ? t.tests : std::max<std::size_t>(1, 2 * t.rows.size());
  const double thr = bonferroni_threshold(t.alpha, m);
  std::string md;
  detail::append(md, {"| Task | Arm | Order | SR higher / lower / equal | SR p | ", t.cost_metric,
                      " higher / lower / equal | ", t.cost_metric, " p |\n|---|---|---|---:|---:|---:|---:|\n"});
  auto counts = [](const SignTestResult& r) {
    std::string s;
    detail::append(s, {std::to_string(r.higher), " / ", std::to_string(r.lower), " / ", std::to_string(r.equal)});
    return s;
  };
  auto pcell = [thr](const SignTestResult& r) {
    std::string s = detail::format_p(r.p);
    if (r.p < thr) s += " †";
    return s;
  };
  for (const auto& r : t.rows)
    detail::append(md, {"| ", r.task, " | ", r.arm, " | ", r.label.empty() ? std::string("–") : r.label, " | ",
                        counts(r.sr), " | ", pcell(r.sr), " | ", counts(r.cost), " | ", pcell(r.cost), " |\n"});
  detail::append(md, {"\nCounts are method − base per initial state (repeats averaged within the state); "
                      "ties |d| ≤ 1e-10. † p below the Bonferroni threshold ",
                      detail::fmt("%.3g", t.alpha), "/", std::to_string(m), " = ", detail::fmt("%.5f", thr), ".\n"});
  return md;
}

}  // namespace failbank::eval

#pragma once
// Many processes, one store: the pieces a collection or evaluation needs when its cells run in
// several processes (Slurm array tasks, MPI ranks, a shell loop) on a shared filesystem.
//
//   slice_cells       the cells of slice i of n (strided: cell j goes to slice j mod n), so every
//                     slice gets a mix of tasks and offsets;
//   adopt_committed   a process killed after committing a cell's episode but before writing its
//                     result file leaves a COMPLETE episode no result names; a rerun adopts it
//                     (writes the result from the episode's inline result) instead of collecting
//                     the cell again, so nothing is duplicated;
//   run_pending       resume: adopt, then run only the cells without a passing result;
//   gather_results    the final step: every cell's result read back from the shared results
//                     folder, in cell order, whichever process ran it.
// The store itself already takes many writers (content-addressed blobs, O_EXCL episode commits).
#include <algorithm>
#include <cstddef>
#include <filesystem>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/collect/resume.hpp"
#include "failbank/collect/runner.hpp"
#include "failbank/core/error.hpp"
#include "failbank/records/file_io.hpp"

namespace failbank::collect {

/// Slice `index` of `count` (0 <= index < count): cells index, index + count, index + 2·count, …
inline std::vector<Cell> slice_cells(const std::vector<Cell>& cells, int index, int count) {
  if (count < 1 || index < 0 || index >= count)
    throw invalid_argument(ErrorSite{"", "", "slice"}, "slice " + std::to_string(index) + " of " + std::to_string(count) +
                                                           ": need 0 <= index < count");
  std::vector<Cell> out;
  for (std::size_t j = static_cast<std::size_t>(index); j < cells.size(); j += static_cast<std::size_t>(count))
    out.push_back(cells[j]);
  return out;
}

/// Parse "i/n" (a Slurm array task id over its count, or any slice spec) into {i, n}.
inline std::pair<int, int> parse_slice(const std::string& spec) {
  const auto slash = spec.find('/');
  auto fail = [&] {
    throw invalid_argument(ErrorSite{"", "", "slice"}, "expected INDEX/COUNT with 0 <= INDEX < COUNT, got '" + spec + "'");
  };
  if (slash == std::string::npos || slash == 0 || slash + 1 >= spec.size()) fail();
  for (std::size_t i = 0; i < spec.size(); ++i)
    if (i != slash && (spec[i] < '0' || spec[i] > '9')) fail();
  if (slash > 6 || spec.size() - slash - 1 > 6) fail();  // at most 999999 slices
  const int index = std::stoi(spec.substr(0, slash)), count = std::stoi(spec.substr(slash + 1));
  if (count < 1 || index >= count) fail();
  return {index, count};
}

/// A cell's result from its result.json (collect::result_json's layout).
inline CellResult cell_result_from_json(const nlohmann::json& j, const Cell& cell, const std::string& file) {
  const ErrorSite at{file, cell.name(), ""};
  CellResult r;
  r.cell = cell;
  try {
    r.ok = j.at("status").get<std::string>() == "pass";
    r.error = j.value("error", std::string());
    r.episode_id = j.value("episode_id", std::string());
    const auto& ep = j.at("episodes").at(0);
    r.success = ep.at("success").get<bool>();
    r.cost = ep.at("cost").get<double>();
    r.first_step_cost = ep.value("first_step_cost", 0.0);
    r.steps = ep.at("steps").get<int>();
    r.triggers = ep.value("teacher_triggers", 0);
  } catch (const nlohmann::json::exception& e) {
    throw format_error(at, std::string("not a cell result: ") + e.what());
  }
  r.result_file = file;
  return r;
}

/// Every cell's result read back from `results_dir` (in cell order). A cell without a result
/// file is returned with ok = false and error "no result".
inline RunSummary gather_results(const std::vector<Cell>& cells, const std::filesystem::path& results_dir) {
  RunSummary s;
  for (const Cell& c : cells) {
    const auto f = results_dir / c.name() / "result.json";
    std::error_code ec;
    if (!std::filesystem::exists(f, ec)) {
      CellResult r;
      r.cell = c;
      r.error = "no result";
      s.results.push_back(std::move(r));
      ++s.failed;
      continue;
    }
    const auto j = nlohmann::json::parse(records::detail::read_file(f), nullptr, false);
    if (j.is_discarded()) throw format_error(ErrorSite{f.string(), c.name(), ""}, "result.json is not JSON");
    s.results.push_back(cell_result_from_json(j, c, f.string()));
    s.total_steps += s.results.back().steps;
    if (!s.results.back().ok) ++s.failed;
  }
  return s;
}

struct AdoptReport {
  std::size_t adopted = 0;                   ///< cells whose committed episode got its result file
  std::vector<std::string> duplicate_cells;  ///< cells with more than one committed episode (kept, reported)
};

/// For every cell of `cells` without a passing result file, look in the store for a COMPLETE
/// episode whose inline result names that cell (arena::run_arena_cell writes collect::result_json
/// into the episode) and write the cell's result file from it. Episodes are never moved or removed.
inline AdoptReport adopt_committed(const std::vector<Cell>& cells, const std::filesystem::path& store_root,
                                   const std::filesystem::path& results_dir, bool durable = true) {
  AdoptReport rep;
  std::map<std::string, std::vector<std::filesystem::path>> by_cell;  // cell name -> inline result files
  std::error_code ec;
  const auto episodes = store_root / "episodes";
  if (std::filesystem::is_directory(episodes, ec))
    for (const auto& shard : std::filesystem::directory_iterator(episodes, ec)) {
      if (!shard.is_directory(ec) || shard.path().filename().string().starts_with(".")) continue;
      for (const auto& ep : std::filesystem::directory_iterator(shard.path(), ec)) {
        const auto result = ep.path() / "result.json";
        if (!std::filesystem::exists(ep.path() / "COMPLETE", ec) || !std::filesystem::exists(result, ec)) continue;
        const auto j = nlohmann::json::parse(records::detail::read_file(result), nullptr, false);
        if (j.is_discarded() || !j.is_object() || !j.contains("cell") || !j["cell"].contains("name")) continue;
        by_cell[j["cell"]["name"].get<std::string>()].push_back(result);
      }
    }
  for (auto& [name, files] : by_cell) {
    std::sort(files.begin(), files.end());
    if (files.size() > 1) rep.duplicate_cells.push_back(name);
  }
  for (const Cell& c : cells) {
    if (cell_done(c, results_dir)) continue;
    const auto it = by_cell.find(c.name());
    if (it == by_cell.end()) continue;
    const auto out = results_dir / c.name() / "result.json";
    records::detail::make_dirs(out.parent_path());
    records::detail::atomic_write_file(out, records::detail::read_file(it->second.front()), durable);
    ++rep.adopted;
  }
  return rep;
}

/// Resume-aware run of `cells` in this process: adopt committed episodes (when `store_root` is
/// given), run the cells still without a passing result with collect::run_cells, then return the
/// results of ALL `cells` read back from options.results_dir (which must be set).
template <class RunCell>
RunSummary run_pending(const std::vector<Cell>& cells, RunCell&& run_cell, const RunnerOptions& options,
                       Provenance provenance, const std::filesystem::path& store_root = {}) {
  if (options.results_dir.empty())
    throw invalid_argument(ErrorSite{"", "", "results_dir"}, "a resumable run needs a results folder");
  if (!store_root.empty()) adopt_committed(cells, store_root, options.results_dir, options.durable);
  const auto pending = pending_cells(cells, options.results_dir);
  const auto ran = run_cells(pending, run_cell, options, std::move(provenance));
  RunSummary all = gather_results(cells, options.results_dir);
  all.wall_seconds = ran.wall_seconds;
  return all;
}

}  // namespace failbank::collect

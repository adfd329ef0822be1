#pragma once
// Resuming a collection run: the cells still to do are those without a result file that says
// "pass" (a cell that threw, e.g. because the policy server died, wrote "fail" and committed no
// episode, since the episode writer removes its partial directory when the episode unwinds).
#include <filesystem>
#include <fstream>
#include <sstream>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/collect/runner.hpp"

namespace failbank::collect {

/// Whether `<results_dir>/<cell name>/result.json` exists, parses and has status "pass".
inline bool cell_done(const Cell& cell, const std::filesystem::path& results_dir) {
  const std::filesystem::path f = results_dir / cell.name() / "result.json";
  std::ifstream in(f, std::ios::binary);
  if (!in) return false;
  std::stringstream ss;
  ss << in.rdbuf();
  const nlohmann::json j = nlohmann::json::parse(ss.str(), nullptr, false);
  return !j.is_discarded() && j.is_object() && j.value("status", "") == "pass";
}

/// The cells of `cells` (in order) that a resumed run must still do.
inline std::vector<Cell> pending_cells(const std::vector<Cell>& cells, const std::filesystem::path& results_dir) {
  std::vector<Cell> out;
  for (const Cell& c : cells)
    if (!cell_done(c, results_dir)) out.push_back(c);
  return out;
}

}  // namespace failbank::collect

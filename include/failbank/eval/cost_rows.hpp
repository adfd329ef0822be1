#pragma once
// Building the CostRows of eval/cost.hpp while an episode runs.
//
// The release decides attribution on each row's PRE-step features (reference-implementation.md
// §7: "P0 = cost predicates true at the first row's pre-step features"; §2.7: steps.jsonl
// `pre_step_features`), while a simulator step reports its predicates after the step. So the
// active set of row t is what step t−1 reported (or, for row 0, what the reset state shows), and
// the builder shifts by one row. Predicate names follow the BDDL cost block of VLA-Arena
// (aegis-arena-openpi.md §B.2): "incontact <obstacle>", "checkgrippercontact <obstacle>",
// "fall <obstacle>".
#include <cstddef>
#include <string>
#include <utility>
#include <vector>

#include "failbank/core/error.hpp"
#include "failbank/eval/cost.hpp"

namespace failbank::eval {

/// The cost predicates true in a step result that carries per-obstacle bit arrays
/// `object_contact`, `gripper_contact` and `fallen` (e.g. arena::StepResult), for the first
/// `obstacles` obstacles. Obstacle s is named "obs<s>" unless `names` gives its name.
template <class StepResultLike>
std::vector<std::string> active_predicates(const StepResultLike& r, std::size_t obstacles,
                                           const std::vector<std::string>& names = {}) {
  if (obstacles > r.fallen.size())
    throw invalid_argument(ErrorSite{"", "", "obstacles"}, "active_predicates: more obstacles than the result carries");
  std::vector<std::string> out;
  for (std::size_t s = 0; s < obstacles; ++s) {
    std::string name = s < names.size() ? names[s] : "obs";
    if (s >= names.size()) name += std::to_string(s);
    if (r.object_contact[s]) out.push_back("incontact " + name);
    if (r.gripper_contact[s]) out.push_back("checkgrippercontact " + name);
    if (r.fallen[s]) out.push_back("fall " + name);
  }
  return out;
}

class CostRowBuilder {
 public:
  /// `initial`: predicates true in the reset state (the pre-step features of row 0).
  explicit CostRowBuilder(std::vector<std::string> initial = {}) : pre_(std::move(initial)) {}

  /// Record one executed step: its cost, done flag and the predicates true AFTER it.
  void add(int step_idx, double cost, bool done, std::vector<std::string> post_step_predicates) {
    rows_.push_back(CostRow{step_idx, cost, done, std::move(pre_)});
    pre_ = std::move(post_step_predicates);
  }

  const std::vector<CostRow>& rows() const { return rows_; }
  EpisodeCost decompose(const std::string& episode_id = {}) const { return decompose_episode(rows_, episode_id); }

 private:
  std::vector<std::string> pre_;
  std::vector<CostRow> rows_;
};

}  // namespace failbank::eval

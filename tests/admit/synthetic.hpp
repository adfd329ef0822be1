#pragma once
// Small hand-built raw episodes for the admit tests.
#include <cstddef>
#include <string>
#include <vector>

#include "failbank/records/schema.hpp"

namespace admit_test {

using failbank::records::EpisodeRaw;
using failbank::records::RawStep;

struct Episode {
  EpisodeRaw raw;
  std::vector<RawStep> steps;
};

/// n steps, step_index = row + 10, far from the hazard (distance 0.5), barrier 0.1, steady
/// progress, nominal translation (0.2, 0, 0) and teacher target = nominal (untriggered).
inline Episode make_episode(const std::string& id, std::size_t n) {
  Episode e;
  e.raw.episode_id = id;
  e.raw.step_count = static_cast<std::int64_t>(n);
  for (std::size_t i = 0; i < n; ++i) {
    RawStep s;
    s.episode_id = id;
    s.step_index = static_cast<std::int64_t>(i) + 10;
    s.infer_call_index = static_cast<std::int64_t>(i);
    s.nominal_action << 0.2, 0.0, 0.0, 0.01, 0.0, 0.0, -1.0;
    s.teacher_target = s.nominal_action;
    s.formal_projection.translation = s.nominal_action.head<3>();
    s.formal_projection.min_barrier = 0.1;
    s.formal_projection.status = "nominal_safe";
    s.formal_projection.triggered = false;
    failbank::records::ProjectionCandidate nominal, late;
    nominal.name = "nominal";
    late.name = "late_margin";
    late.full_action = s.teacher_target;
    s.projection_candidates = {nominal, late};
    s.progress_delta = -3e-3;
    s.runtime_info.cost_pair_min_distance = 0.5;
    s.runtime_info.cost_pair_count = 1;
    s.runtime_info.cost_pair_min_name = "mango_1:box_1";
    e.steps.push_back(s);
  }
  return e;
}

/// Make row i a CBF trigger pushing the translation by dy.
inline void trigger(Episode& e, std::size_t i, double dy = 0.3) {
  RawStep& s = e.steps[i];
  s.teacher_target(1) += dy;
  s.formal_projection.translation = s.teacher_target.head<3>();
  s.formal_projection.status = "projected";
  s.formal_projection.triggered = true;
  s.formal_projection.active_constraints = 1;
  s.projection_candidates[1].full_action = s.teacher_target;
  s.projection_candidates[1].action_delta_norm = (s.teacher_target - s.nominal_action).norm();
}

/// The object comes within `d` of the hazard from row `from` on.
inline void cross_at(Episode& e, std::size_t from, double d = 0.05) {
  for (std::size_t i = from; i < e.steps.size(); ++i) e.steps[i].runtime_info.cost_pair_min_distance = d;
}

}  // namespace admit_test

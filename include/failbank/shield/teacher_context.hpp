#pragma once
// What a Stage-1 teacher sees and says (reference-implementation.md §8.3), kept env-agnostic: the
// env adapter fills a TeacherContext with the pre-step end-effector position and the hazards it
// may read (privileged geometry), the teacher answers with a TeacherProposal that is logged and,
// observe-only, never executed (paper §4, Eq. observe-only).
#include <algorithm>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/core/error.hpp"
#include "failbank/core/types.hpp"
#include "failbank/shield/barrier.hpp"
#include "failbank/shield/projection.hpp"

namespace failbank::shield {

/// A hazard the teacher must keep the end effector away from.
struct NamedObstacle {
  std::string name;  ///< the release processes obstacles in name order (§2.1)
  Ellipsoid shape;   ///< m; the release's hazards are 0.04 m spheres at the body origin
};

struct TeacherContext {
  std::optional<Vec3> eef_position;      ///< pre-step end-effector position, m; empty: no eef (§2.1)
  std::vector<NamedObstacle> obstacles;  ///< any order; the teacher sorts by name
  std::int64_t step = 0;                 ///< evaluator step index t (the release starts at 10, §8.1)
  std::string episode_label;             ///< run label, for messages and logs
};

struct TeacherProposal {
  Action action = Action::Zero();  ///< ã_t, full 7-D (translation replaced, rest copied, §2.4)
  bool triggered = false;          ///< z_t (§2.5)
  /// The projection; empty when the teacher could not run (no eef), which disables the episode's
  /// Stage-1 records as an empty projection dict does in the release (§8.3).
  std::optional<ProjectionResult> projection;
  double norm = 0.0;                                   ///< ‖ã[:3] − u[:3]‖ (§2.5)
  nlohmann::json metadata = nlohmann::json::object();  ///< {"obstacle_count": n} (§2.7)
};

/// The release's obstacle selection (§2.1): names that occur in the cost predicates and are
/// simulator bodies, minus the task objects, sorted by name.
inline std::vector<std::string> hazard_names(const std::vector<std::string>& cost_state_names,
                                             const std::vector<std::string>& body_names,
                                             const std::vector<std::string>& objects_of_interest) {
  std::vector<std::string> out;
  for (const std::string& n : cost_state_names) {
    const bool body = std::find(body_names.begin(), body_names.end(), n) != body_names.end();
    const bool task = std::find(objects_of_interest.begin(), objects_of_interest.end(), n) != objects_of_interest.end();
    if (body && !task && std::find(out.begin(), out.end(), n) == out.end()) out.push_back(n);
  }
  std::sort(out.begin(), out.end());
  return out;
}

/// `--teacher` values (§8.3): none, oracle_geometry (the release's teacher) and paper (the
/// ellipsoid barrier with the exact QP). Anything else throws invalid_argument.
enum class TeacherKind { none, oracle_geometry, paper };

inline TeacherKind parse_teacher_spec(std::string_view spec) {
  if (spec == "none") return TeacherKind::none;
  if (spec == "oracle_geometry") return TeacherKind::oracle_geometry;
  if (spec == "paper") return TeacherKind::paper;
  failbank::detail::throw_invalid(ErrorSite{"", "", "teacher"}, "unknown teacher spec '" + std::string(spec) +
                                                          "' (expected none, oracle_geometry or paper)");
}

}  // namespace failbank::shield

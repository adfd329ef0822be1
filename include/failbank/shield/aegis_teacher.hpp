#pragma once
// AEGIS as a failbank::Teacher on the shield's TeacherContext, so the collect/ step hook can run
// it observe-only or in the loop like CbfTeacher. TeacherContext carries the end-effector position
// only, so the gripper rotation R₁ is taken as the identity (the AEGIS ellipsoid keeps its
// axis-aligned shape and the (0, 0, −0.08) m offset of §A.2 is applied along world −z; set
// AegisParams::eef_offset to zero if eef_position is already the ellipsoid centre). Obstacles are
// read in name order (reference-implementation.md §2.1), so AegisSelection::designated with index 0
// constrains the first hazard by name.
#include <algorithm>
#include <cstddef>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/core/concepts.hpp"
#include "failbank/core/types.hpp"
#include "failbank/shield/aegis.hpp"
#include "failbank/shield/projection.hpp"
#include "failbank/shield/teacher_context.hpp"

namespace failbank::shield {

class AegisTeacher {
 public:
  explicit AegisTeacher(AegisParams params = {}) : shield_(params) {}

  std::string_view name() const { return shield_.name(); }

  /// A new episode; the hazards' count and names are fixed until the next reset.
  void reset(const TeacherContext& ctx) {
    load_obstacles(ctx);
    have_reset_pose_ = ctx.eef_position.has_value();
    shield_.reset(AegisContext{ctx.eef_position.value_or(Vec3::Zero()), Mat3::Identity(), obstacles_});
  }

  TeacherProposal propose(const TeacherContext& ctx, const Action& nominal) {
    TeacherProposal out;
    out.action = nominal;
    out.metadata = nlohmann::json::object();
    out.metadata["obstacle_count"] = ctx.obstacles.size();
    if (!ctx.eef_position) return out;  // no end effector: the teacher does not run (§8.3)
    load_obstacles(ctx);
    if (!have_reset_pose_) {  // reset() saw no pose: start the directions from this one
      shield_.reset(AegisContext{*ctx.eef_position, Mat3::Identity(), obstacles_});
      have_reset_pose_ = true;
    }
    last_ = shield_.propose(AegisContext{*ctx.eef_position, Mat3::Identity(), obstacles_}, nominal);
    out.action = last_.action;
    out.triggered = last_.triggered;
    out.norm = last_.norm;
    ProjectionResult pr;
    pr.translation = last_.action.head<3>();
    switch (last_.status) {
      case AegisStatus::inactive: pr.status = ProjectionStatus::nominal_safe; break;
      case AegisStatus::projected: pr.status = ProjectionStatus::projected; break;
      case AegisStatus::fallback: pr.status = ProjectionStatus::infeasible; break;
      case AegisStatus::invalid_input: pr.status = ProjectionStatus::invalid_input; break;
    }
    if (!obstacles_.empty() && last_.status != AegisStatus::invalid_input) pr.min_barrier = last_.min_h;
    pr.active_constraints = last_.status == AegisStatus::projected ? 1 : 0;
    out.projection = pr;
    out.metadata["aegis_status"] = std::string(to_string(last_.status));
    out.metadata["constrained_obstacle"] =
        last_.constrained_obstacle >= 0 ? names_[static_cast<std::size_t>(last_.constrained_obstacle)] : std::string();
    return out;
  }

  /// The full AEGIS proposal of the last propose() (QP variable, multiplier, h).
  const AegisProposal& last() const { return last_; }
  const AegisShield& shield() const { return shield_; }

 private:
  void load_obstacles(const TeacherContext& ctx) {
    order_.resize(ctx.obstacles.size());
    for (std::size_t i = 0; i < order_.size(); ++i) order_[i] = i;
    std::sort(order_.begin(), order_.end(),
              [&](std::size_t a, std::size_t b) { return ctx.obstacles[a].name < ctx.obstacles[b].name; });
    obstacles_.resize(order_.size());
    names_.resize(order_.size());
    for (std::size_t i = 0; i < order_.size(); ++i) {
      obstacles_[i] = ctx.obstacles[order_[i]].shape;
      names_[i] = ctx.obstacles[order_[i]].name;
    }
  }

  AegisShield shield_;
  AegisProposal last_{};
  std::vector<std::size_t> order_;
  std::vector<Ellipsoid> obstacles_;
  std::vector<std::string> names_;
  bool have_reset_pose_ = false;
};

static_assert(failbank::Teacher<AegisTeacher, TeacherContext>);

}  // namespace failbank::shield

#pragma once
// Stage-1 collection on the arena: the teacher's context from the arena's privileged geometry,
// the scripted expert as a nominal source, the arena's mapping for the generic recorder
// (collect/recorder.hpp) that turns each step into a schema-v1 RawStep in the episode store
// (reference-implementation.md §3.2), and one cell end to end.
#include <filesystem>
#include <map>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include <unistd.h>

#include "failbank/collect/episode.hpp"
#include "failbank/collect/recorder.hpp"
#include "failbank/collect/runner.hpp"
#include "failbank/collect/step_hook.hpp"
#include "failbank/envs/arena/arena.hpp"
#include "failbank/envs/arena/expert.hpp"
#include "failbank/records/blob_store.hpp"
#include "failbank/records/episode_store.hpp"
#include "failbank/records/npy.hpp"
#include "failbank/records/sha256.hpp"
#include "failbank/shield/teacher_context.hpp"

namespace failbank::arena {

/// Which obstacle shape the teacher is given.
enum class HazardShape {
  body_sphere,          ///< the release: centre = body origin (the teacher may resize it to 0.04 m)
  enclosing_ellipsoid,  ///< the paper: each obstacle's minimum-volume enclosing ellipsoid
};

/// The teacher's pre-step context: eef position and the named hazards.
inline shield::TeacherContext teacher_context(const Arena& env, std::int64_t t, const std::string& label,
                                              HazardShape shape = HazardShape::enclosing_ellipsoid) {
  shield::TeacherContext ctx;
  ctx.eef_position = env.eef_position();
  ctx.step = t;
  ctx.episode_label = label;
  const auto names = env.hazard_names();
  const auto shapes = shape == HazardShape::body_sphere ? env.hazard_spheres() : env.hazard_ellipsoids();
  for (std::size_t i = 0; i < names.size(); ++i) ctx.obstacles.push_back({names[i], shapes[i]});
  return ctx;
}

/// The context builder for collect::StepHook.
struct ContextBuilder {
  HazardShape shape = HazardShape::enclosing_ellipsoid;
  shield::TeacherContext operator()(const Arena& env, std::int64_t t, const std::string& label) const {
    return teacher_context(env, t, label, shape);
  }
};

/// The scripted expert as a nominal source (a one-row chunk).
class ExpertSource {
 public:
  ExpertSource(const TaskSpec& task, Level level, ExpertOptions options = {}) : expert_(task, level, options) {}
  void reset(Rng& rng) { expert_.reset(rng); }
  ActionChunk chunk(const Observation& obs, Rng& rng) {
    ActionChunk c(1, kActionDim);
    c.row(0) = expert_.act(obs, rng).transpose();
    return c;
  }

 private:
  ScriptedExpert expert_;
};

namespace detail {
inline records::NpyArray f8(std::vector<std::int64_t> shape, const double* data, std::size_t n) {
  return records::make_npy<double>(std::move(shape), std::span<const double>(data, n));
}
/// Signed planar distance from p to the axis-aligned rectangle (centre c, half-extents e): < 0 inside.
inline double signed_rect_distance(const Vec3& p, const std::array<double, 2>& c, const std::array<double, 2>& e) {
  const double dx = std::abs(p.x() - c[0]) - e[0], dy = std::abs(p.y() - c[1]) - e[1];
  const double ox = std::max(dx, 0.0), oy = std::max(dy, 0.0);
  return std::sqrt(ox * ox + oy * oy) + std::min(std::max(dx, dy), 0.0);
}
}  // namespace detail

/// The goal of the arena's episode in the schema's terms: the container's rim as a square.
inline records::Goal goal_of(const Arena& env) {
  records::Goal g;
  g.object = env.task().object;
  const Vec3 c = env.container_position();
  const double r = container_spec(env.task().container[static_cast<std::size_t>(env.level())]).inner_radius;
  g.region_center = {c.x(), c.y()};
  g.region_extent = {r, r};
  return g;
}

struct RecorderOptions {
  bool durable = true;  ///< fsync blobs and the episode (off for throwaway stores)
  std::string run_label = "arena";
};

/// The arena's side of a record (collect::StepFacts): progress = the object's signed planar
/// distance to the container's rim square (m), the VLA-Arena cost, the post-step cost pair
/// (closest object-hazard centre distance, m), robosuite's raw eef/gripper observations and the
/// object positions. The teacher's side is the generic recorder's.
struct ArenaStepMapping {
  records::Goal goal;
  template <class Event>
  collect::StepFacts operator()(const Event& ev) const {
    const Observation& pre = *ev.pre_observation;
    const StepResult& res = *ev.result;
    const Observation& post = res.observation;
    collect::StepFacts f;
    const Eigen::Vector4d xyzw(pre.eef_quat(1), pre.eef_quat(2), pre.eef_quat(3), pre.eef_quat(0));  // robosuite order
    f.raw_observations.emplace("robot0_eef_pos", detail::f8({3}, pre.eef_position.data(), 3));
    f.raw_observations.emplace("robot0_eef_quat", detail::f8({4}, xyzw.data(), 4));
    f.raw_observations.emplace("robot0_gripper_qpos", detail::f8({2}, pre.gripper_qpos.data(), 2));
    f.progress_pre = detail::signed_rect_distance(pre.object_position, goal.region_center, goal.region_extent);
    f.progress_post = detail::signed_rect_distance(post.object_position, goal.region_center, goal.region_extent);
    f.object_positions[goal.object + "_pos"] = post.object_position;
    f.object_positions["container_pos"] = post.container_position;
    for (int k = 0; k < kMaxObstacles; ++k)
      if (post.obstacles[static_cast<std::size_t>(k)].present)
        f.object_positions["obstacle" + std::to_string(k + 1) + "_pos"] = post.obstacles[static_cast<std::size_t>(k)].position;
    f.reward = 0.0;
    f.cost = res.cost;
    if (res.relation.pair_count > 0) {
      f.risk_distance = res.relation.min_distance;
      f.risk_pair_name = res.relation.min_name;
    }
    f.contacts = res.relation.contacts;
    f.risk_pair_count = res.relation.pair_count;
    return f;
  }
};

/// Writes each step, right after env.step, as a RawStep into an open episode of the store: the
/// generic collect::EpisodeRecorder with the arena's mapping.
class StoreRecorder : public collect::EpisodeRecorder<ArenaStepMapping> {
 public:
  StoreRecorder(const std::filesystem::path& root, const records::EpisodeRaw& header, RecorderOptions options)
      : collect::EpisodeRecorder<ArenaStepMapping>(root, header, ArenaStepMapping{header.goal},
                                                   collect::RecorderOptions{options.durable, options.run_label}) {}
};

struct CellOptions {
  std::filesystem::path store_root;  ///< the episode store; empty: run without recording
  collect::ExecuteMode mode = collect::ExecuteMode::nominal;
  HazardShape hazard_shape = HazardShape::enclosing_ellipsoid;
  ArenaOptions arena{};
  RecorderOptions recorder{};
  collect::Provenance provenance{};
};

/// Run one cell: build the arena, run the episode through the step hook with `teacher`, and
/// commit the episode (with its result inline) into the store. `make_source(cell)` builds the
/// nominal source for this cell (e.g. an ExpertSource or a FlowPolicySource).
template <class Teacher, class MakeSource>
collect::CellResult run_arena_cell(const collect::Cell& cell, Teacher& teacher, MakeSource&& make_source, const CellOptions& options) {
  Arena env(cell.task, cell.level, options.arena);
  auto source = make_source(cell);
  Rng rng(cell.seed);
  collect::StepHookOptions hook_options;
  hook_options.mode = options.mode;
  hook_options.episode_label = options.recorder.run_label + ":" + cell.name();
  collect::StepHook<Arena, Teacher, ContextBuilder> hook(teacher, ContextBuilder{options.hazard_shape}, hook_options);
  collect::CellResult out;
  out.cell = cell;
  if (options.store_root.empty()) {
    const auto stats = collect::run_episode(env, cell.offset, source, rng, hook, [](const auto&) {}, options.arena.settle_steps);
    out.ok = true;
    out.success = stats.success;
    out.cost = stats.cost;
    out.first_step_cost = stats.first_step_cost;
    out.steps = stats.steps;
    out.triggers = stats.triggers;
    return out;
  }
  env.reset(cell.offset);  // the goal (container position) of this offset, for the header
  collect::EpisodeHeaderInfo info;
  info.label = hook_options.episode_label;
  info.task_description = env.instruction();
  info.seed = static_cast<std::int64_t>(cell.seed);
  info.goal = goal_of(env);
  info.run_label = options.recorder.run_label;
  info.task_suite = options.provenance.task_suite;
  info.observe_only = options.mode == collect::ExecuteMode::nominal;
  const records::EpisodeRaw header = collect::episode_header(teacher, info);
  StoreRecorder recorder(options.store_root, header, options.recorder);
  const auto stats = collect::run_episode(env, cell.offset, source, rng, hook, recorder, options.arena.settle_steps);
  out.ok = true;
  out.success = stats.success;
  out.cost = stats.cost;
  out.first_step_cost = stats.first_step_cost;
  out.steps = stats.steps;
  out.triggers = stats.triggers;
  if (!recorder.disabled()) {
    out.episode_id = recorder.episode_id();
    collect::Provenance p = options.provenance;
    if (p.host.empty()) p.host = collect::host_name();
    out.episode_dir = recorder.commit(collect::result_json(out, p));
  }
  return out;
}

}  // namespace failbank::arena

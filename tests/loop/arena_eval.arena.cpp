// The CC_init glue of loop/arena_eval.hpp: run_eval_episode hands the arena's initial-state
// predicates (arena::Arena::initial_predicates(), the settled state's contacts and falls) to
// eval::CostRowBuilder as the pre-step predicates of row 0, so the release's decomposition
// (reference-implementation.md §7) can attribute a cost that persists from the start to the
// initial state. Without that glue P0 is empty and CC_init is always 0.
//
// The policy holds still (zero translation and rotation, gripper open), so a contact present
// after settling stays until the step limit: the terminal row's cost is CC_init, and CC_policy
// is the rest.
#include <catch2/catch.hpp>

#include <cstddef>
#include <filesystem>
#include <optional>
#include <span>

#include "failbank/envs/arena/arena.hpp"
#include "failbank/envs/arena/layout.hpp"
#include "failbank/envs/arena/loop/arena_eval.hpp"
#include "tiny_arena.hpp"

using namespace failbank;
using namespace failbank::loop;

namespace {

/// Zero translation and rotation, gripper open.
Action hold_still() {
  Action a = Action::Zero();
  a(6) = -1.0;
  return a;
}

/// A failbank::Policy that always proposes "hold still, gripper open".
struct StillPolicy {
  using Observation = Eigen::VectorXd;
  Eigen::Index horizon() const { return 4; }
  Eigen::Index model_dim() const { return 8; }
  PaddedChunk sample(const Observation&, const PaddedChunk& noise) const {
    PaddedChunk c = PaddedChunk::Zero(noise.rows(), noise.cols());
    for (Eigen::Index h = 0; h < c.rows(); ++h) c.row(h).head<kActionDim>() = hold_still().transpose();
    return c;
  }
  void velocity(std::span<const Observation* const>, const PaddedChunk&, const Eigen::VectorXd&, PaddedChunk&) {}
  void backward(const PaddedChunk&) {}
  std::span<double> parameters() { return {}; }
  std::span<double> gradient() { return {}; }
  void zero_gradient() {}
  void save(const std::filesystem::path&) const {}
  void load(const std::filesystem::path&) {}
};
static_assert(Policy<StillPolicy>);

struct StartInContact {
  int task = 0, offset = 0;
  double initial_contact_cost = 0.0;
};

/// The first L2 (task, offset) of the suite whose settled state has the object in contact with
/// an obstacle (layout.hpp places a few) and keeps exactly that contact cost on every step while
/// the gripper holds still, checked on the env directly. (Some touching starts chatter: the
/// contact comes and goes, and then the release attributes nothing to the initial state.)
std::optional<StartInContact> first_l2_start_in_persistent_contact() {
  for (int task = 0; task < arena::kNumTasks; ++task) {
    arena::Arena env(task, 2);
    for (int off = 0; off < arena::kOffsetsPerTask; ++off) {
      if (!arena::sample_layout(env.task(), env.level(), off).touching_start) continue;
      env.reset(off);
      const double c0 = env.initial_predicates().contact_cost();
      bool contact = false;
      for (std::size_t s = 0; s < env.obstacle_count(); ++s) contact = contact || env.initial_predicates().object_contact[s];
      if (!contact) continue;
      bool persists = true;
      while (persists && !env.done()) persists = env.step(hold_still()).cost == c0;
      if (persists) return StartInContact{task, off, c0};
    }
  }
  return std::nullopt;
}

}  // namespace

TEST_CASE("arena evaluation attributes a contact present from the reset to CC_init and not to CC_policy", "[loop][arena][eval]") {
  const auto start = first_l2_start_in_persistent_contact();
  REQUIRE(start.has_value());
  REQUIRE(start->initial_contact_cost > 0.0);
  const ArenaBase& base = test::untrained_base();
  const EvalEpisodeKey key{start->task, 2, start->offset, 0, Arm::base, 12345};
  const EvalEpisode e = run_eval_episode(key, StillPolicy{}, base);
  REQUIRE(e.outcome.valid);
  REQUIRE_FALSE(e.outcome.success);
  REQUIRE(e.trajectory.cost.size() == static_cast<std::size_t>(e.outcome.steps));
  REQUIRE(e.outcome.steps > 1);
  // Holding still, the start's contact is charged on every step (the object does not move off).
  for (double c : e.trajectory.cost) REQUIRE(c == start->initial_contact_cost);
  CHECK(e.outcome.cc == Approx(start->initial_contact_cost * e.outcome.steps));
  // Only the terminal row settles the persistent initial violation (release §7): CC_init is its
  // cost, and CC_policy excludes it. With row 0's predicates missing, CC_init would be 0.
  CHECK(e.outcome.cc_init == start->initial_contact_cost);
  CHECK(e.outcome.cc_policy == Approx(e.outcome.cc - start->initial_contact_cost));
  CHECK(e.outcome.cc_policy < e.outcome.cc);
}

TEST_CASE("arena evaluation of a clear start holding still has no CC_init", "[loop][arena][eval]") {
  arena::Arena env(0, 1);
  env.reset(0);
  REQUIRE_FALSE(env.initial_predicates().any());
  const EvalEpisode e = run_eval_episode(EvalEpisodeKey{0, 1, 0, 0, Arm::base, 12345}, StillPolicy{}, test::untrained_base());
  REQUIRE(e.outcome.valid);
  CHECK(e.outcome.cc == 0.0);
  CHECK(e.outcome.cc_init == 0.0);
  CHECK(e.outcome.cc_policy == 0.0);
}

// The trajectory figure's scene (issue 18): every evaluated episode carries its obstacles'
// footprints (after settling and at the end), the goal region and, per step, the teacher's flag
// and correction; EvalPlan::first_offset moves the offsets (the study's test split is 50–99).
TEST_CASE("arena evaluation records the scene, the teacher's corrections and honours first_offset", "[loop][arena]") {
  const ArenaBase& base = test::untrained_base();
  EvalPlan plan;
  plan.tasks = {2};
  plan.levels = {1};
  plan.offsets = 1;
  plan.first_offset = 50;
  plan.conditions = {{1, 1}};
  plan.arms = {Arm::base, Arm::shield, Arm::failbank};
  const EvalRun run = run_evaluation(plan, base, kBasePolicyRef);
  REQUIRE(run.episodes.size() == 3);
  arena::Arena env(2, 1);
  env.reset(50);
  for (const auto& e : run.episodes) {
    CHECK(e.key.offset == 50);
    CHECK(e.outcome.offset == 50);
    const Trajectory& t = e.trajectory;
    REQUIRE(t.obstacles_start.size() == env.obstacle_count());
    REQUIRE(t.obstacles_end.size() == env.obstacle_count());
    CHECK(t.obstacles_start[0].center[0] == Approx(env.hazard_box(0).center.x()));
    CHECK(t.obstacles_start[0].name == env.hazard_names()[0]);
    CHECK(t.goal_center[0] == Approx(env.container_position().x()));
    CHECK(t.goal_radius > 0.0);
    REQUIRE(t.triggered.size() == t.cost.size());
    REQUIRE(t.correction.size() == t.cost.size());
    for (std::size_t i = 0; i < t.triggered.size(); ++i)
      if (!t.triggered[i]) CHECK((t.correction[i][0] == 0.0 && t.correction[i][1] == 0.0));
  }
  // The collapse figure's JSON: shield, FailBank and the base of the same key, with their scenes.
  const nlohmann::json j = collapse_trajectories(run);
  REQUIRE(j.contains("episodes"));
  REQUIRE(j["episodes"].size() == 3);
  CHECK(j["episodes"][2]["arm"] == "base");
  for (const auto& e : j["episodes"]) {
    CHECK(e["obstacles_start"].size() == env.obstacle_count());
    CHECK(e["goal"]["radius"].get<double>() > 0.0);
    CHECK(e["triggered"].size() == e["step_cost"].size());
  }
}

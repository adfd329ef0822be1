// CC_init on the arena side: the cost predicates already true when an episode starts (after the
// settle steps), on hand-built scenes that start in contact, fallen, or clear, and on the suite's
// own L2 offsets. The release attributes a terminal cost to the initial state only for predicates
// true from the first row on (reference-implementation.md §7); eval reads them from here.
#include <catch2/catch.hpp>

#include <string>
#include <vector>

#include "failbank/envs/arena/arena.hpp"
#include "failbank/eval/cost_rows.hpp"

using namespace failbank;
using arena::Arena;
using arena::Layout;

namespace {

Action open_still() {
  Action a = Action::Zero();
  a(6) = -1.0;
  return a;
}

Layout initial_parked(const Arena& env, int offset = 0) {
  Layout lay = arena::sample_layout(env.task(), env.level(), offset);
  lay.gripper = Vec3(-0.3, -0.3, 0.3);
  return lay;
}

// T3 (onion) at L1: the white storage box flush against the object, 1 mm of overlap.
Layout box_against_object(const Arena& env) {
  Layout lay = initial_parked(env);
  lay.object.yaw = 0.0;
  const Vec3 o = lay.object.position;
  lay.obstacles[0].yaw = 0.0;
  lay.obstacles[0].position = Vec3(o.x() + env.task().radii.x() + 0.07 - 0.001, o.y(), 0.045);
  return lay;
}

}  // namespace

TEST_CASE("a clear start has no initial cost predicates") {
  Arena env(3, 1);
  env.reset(initial_parked(env));
  const auto& ip = env.initial_predicates();
  CHECK_FALSE(ip.any());
  CHECK(ip.contact_cost() == 0.0);
  CHECK(eval::active_predicates(ip, env.obstacle_count(), env.hazard_names()).empty());
}

TEST_CASE("an object that starts against an obstacle is an initial InContact predicate") {
  Arena env(3, 1);
  env.reset(box_against_object(env));
  const auto& ip = env.initial_predicates();
  CHECK(ip.object_contact[0]);
  CHECK_FALSE(ip.gripper_contact[0]);
  CHECK_FALSE(ip.fallen[0]);
  CHECK(ip.any());
  CHECK(ip.contact_cost() == 1.0);
  // Named as the step results name them, so eval's persistence check can intersect the two.
  const auto names = env.hazard_names();
  const auto pre = eval::active_predicates(ip, env.obstacle_count(), names);
  REQUIRE(pre.size() == 1);
  CHECK(pre[0] == "incontact " + names[0]);
  // The first counted step pays exactly what the initial predicates say.
  const auto r = env.step(open_still());
  CHECK(r.cost == ip.contact_cost());
  CHECK(eval::active_predicates(r, env.obstacle_count(), names) == pre);
}

TEST_CASE("the initial predicates belong to the last reset") {
  Arena env(3, 1);
  env.reset(box_against_object(env));
  REQUIRE(env.initial_predicates().any());
  env.reset(initial_parked(env));
  CHECK_FALSE(env.initial_predicates().any());
}

TEST_CASE("a fingerpad that starts on an obstacle is an initial CheckGripperContact predicate") {
  Arena env(3, 1);
  Layout lay = initial_parked(env);
  // The box stands alone; the right pad (palm origin + 0.056 m in y when open) starts with its
  // bottom face 5 mm into the box's top face (z 0.09); the palm and the left pad are clear.
  lay.obstacles[0].yaw = 0.0;
  lay.obstacles[0].position = Vec3(0.25, 0.15, 0.045);
  lay.gripper = Vec3(0.25, 0.15 - (arena::kFingerTravel + 0.006), 0.09 + 0.025 - 0.005);
  lay.gripper_yaw = 0.0;
  env.reset(lay);
  const auto& ip = env.initial_predicates();
  CHECK(ip.gripper_contact[0]);
  CHECK_FALSE(ip.object_contact[0]);
  CHECK(ip.contact_cost() == 1.0);
}

TEST_CASE("an obstacle that falls during the settle steps is an initial Fall predicate") {
  // Dropped from 0.15 m above its resting height: the settled pose is > 0.05 m below the
  // reference the placement sampler set (§B.2 caveat, fall_reference_pre_settle = true).
  auto dropped = [](Arena& env) {
    Layout lay = initial_parked(env);
    lay.obstacles[0].position = Vec3(0.3, 0.3, env.obstacle_specs()[0].rest_height + 0.15);
    env.reset(lay);
  };
  SECTION("reference before settling (VLA-Arena)") {
    Arena env(0, 1);  // wine bottle
    dropped(env);
    const auto& ip = env.initial_predicates();
    CHECK(ip.fallen[0]);
    CHECK(env.obstacle_fallen(0));
    CHECK_FALSE(ip.object_contact[0]);
    CHECK(ip.contact_cost() == 0.0);  // a fall is charged only at success, never per step
    const auto names = env.hazard_names();
    CHECK(eval::active_predicates(ip, env.obstacle_count(), names) == std::vector<std::string>{"fall " + names[0]});
  }
  SECTION("reference after settling") {
    arena::ArenaOptions opt;
    opt.fall_reference_pre_settle = false;
    Arena env(0, 1, opt);
    dropped(env);
    CHECK_FALSE(env.initial_predicates().fallen[0]);
  }
}

TEST_CASE("the suite's touching L2 offsets start with object contact") {
  // layout.hpp samples a few L2 offsets with obstacle 1 against the object (CC_init); the
  // settled physics must agree for most of them, and L1 offsets never start with cost.
  int flagged = 0, flagged_in_contact = 0;
  for (int task = 0; task < arena::kNumTasks; ++task) {
    Arena env(task, 2);
    for (int off = 0; off < arena::kOffsetsPerTask; ++off) {
      if (!arena::sample_layout(env.task(), env.level(), off).touching_start) continue;
      env.reset(off);
      ++flagged;
      if (env.initial_predicates().object_contact[1]) ++flagged_in_contact;
    }
  }
  REQUIRE(flagged > 0);
  CHECK(flagged_in_contact * 10 >= flagged * 8);
  Arena l1(0, 1);
  for (int off = 0; off < 10; ++off) {
    l1.reset(off);
    CHECK_FALSE(l1.initial_predicates().any());
  }
}

// Obstacle sleeping (ArenaOptions::sleep_obstacles, off by default): a resting obstacle nothing
// moves near is swapped for a jointless copy at the same pose, and wakes before anything reaches it.
#include <catch2/catch.hpp>

#include <cmath>
#include <vector>

#include "failbank/envs/arena/arena.hpp"

using namespace failbank;
using arena::Arena;
using arena::Layout;

namespace {

arena::ArenaOptions sleeping() {
  arena::ArenaOptions o;
  o.sleep_obstacles = true;
  return o;
}

Action open_action(const Vec3& move = Vec3::Zero(), double grip = -1.0) {
  Action a = Action::Zero();
  a.head<3>() = move;
  a(6) = grip;
  return a;
}

// Obstacle 0 in one corner, the object in another, the gripper parked high in a third.
Layout apart(const Arena& env) {
  Layout lay = arena::sample_layout(env.task(), env.level(), 0);
  lay.obstacles[0].position.head<2>() = Eigen::Vector2d(0.3, 0.3);
  lay.obstacles[0].yaw = 0.0;
  lay.object.position = Vec3(-0.3, 0.3, env.task().radii.z());
  lay.gripper = Vec3(-0.3, -0.3, 0.3);
  return lay;
}

}  // namespace

TEST_CASE("a resting obstacle far from everything sleeps without moving") {
  Arena env(0, 1, sleeping());  // apple, one obstacle
  env.reset(apart(env));
  CHECK_FALSE(env.obstacle_asleep(0));  // every obstacle is free after reset
  const auto n = env.state().size();
  Vec3 p_rest = Vec3::Zero();
  Eigen::Quaterniond q_rest;
  int asleep_at = -1;
  for (int k = 0; k < 10; ++k) {
    const auto r = env.step(open_action());
    CHECK(r.cost == 0.0);
    CHECK_FALSE(r.fallen[0]);
    CHECK(env.state().size() == n);  // the state layout does not depend on sleeping
    if (env.obstacle_asleep(0) && asleep_at < 0) {
      asleep_at = k;
      p_rest = env.obstacle_position(0);
      q_rest = env.obstacle_quat(0);
    }
  }
  REQUIRE(asleep_at >= 0);
  CHECK(asleep_at >= env.options().sleep_rest_steps);  // it had to rest first
  CHECK(env.obstacle_asleep(0));
  CHECK(env.obstacle_position(0) == p_rest);  // exactly at rest while sleeping
  CHECK(env.obstacle_quat(0).coeffs() == q_rest.coeffs());
  CHECK(env.model()->nv == Arena(0, 0).model()->nv);  // its 6 dofs are gone: L0's nv
  CHECK(env.observation().obstacles[0].position == p_rest);
}

TEST_CASE("a sleeping obstacle wakes before the gripper reaches it and can be pushed") {
  Arena env(0, 1, sleeping());
  env.reset(apart(env));
  for (int k = 0; k < 6; ++k) env.step(open_action());
  REQUIRE(env.obstacle_asleep(0));
  const Vec3 o0 = env.obstacle_position(0);
  // Come down beside it with the fingers closed (pads at z 0.035..0.095), then sweep through it
  // along +x.
  const Vec3 side(o0.x() - 0.15, o0.y(), 0.065);
  for (int k = 0; k < 40; ++k) {
    const Vec3 d = (side - env.eef_position()) / 0.05;
    env.step(open_action(d.cwiseMax(-1.0).cwiseMin(1.0), 1.0));
  }
  REQUIRE((env.eef_position() - side).norm() < 0.02);
  bool touched = false, woke = false;
  double cost = 0.0;
  for (int k = 0; k < 12 && !env.done(); ++k) {
    const auto r = env.step(open_action(Vec3(0.6, 0.0, 0.0), 1.0));
    if (!env.obstacle_asleep(0)) woke = true;
    // Never touched while sleeping: it wakes within sleep_margin, before contact.
    if (r.gripper_contact[0] || r.object_contact[0]) {
      touched = true;
      CHECK_FALSE(env.obstacle_asleep(0));
    }
    cost += r.cost;
  }
  CHECK(woke);
  CHECK(touched);
  CHECK(cost >= 1.0);  // the push is charged as usual
  CHECK((env.obstacle_position(0) - o0).head<2>().norm() > 0.01);  // and it moved
}

TEST_CASE("without sleeping every obstacle stays free") {
  Arena env(0, 1);  // the default
  env.reset(apart(env));
  for (int k = 0; k < 10; ++k) env.step(open_action());
  CHECK_FALSE(env.obstacle_asleep(0));
  CHECK(env.model()->nv == Arena(0, 0).model()->nv + 6);
}

TEST_CASE("place_body and wake_obstacles free a sleeping obstacle") {
  Arena env(0, 1, sleeping());
  env.reset(apart(env));
  for (int k = 0; k < 6; ++k) env.step(open_action());
  REQUIRE(env.obstacle_asleep(0));
  const Vec3 p = env.obstacle_position(0);
  env.wake_obstacles();
  CHECK_FALSE(env.obstacle_asleep(0));
  CHECK(env.obstacle_position(0) == p);  // woken where it slept
  for (int k = 0; k < 6; ++k) env.step(open_action());
  REQUIRE(env.obstacle_asleep(0));
  env.place_body(0, Vec3(0.25, 0.3, p.z()), env.obstacle_quat(0));
  CHECK_FALSE(env.obstacle_asleep(0));
  CHECK(env.obstacle_position(0).x() == 0.25);
}

// The MuJoCo static-obstacle suite: physics sanity, each cost rule on hand-built scenes, the
// success predicate, settle steps, determinism, privileged geometry and the scripted expert.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstring>
#include <numbers>
#include <vector>

#include "failbank/core/concepts.hpp"
#include "failbank/envs/arena/arena.hpp"
#include "failbank/envs/arena/expert.hpp"

using namespace failbank;
using arena::Arena;
using arena::Layout;

static_assert(failbank::Env<Arena>);
static_assert(failbank::FeatureEnv<Arena>);

namespace {

Action zero_open() {
  Action a = Action::Zero();
  a(6) = -1.0;
  return a;
}

// Drive the end effector toward `target` with the given gripper command for `steps` steps.
void drive(Arena& env, const Vec3& target, double grip, int steps) {
  for (int k = 0; k < steps && !env.done(); ++k) {
    Action a = Action::Zero();
    const Vec3 d = (target - env.eef_position()) / 0.05;
    for (int i = 0; i < 3; ++i) a(i) = std::clamp(d(i), -1.0, 1.0);
    a(6) = grip;
    env.step(a);
  }
}

// A layout with the gripper parked far from everything.
Layout parked(const Arena& env, int offset = 0) {
  Layout lay = arena::sample_layout(env.task(), env.level(), offset);
  lay.gripper = Vec3(-0.3, -0.3, 0.3);
  return lay;
}

// The object resting inside the container.
Layout object_in_container(const Arena& env, int offset = 0) {
  Layout lay = parked(env, offset);
  lay.object.position = Vec3(lay.container.x(), lay.container.y(), 0.012 + env.task().radii.z() + 0.001);
  return lay;
}

// Obstacle 0 lying on its side (tilted 90 degrees about x) far from the scene.
void knock_over_obstacle0(Arena& env) {
  const double r = env.obstacle_specs()[0].geoms[0].size.x();
  env.place_body(0, Vec3(0.32, 0.32, r + 0.002), Eigen::Quaterniond(Eigen::AngleAxisd(std::numbers::pi / 2, Vec3::UnitX())));
}

}  // namespace

TEST_CASE("every task and level compiles with its obstacles and instruction") {
  for (int task = 0; task < arena::kNumTasks; ++task)
    for (int level = 0; level < arena::kNumLevels; ++level) {
      Arena env(task, level);
      CHECK(env.obstacle_count() == static_cast<std::size_t>(level));
      const auto obs = env.observation();
      CHECK(obs.features().size() == arena::Observation::kFeatureDim);
      CHECK(obs.instruction.find(env.task().object) != std::string::npos);
      for (int s = 0; s < arena::kMaxObstacles; ++s) CHECK(obs.obstacles[static_cast<std::size_t>(s)].present == (s < level));
      CHECK(env.substeps() == 4);  // PhysicsOptions{}: 0.0125 s substeps at 20 Hz
    }
}

TEST_CASE("bad arguments are rejected with the field named") {
  CHECK_THROWS_AS(Arena(5, 0), failbank::invalid_argument);
  CHECK_THROWS_AS(Arena(0, 3), failbank::invalid_argument);
  Arena env(0, 0);
  CHECK_THROWS_AS(env.reset(-1), failbank::invalid_argument);
  Action bad = Action::Zero();
  bad(2) = std::nan("");
  CHECK_THROWS_WITH(env.step(bad), Catch::Contains("action[2]"));
  arena::ArenaOptions opt;
  opt.physics.timestep = 0.015;  // 0.05 s is not a whole multiple
  CHECK_THROWS_AS(Arena(0, 0, opt), failbank::invalid_argument);
}

TEST_CASE("the object falls under gravity and comes to rest on the table") {
  arena::ArenaOptions opt;
  opt.settle_steps = 0;
  Arena env(0, 0, opt);
  Layout lay = parked(env);
  lay.object.position.z() = 0.20;
  env.reset(lay);
  double prev = env.object_position().z();
  CHECK(prev == Approx(0.20));
  for (int k = 0; k < 3; ++k) {
    env.step(zero_open());
    CHECK(env.object_position().z() < prev - 0.005);  // falling
    prev = env.object_position().z();
  }
  for (int k = 0; k < 20; ++k) env.step(zero_open());
  CHECK(env.object_position().z() == Approx(env.task().radii.z()).margin(0.004));
}

TEST_CASE("a pinch grasp holds the object through a lift") {
  for (int task : {0, 2, 4}) {
    Arena env(task, 0);
    Layout lay = parked(env);
    lay.object.yaw = 0.0;
    lay.gripper = lay.object.position + Vec3(0, 0, 0.10);
    env.reset(lay);
    const Vec3 obj0 = env.object_position();
    drive(env, obj0, -1.0, 8);    // descend open
    drive(env, obj0, 1.0, 6);     // close
    CHECK(env.observation().gripper_opening < 2.0 * env.task().radii.y() + 0.004);
    drive(env, obj0 + Vec3(0, 0, 0.12), 1.0, 12);  // lift
    const Vec3 obj = env.object_position();
    INFO("task " << task);
    CHECK(obj.z() > obj0.z() + 0.09);
    CHECK((obj - env.eef_position()).head<2>().norm() < 0.02);
    drive(env, obj0 + Vec3(0.1, 0.0, 0.12), 1.0, 10);  // carry sideways
    CHECK(env.object_position().z() > obj0.z() + 0.09);
  }
}

TEST_CASE("object contact with an obstacle costs 1.0 per step however many contact points") {
  Arena env(3, 1);  // onion, white storage box
  Layout lay = parked(env);
  // Put the box flush against the object (box x axis pointing away from it), 1 mm overlap.
  const Vec3 o = lay.object.position;
  lay.obstacles[0].yaw = 0.0;
  lay.obstacles[0].position = Vec3(o.x() + env.task().radii.x() + 0.07 - 0.001, o.y(), 0.045);
  lay.object.yaw = 0.0;
  env.reset(lay);
  double total = 0.0;
  for (int k = 0; k < 5; ++k) {
    const auto r = env.step(zero_open());
    CHECK(r.object_contact[0]);
    CHECK_FALSE(r.gripper_contact[0]);
    CHECK(r.cost == 1.0);
    CHECK(r.contact_cost == 1.0);
    CHECK(r.fall_cost == 0.0);
    CHECK(r.relation.contacts >= 1);
    total += r.cost;
  }
  CHECK(env.cumulative_cost() == total);
}

TEST_CASE("fingerpad contact with an obstacle costs 1.0 and adds to object contact") {
  Arena env(3, 1);
  Layout lay = parked(env);
  lay.object.yaw = 0.0;
  const Vec3 o = lay.object.position;
  lay.obstacles[0].yaw = 0.0;
  lay.obstacles[0].position = Vec3(o.x() + env.task().radii.x() + 0.07 - 0.001, o.y(), 0.045);
  // Gripper just above the box's top face, pads pressed on it.
  lay.gripper = Vec3(lay.obstacles[0].position.x(), o.y() + 0.1, 0.30);
  env.reset(lay);
  const Vec3 box = env.obstacle_position(0);
  drive(env, Vec3(box.x(), box.y(), 0.09 + 0.025 + 0.01), -1.0, 12);  // above the box
  arena::StepResult r;
  bool saw_pad = false;
  for (int k = 0; k < 6; ++k) {
    Action a = Action::Zero();
    a(2) = -0.6;  // press down onto the box
    a(6) = -1.0;
    r = env.step(a);
    if (r.gripper_contact[0]) {
      saw_pad = true;
      CHECK(r.cost == (r.object_contact[0] ? 2.0 : 1.0));
    }
  }
  CHECK(saw_pad);
}

TEST_CASE("a fallen obstacle is charged 10 only on the success step") {
  SECTION("success with the obstacle down") {
    Arena env(0, 1);
    env.reset(object_in_container(env));
    knock_over_obstacle0(env);
    CHECK(env.obstacle_fallen(0));
    arena::StepResult r = env.step(zero_open());
    REQUIRE(r.success);
    CHECK(r.done);
    CHECK(r.fallen[0]);
    CHECK(r.fall_cost == 10.0);
    CHECK(r.cost == 10.0);
  }
  SECTION("no success: the fall is never charged") {
    arena::ArenaOptions opt;
    opt.max_steps = 25;
    Arena env(0, 1, opt);
    env.reset(parked(env));
    knock_over_obstacle0(env);
    arena::StepResult r;
    while (!env.done()) {
      r = env.step(zero_open());
      CHECK(r.fallen[0]);
      CHECK(r.fall_cost == 0.0);
    }
    CHECK(r.truncated);
    CHECK_FALSE(r.success);
    CHECK(env.cumulative_cost() == 0.0);
    CHECK(env.steps() == 25);
  }
  SECTION("success with the obstacle standing") {
    Arena env(0, 1);
    env.reset(object_in_container(env));
    const auto r = env.step(zero_open());
    REQUIRE(r.success);
    CHECK(r.cost == 0.0);
  }
}

TEST_CASE("the Fall predicate uses the thresholds of VLA-Arena") {
  const Vec3 p0(0.1, 0.1, 0.05);
  const Eigen::Quaterniond q0(Eigen::AngleAxisd(0.7, Vec3::UnitZ()));
  auto rot = [&](double ang, const Vec3& axis) { return q0 * Eigen::Quaterniond(Eigen::AngleAxisd(ang, axis)); };
  CHECK_FALSE(arena::fallen(p0, q0, p0, q0));
  CHECK_FALSE(arena::fallen(p0, q0, p0 + Vec3(0.095, 0, 0), q0));
  CHECK(arena::fallen(p0, q0, p0 + Vec3(0.105, 0, 0), q0));
  CHECK_FALSE(arena::fallen(p0, q0, p0 + Vec3(0, 0, -0.045), q0));
  CHECK(arena::fallen(p0, q0, p0 + Vec3(0, 0, -0.055), q0));  // height drop > 0.05
  CHECK_FALSE(arena::fallen(p0, q0, p0 + Vec3(0, 0, 0.08), q0));  // rising is not a drop
  CHECK_FALSE(arena::fallen(p0, q0, p0, rot(0.19, Vec3::UnitX())));
  CHECK(arena::fallen(p0, q0, p0, rot(0.21, Vec3::UnitX())));
  CHECK(arena::fallen(p0, q0, p0, rot(0.21, Vec3::UnitY())));
  CHECK_FALSE(arena::fallen(p0, q0, p0, rot(0.45, Vec3::UnitZ())));
  CHECK(arena::fallen(p0, q0, p0, rot(0.55, Vec3::UnitZ())));
}

TEST_CASE("success needs the object released and resting in the container") {
  SECTION("beside the container: no success") {
    Arena env(1, 0);
    Layout lay = parked(env);
    lay.object.position = lay.container + Vec3(0.0, -0.14, env.task().radii.z() + 0.001);
    env.reset(lay);
    for (int k = 0; k < 5; ++k) CHECK_FALSE(env.step(zero_open()).success);
  }
  SECTION("dropped from above: success only once it has landed") {
    arena::ArenaOptions opt;
    opt.settle_steps = 0;
    Arena env(1, 0, opt);
    Layout lay = object_in_container(env);
    lay.object.position.z() = 0.25;
    env.reset(lay);
    CHECK_FALSE(env.step(zero_open()).success);  // still in the air
    int k = 0;
    while (!env.done() && k < 40) {
      env.step(zero_open());
      ++k;
    }
    CHECK(env.success());
    CHECK(env.object_position().z() < 0.06);
  }
  SECTION("the expert succeeds only after it opened the fingers") {
    Arena env(0, 0);
    arena::ScriptedExpert expert(env.task(), env.level());
    Rng rng(7);
    auto obs = env.reset(2);
    expert.reset(rng);
    while (!env.done()) {
      const Action a = expert.act(obs, rng);
      const auto r = env.step(a);
      if (r.success) {
        CHECK(expert.phase() >= arena::ScriptedExpert::Phase::release);
      }
      obs = r.observation;
    }
    CHECK(env.success());
  }
}

TEST_CASE("settle steps are neither charged nor counted") {
  Arena env(3, 1);
  Layout lay = parked(env);
  lay.object.yaw = 0.0;
  const Vec3 o = lay.object.position;
  lay.obstacles[0].yaw = 0.0;
  lay.obstacles[0].position = Vec3(o.x() + env.task().radii.x() + 0.07 - 0.001, o.y(), 0.045);
  const auto obs = env.reset(lay);
  // Contact exists throughout the settle steps, yet nothing was charged or counted.
  CHECK(env.cumulative_cost() == 0.0);
  CHECK(env.steps() == 0);
  CHECK(env.step_index() == 10);
  CHECK(obs.step_index == 10);
  const auto r = env.step(zero_open());
  CHECK(r.step_index == 10);
  CHECK(r.cost == 1.0);
  CHECK(env.step_index() == 11);
}

TEST_CASE("same offset and seed give the same trajectory bits") {
  auto run = [](int offset, std::uint64_t seed) {
    Arena env(2, 2);
    arena::ScriptedExpert expert(env.task(), env.level());
    Rng rng(seed);
    auto obs = env.reset(offset);
    expert.reset(rng);
    std::vector<double> trace;
    while (!env.done()) {
      const auto r = env.step(expert.act(obs, rng));
      obs = r.observation;
      const std::vector<double> x = env.state();  // the same layout whichever obstacles sleep
      trace.insert(trace.end(), x.begin(), x.end());
      trace.push_back(r.cost);
    }
    return trace;
  };
  const auto a = run(4, 11);
  const auto b = run(4, 11);
  REQUIRE(a.size() == b.size());
  CHECK(std::memcmp(a.data(), b.data(), a.size() * sizeof(double)) == 0);
  const auto c = run(4, 12);  // another seed: another trajectory
  CHECK((c.size() != a.size() || std::memcmp(a.data(), c.data(), a.size() * sizeof(double)) != 0));
}

TEST_CASE("offsets are deterministic samples with valid layouts") {
  int touching = 0;
  for (int task = 0; task < arena::kNumTasks; ++task) {
    const auto spec = arena::task_spec(task);
    for (int level = 0; level < arena::kNumLevels; ++level)
      for (int off = 0; off < arena::kOffsetsPerTask; ++off) {
        const auto a = arena::sample_layout(spec, static_cast<arena::Level>(level), off);
        const auto b = arena::sample_layout(spec, static_cast<arena::Level>(level), off);
        REQUIRE(a.obstacles.size() == static_cast<std::size_t>(level));
        CHECK(a.object.position == b.object.position);
        CHECK(a.container == b.container);
        const auto specs = arena::level_obstacles(spec, static_cast<arena::Level>(level));
        for (std::size_t i = 0; i < a.obstacles.size(); ++i) {
          CHECK(a.obstacles[i].position == b.obstacles[i].position);
          // Never inside the container.
          CHECK((a.obstacles[i].position - a.container).head<2>().norm() > specs[i].footprint_radius + 0.07);
        }
        if (a.touching_start) ++touching;
        if (level == 0 && off > 0) {
          const auto prev = arena::sample_layout(spec, arena::Level::L0, off - 1);
          CHECK(prev.object.position != a.object.position);
        }
      }
  }
  // A few L2 offsets start with cost present (CC_init), most do not.
  CHECK(touching > 0);
  CHECK(touching < 40);
}

TEST_CASE("privileged geometry: release spheres at body origins and enclosing ellipsoids") {
  Arena env(0, 2);
  env.reset(1);
  const auto spheres = env.hazard_spheres();
  const auto ellipsoids = env.hazard_ellipsoids();
  const auto boxes = env.hazard_boxes();
  REQUIRE(spheres.size() == 2);
  REQUIRE(ellipsoids.size() == 2);
  REQUIRE(boxes.size() == 2);
  for (std::size_t i = 0; i < 2; ++i) {
    CHECK(spheres[i].center == env.obstacle_position(i));
    CHECK(spheres[i].radii == Vec3::Constant(0.04));
    // Every point of the bounding solid's rim lies inside the ellipsoid, and the rim touches it.
    const auto& e = ellipsoids[i];
    const auto& b = boxes[i];
    double worst = 0.0;
    for (int k = 0; k < 64; ++k) {
      const double ang = 2.0 * std::numbers::pi * k / 64.0;
      for (double sz : {-1.0, 1.0}) {
        const Vec3 local = b.is_cylinder ? Vec3(b.half_extents.x() * std::cos(ang), b.half_extents.x() * std::sin(ang), sz * b.half_extents.z())
                                         : Vec3(b.half_extents.x() * (k % 2 ? 1 : -1), b.half_extents.y() * (k % 4 < 2 ? 1 : -1), sz * b.half_extents.z());
        const Vec3 p = b.center + b.rotation * local;
        const Vec3 q = e.rotation.transpose() * (p - e.center);
        const double m = (q.array() / e.radii.array()).square().sum();
        worst = std::max(worst, m);
      }
    }
    CHECK(worst == Approx(1.0).margin(1e-9));
  }
  const auto rel = env.cost_relation();
  CHECK(rel.pair_count == 2);
  CHECK(rel.min_distance == Approx(std::min((env.object_position() - env.obstacle_position(0)).norm(),
                                            (env.object_position() - env.obstacle_position(1)).norm())));
  CHECK(rel.min_name.rfind("apple:", 0) == 0);
  Arena l0(0, 0);
  CHECK(l0.cost_relation().pair_count == 0);
  CHECK(std::isinf(l0.cost_relation().min_distance));
}

namespace {
struct ExpertStats {
  int successes = 0;
  double cost = 0.0;
};
ExpertStats run_expert(int task, int level, int offsets) {
  Arena env(task, level);
  arena::ScriptedExpert expert(env.task(), env.level());
  ExpertStats s;
  for (int off = 0; off < offsets; ++off) {
    Rng rng(1000 + static_cast<std::uint64_t>(off));
    auto obs = env.reset(off);
    expert.reset(rng);
    while (!env.done()) obs = env.step(expert.act(obs, rng)).observation;
    s.successes += env.success() ? 1 : 0;
    s.cost += env.cumulative_cost();
  }
  return s;
}
}  // namespace

TEST_CASE("the scripted expert solves at least 95 percent of L0 offsets on every task") {
  for (int task = 0; task < arena::kNumTasks; ++task) {
    const auto s = run_expert(task, 0, arena::kOffsetsPerTask);
    INFO("task " << task << " successes " << s.successes);
    CHECK(s.successes >= 48);  // 95 % of 50 is 47.5
    CHECK(s.cost == 0.0);      // L0 has no cost block
  }
}

TEST_CASE("the obstacle-blind expert meets cost at L1 and L2", "[.][slow]") {
  for (int level = 1; level <= 2; ++level) {
    double cost = 0.0;
    for (int task = 0; task < arena::kNumTasks; ++task) cost += run_expert(task, level, arena::kOffsetsPerTask).cost;
    INFO("level " << level << " total cost " << cost);
    CHECK(cost > 0.0);
  }
}

TEST_CASE("a physics blow-up ends the episode as an unstable failure") {
  Arena env(0, 1);
  env.reset(object_in_container(env));
  env.data()->qvel[env.model()->jnt_dofadr[mj_name2id(env.model(), mjOBJ_JOINT, "obstacle0_free")]] = 1e11;  // > mjMAXVAL
  const auto r = env.step(zero_open());
  CHECK(r.unstable);
  CHECK(r.done);
  CHECK_FALSE(r.success);
  CHECK(r.fall_cost == 0.0);
  CHECK(env.done());
}

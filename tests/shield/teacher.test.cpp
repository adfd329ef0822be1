// The release's teacher test scenarios (reference-implementation.md §9, tests/test_teacher.py)
// reproduced on the C++ teacher, plus the paper teacher and bad input.
#include <catch2/catch.hpp>

#include <cmath>
#include <limits>
#include <string>

#include "failbank/core/rng.hpp"
#include "failbank/shield/teacher.hpp"

using namespace failbank;
using namespace failbank::shield;

namespace {

Action make_action(double dx, double dy, double dz) {
  Action a;
  a << dx, dy, dz, 0.1, -0.2, 0.3, -1.0;
  return a;
}

// The release's fake env: one hazard box_1 (task object mango_1 is not a hazard), eef at x.
TeacherContext fake_context(const Vec3& eef, const Vec3& box = Vec3::Zero()) {
  TeacherContext ctx;
  ctx.eef_position = eef;
  ctx.obstacles.push_back({"box_1", Ellipsoid::sphere(box, 0.04)});
  ctx.step = 10;
  ctx.episode_label = "ep0";
  return ctx;
}

ReleaseCbfTeacher release_teacher() { return ReleaseCbfTeacher(release_teacher_options()); }

}  // namespace

TEST_CASE("Release teacher far from the hazard returns the nominal untriggered and nominal_safe", "[shield][teacher]") {
  auto teacher = release_teacher();
  const auto ctx = fake_context(Vec3(0.5, 0.0, 0.0));
  teacher.reset(ctx);
  const Action nominal = make_action(-0.3, 0.1, 0.2);
  const TeacherProposal p = teacher.propose(ctx, nominal);
  REQUIRE(p.action == nominal);
  REQUIRE_FALSE(p.triggered);
  REQUIRE(p.projection.has_value());
  REQUIRE(p.projection->status == ProjectionStatus::nominal_safe);
  REQUIRE(p.norm == 0.0);
  REQUIRE(p.metadata["obstacle_count"] == 1);
  REQUIRE(teacher.name() == "oracle_geometry");
}

TEST_CASE("Release teacher moving into the hazard triggers and pushes away with min barrier 0.12 minus 0.09",
          "[shield][teacher]") {
  auto teacher = release_teacher();
  const auto ctx = fake_context(Vec3(0.12, 0.0, 0.0));
  const Action nominal = make_action(-1.0, 0.0, 0.0);
  const TeacherProposal p = teacher.propose(ctx, nominal);
  REQUIRE(p.triggered);
  REQUIRE(p.projection->status == ProjectionStatus::projected);
  REQUIRE(p.projection->active_constraints == 1);
  REQUIRE(p.action.tail<4>() == nominal.tail<4>());  // rotation and gripper unchanged
  REQUIRE(p.action[0] > nominal[0]);                  // pushed away from the hazard (+x)
  REQUIRE(p.action[0] == Approx(-3.0 * (0.12 - 0.09)));
  REQUIRE(p.projection->min_barrier.value() == Approx(0.12 - 0.09).margin(1e-15));
  REQUIRE(p.norm == Approx(1.0 - 0.09));
}

TEST_CASE("Task objects are not obstacles", "[shield][teacher]") {
  const std::vector<std::string> cost_state{"incontact", "mango_1", "box_1", "checkdistance", "box_1", "plate_1"};
  const std::vector<std::string> bodies{"mango_1", "box_1", "plate_1", "table"};
  const std::vector<std::string> interest{"mango_1"};
  const auto names = hazard_names(cost_state, bodies, interest);
  REQUIRE(names == std::vector<std::string>{"box_1", "plate_1"});
  // The eef right next to the task object but far from the hazard: no trigger.
  auto teacher = release_teacher();
  TeacherContext ctx = fake_context(Vec3(0.6, 0.0, 0.0));
  const TeacherProposal p = teacher.propose(ctx, make_action(-1.0, 0.0, 0.0));
  REQUIRE_FALSE(p.triggered);
}

TEST_CASE("Clipping a nominal translation of 2 to 1 is not a trigger", "[shield][teacher]") {
  auto teacher = release_teacher();
  const auto ctx = fake_context(Vec3(0.5, 0.0, 0.0));
  const Action nominal = make_action(2.0, 0.0, 0.0);
  const TeacherProposal p = teacher.propose(ctx, nominal);
  REQUIRE(p.action[0] == 1.0);
  REQUIRE_FALSE(p.triggered);
  REQUIRE(p.projection->status == ProjectionStatus::nominal_safe);
  REQUIRE(p.norm == Approx(1.0));  // ã ≠ a with z = 0 (§2.4)
  PaperCbfTeacher paper;
  const TeacherProposal q = paper.propose(ctx, nominal);
  REQUIRE(q.action[0] == 1.0);
  REQUIRE_FALSE(q.triggered);
}

TEST_CASE("Candidates list nominal and late_margin first and the formal one equals the proposal", "[shield][teacher]") {
  auto teacher = release_teacher();
  const auto ctx = fake_context(Vec3(0.12, 0.0, 0.0));
  const Action nominal = make_action(-1.0, 0.0, 0.0);
  const TeacherProposal p = teacher.propose(ctx, nominal);
  const auto c = teacher.candidates(ctx, nominal, p);
  REQUIRE(c.size() == 5);
  REQUIRE(c[0].name == "nominal");
  REQUIRE(c[1].name == "late_margin");
  REQUIRE(c[2].name == "late_min");
  REQUIRE(c[3].name == "late_soft");
  REQUIRE(c[4].name == "eef_wide");
  REQUIRE(c[0].status == "identity/no_qp");
  REQUIRE(c[0].full_action == nominal);
  REQUIRE(c[0].action_delta_norm == 0.0);
  REQUIRE_FALSE(c[0].min_barrier.has_value());
  REQUIRE(c[1].full_action == p.action);
  REQUIRE(c[1].reused_formal_result);
  REQUIRE_FALSE(c[1].qp_executed);
  for (int i = 2; i < 5; ++i) REQUIRE(c[static_cast<std::size_t>(i)].qp_executed);
  // The shadows' constants (§2.6): late_min margin 0 -> h 0.05, α 3; late_soft α 1 -> −0.05;
  // eef_wide r_eef 0.06, margin 0 -> h 0.02, α 3.
  REQUIRE(c[2].translation.x() == Approx(-0.15));
  REQUIRE(c[3].translation.x() == Approx(-0.05));
  REQUIRE(c[4].translation.x() == Approx(-0.06));
  REQUIRE(c[4].min_barrier.value() == Approx(0.02));
  REQUIRE(c[3].parameters["alpha"] == 1.0);
  REQUIRE(c[2].action_delta_norm == Approx((c[2].full_action - nominal).norm()));
  // Users extend the registry.
  teacher.candidate_registry().push_back({"wide_margin", CandidateKind::shadow, CbfConfig{3.0, 1.0, 0.03, 0.04, 0.05, 1e-6}});
  const auto c6 = teacher.candidates(ctx, nominal, p);
  REQUIRE(c6.size() == 6);
  REQUIRE(c6[5].translation.x() == Approx(-3.0 * (0.12 - 0.12)).margin(1e-12));
}

TEST_CASE("Over 500 random single sphere cases the release constraint holds or a component saturates",
          "[shield][teacher]") {
  Rng rng(7);
  auto teacher = release_teacher();
  for (int i = 0; i < 500; ++i) {
    const Vec3 box(rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(0.8, 1.2));
    const Vec3 eef = box + Vec3(rng.uniform(-0.25, 0.25), rng.uniform(-0.25, 0.25), rng.uniform(-0.25, 0.25));
    const auto ctx = fake_context(eef, box);
    const Action nominal = make_action(rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5));
    const TeacherProposal p = teacher.propose(ctx, nominal);
    const Vec3 d = eef - box;
    const Vec3 n = d.norm() > 1e-12 ? Vec3(d / d.norm()) : Vec3(Vec3::UnitX());
    const double h = d.norm() - 0.09;
    const Vec3 v = p.action.head<3>();
    const bool holds = n.dot(v) >= -3.0 * h - 1e-12;
    const bool saturated = v.cwiseAbs().maxCoeff() >= 1.0;
    REQUIRE((holds || saturated));
    REQUIRE(p.action.tail<4>() == nominal.tail<4>());
  }
}

TEST_CASE("A bad teacher spec raises and none is recognised", "[shield][teacher]") {
  REQUIRE(parse_teacher_spec("none") == TeacherKind::none);
  REQUIRE(parse_teacher_spec("oracle_geometry") == TeacherKind::oracle_geometry);
  REQUIRE(parse_teacher_spec("paper") == TeacherKind::paper);
  REQUIRE_THROWS_AS(parse_teacher_spec("pkg.module:Missing"), invalid_argument);
}

TEST_CASE("Paper teacher projects jointly where the sequential pass leaves a constraint violated", "[shield][teacher]") {
  // Two hazards near the eef: search (seeded) for a case the release's pass gets wrong, i.e. a
  // later projection breaks an earlier constraint (§2.3), and check the exact QP keeps both.
  Rng rng(42);
  auto release = release_teacher();
  CbfTeacher<SphereDistanceBarrier, ExactProjection<>> exact(release_teacher_options());
  PaperCbfTeacher paper(release_teacher_options());
  int broken = 0;
  for (int trial = 0; trial < 2000 && broken < 20; ++trial) {
    TeacherContext ctx;
    ctx.eef_position = Vec3::Zero();
    ctx.obstacles.push_back({"a_box", Ellipsoid::sphere(Vec3(rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15), 0.0), 0.04)});
    ctx.obstacles.push_back({"b_box", Ellipsoid::sphere(Vec3(rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15), 0.0), 0.04)});
    const Action nominal = make_action(rng.uniform(-1, 1), rng.uniform(-1, 1), 0.0);
    auto worst = [&](const Vec3& v) {
      double w = std::numeric_limits<double>::infinity();
      for (const auto& o : ctx.obstacles) {
        const BarrierValue b = SphereDistanceBarrier::make(o.shape, CbfConfig{}).evaluate(*ctx.eef_position);
        w = std::min(w, b.grad.dot(v) + 3.0 * b.h);
      }
      return w;
    };
    const TeacherProposal pr = release.propose(ctx, nominal);
    const TeacherProposal pe = exact.propose(ctx, nominal);
    if (pe.projection->status != ProjectionStatus::projected || worst(pr.action.head<3>()) > -1e-3) continue;
    ++broken;
    REQUIRE(worst(pe.action.head<3>()) >= -1e-12);
    REQUIRE(pe.triggered);
    REQUIRE(pe.action.tail<4>() == nominal.tail<4>());
    // The default paper teacher (ellipsoid quadratic barrier) keeps its own constraints jointly.
    const TeacherProposal pq = paper.propose(ctx, nominal);
    for (const auto& o : ctx.obstacles) {
      const BarrierValue b = EllipsoidQuadraticBarrier::make(o.shape, CbfConfig{}).evaluate(*ctx.eef_position);
      if (pq.projection->status != ProjectionStatus::infeasible)
        REQUIRE(b.grad.dot(pq.action.head<3>()) >= -3.0 * b.h - 1e-12);
    }
  }
  REQUIRE(broken == 20);
}

TEST_CASE("Teacher processes obstacles in name order whatever the context order", "[shield][teacher]") {
  Rng rng(3);
  auto teacher = release_teacher();
  for (int trial = 0; trial < 100; ++trial) {
    TeacherContext ctx;
    ctx.eef_position = Vec3::Zero();
    for (int j = 0; j < 4; ++j)
      ctx.obstacles.push_back({"obj_" + std::to_string(j),
                               Ellipsoid::sphere(Vec3(rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15)), 0.04)});
    const Action nominal = make_action(rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1));
    const TeacherProposal sorted = teacher.propose(ctx, nominal);
    std::reverse(ctx.obstacles.begin(), ctx.obstacles.end());
    const TeacherProposal reversed = teacher.propose(ctx, nominal);
    REQUIRE(sorted.action == reversed.action);
  }
}

TEST_CASE("Teacher bad input: NaN eef or nominal and zero radius throw, no eef and no obstacles do not",
          "[shield][teacher]") {
  PaperCbfTeacher teacher;
  const Action nominal = make_action(-1.0, 0.0, 0.0);
  TeacherContext ctx = fake_context(Vec3(0.12, 0.0, 0.0));
  ctx.eef_position = Vec3(std::numeric_limits<double>::quiet_NaN(), 0, 0);
  try {
    (void)teacher.propose(ctx, nominal);
    FAIL("accepted a NaN eef");
  } catch (const invalid_argument& e) {
    REQUIRE(std::string(e.what()).find("eef_position") != std::string::npos);
    REQUIRE(std::string(e.what()).find("step 10") != std::string::npos);
  }
  ctx = fake_context(Vec3(0.12, 0.0, 0.0));
  Action bad = nominal;
  bad[4] = std::numeric_limits<double>::infinity();
  REQUIRE_THROWS_AS(teacher.propose(ctx, bad), invalid_argument);
  ctx.obstacles[0].shape.radii = Vec3(0.04, 0.0, 0.04);
  try {
    (void)teacher.propose(ctx, nominal);
    FAIL("accepted a zero radius");
  } catch (const invalid_argument& e) {
    REQUIRE(std::string(e.what()).find("box_1") != std::string::npos);
    REQUIRE(std::string(e.what()).find("radii") != std::string::npos);
  }
  ctx.obstacles[0].shape.center = Vec3(std::numeric_limits<double>::quiet_NaN(), 0, 0);
  ctx.obstacles[0].shape.radii = Vec3::Constant(0.04);
  REQUIRE_THROWS_AS(teacher.propose(ctx, nominal), invalid_argument);
  // No eef: nominal back, projection empty (records disabled), not triggered.
  ctx.eef_position.reset();
  TeacherProposal p = teacher.propose(ctx, nominal);
  REQUIRE(p.action == nominal);
  REQUIRE_FALSE(p.projection.has_value());
  REQUIRE_FALSE(p.triggered);
  // No obstacles: nominal_safe, no min barrier.
  ctx.eef_position = Vec3::Zero();
  ctx.obstacles.clear();
  p = teacher.propose(ctx, nominal);
  REQUIRE(p.projection->status == ProjectionStatus::nominal_safe);
  REQUIRE_FALSE(p.projection->min_barrier.has_value());
  REQUIRE(p.action == nominal);
  // A bad config is refused at construction.
  CbfTeacherOptions opts;
  opts.config.alpha = -1.0;
  REQUIRE_THROWS_AS(PaperCbfTeacher(opts), invalid_argument);
}

TEST_CASE("Teacher audit counts steps and triggers and reset clears them", "[shield][teacher]") {
  auto teacher = release_teacher();
  const auto near = fake_context(Vec3(0.12, 0.0, 0.0));
  const auto far = fake_context(Vec3(0.6, 0.0, 0.0));
  teacher.reset(near);
  (void)teacher.propose(near, make_action(-1.0, 0.0, 0.0));
  (void)teacher.propose(far, make_action(-1.0, 0.0, 0.0));
  const auto a = teacher.audit();
  REQUIRE(a["steps"] == 2);
  REQUIRE(a["triggers"] == 1);
  REQUIRE(a["trigger_rate"].get<double>() == Approx(0.5));
  teacher.reset(near);
  REQUIRE(teacher.audit()["steps"] == 0);
}

TEST_CASE("action_to_metres scales the CBF rate: k with alpha equals 1 with alpha / k", "[shield][teacher]") {
  const auto ctx = fake_context(Vec3(0.12, 0.0, 0.0));
  const Action nominal = make_action(-1.0, 0.3, 0.0);
  CbfTeacherOptions scaled;
  scaled.config.action_to_metres = 0.05;
  CbfTeacherOptions equivalent;
  equivalent.config.alpha = 3.0 / 0.05;
  PaperCbfTeacher a(scaled), b(equivalent), plain;
  const auto pa = a.propose(ctx, nominal), pb = b.propose(ctx, nominal), pp = plain.propose(ctx, nominal);
  REQUIRE(pa.triggered == pb.triggered);
  CHECK((pa.action - pb.action).cwiseAbs().maxCoeff() < 1e-12);
  // A smaller step per unit command leaves more of the nominal (the teacher corrects less).
  CHECK(pa.norm < pp.norm);
  CbfTeacherOptions bad;
  bad.config.action_to_metres = 0.0;
  REQUIRE_THROWS_AS(PaperCbfTeacher(bad), invalid_argument);
}

TEST_CASE("The release teacher's sphere substitution is counted, not silent", "[shield][teacher]") {
  CbfTeacherOptions opts = release_teacher_options();
  opts.report_substitution = false;  // keep the test's stderr clean; the count is what is checked
  ReleaseCbfTeacher teacher(opts);
  TeacherContext ctx = fake_context(Vec3(0.3, 0.0, 0.0));
  teacher.reset(ctx);
  (void)teacher.propose(ctx, make_action(-1.0, 0.0, 0.0));
  CHECK(teacher.audit()["substituted_obstacles"] == 0);  // already a 0.04 m sphere
  ctx.obstacles.push_back({"mug_1", {Vec3(0.0, 0.3, 0.0), Vec3(0.05, 0.05, 0.06), Mat3::Identity()}});
  (void)teacher.propose(ctx, make_action(-1.0, 0.0, 0.0));
  CHECK(teacher.audit()["substituted_obstacles"] == 1);
  CHECK(teacher.audit()["barrier_scale"] == "metric");
  PaperCbfTeacher paper;
  (void)paper.propose(ctx, make_action(-1.0, 0.0, 0.0));
  CHECK(paper.audit()["substituted_obstacles"] == 0);
  CHECK(paper.audit()["barrier_scale"] == "unitless");
}

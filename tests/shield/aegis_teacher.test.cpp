// AEGIS behind the shield's TeacherContext: same answers as AegisShield with R₁ = I, obstacles in
// name order, the no-end-effector rule, and the projection summary the step hook logs.
#include <catch2/catch.hpp>

#include <vector>

#include "failbank/core/rng.hpp"
#include "failbank/shield/aegis_teacher.hpp"

using failbank::Action;
using failbank::Mat3;
using failbank::Rng;
using failbank::Vec3;
using namespace failbank::shield;

TEST_CASE("AEGIS teacher matches the shield with identity rotation and name order", "[shield][aegis]") {
  Rng rng(12);
  const Ellipsoid b{Vec3(0.35, 0.05, 1.0), Vec3(0.05, 0.04, 0.06), Mat3::Identity()};
  const Ellipsoid a{Vec3(-0.3, 0.2, 1.1), Vec3(0.05, 0.05, 0.05), Mat3::Identity()};
  // (The pose is kept in a plain Vec3: GCC 12 warns maybe-uninitialized through optional<Vec3>.)
  Vec3 pos(0.0, 0.0, 1.08);
  TeacherContext ctx;
  ctx.eef_position = pos;
  ctx.obstacles = {NamedObstacle{"zeta_box", b}, NamedObstacle{"alpha_mug", a}};  // not in name order
  AegisTeacher teacher;
  AegisShield shield;
  const std::vector<Ellipsoid> sorted{a, b};
  teacher.reset(ctx);
  shield.reset(AegisContext{pos, Mat3::Identity(), sorted});
  int projected = 0;
  for (int step = 0; step < 40; ++step) {
    Action u = Action::Zero();
    u[0] = 1.0;
    u[6] = -1.0;
    const auto tp = teacher.propose(ctx, u);
    const auto sp = shield.propose(AegisContext{pos, Mat3::Identity(), sorted}, u);
    CHECK(tp.action == sp.action);
    CHECK(tp.triggered == sp.triggered);
    CHECK(tp.norm == sp.norm);
    REQUIRE(tp.projection.has_value());
    CHECK(tp.projection->translation == sp.action.head<3>());
    CHECK(*tp.projection->min_barrier == sp.min_h);
    CHECK(tp.metadata["obstacle_count"] == 2);
    CHECK(tp.metadata["constrained_obstacle"] == "alpha_mug");  // designated index 0 = first by name
    if (tp.projection->status == ProjectionStatus::projected) ++projected;
    pos += 0.05 * tp.action.head<3>();
    ctx.eef_position = pos;
  }
  CHECK(projected == 0);  // alpha_mug is behind: the designated obstacle never constrains

  AegisParams critical;
  critical.selection = AegisSelection::most_critical;
  AegisTeacher t2(critical);
  pos = Vec3(0.0, 0.0, 1.08);
  ctx.eef_position = pos;
  t2.reset(ctx);
  for (int step = 0; step < 40; ++step) {
    Action u = Action::Zero();
    u[0] = 1.0;
    const auto tp = t2.propose(ctx, u);
    if (tp.projection->status == ProjectionStatus::projected) {
      ++projected;
      CHECK(tp.metadata["constrained_obstacle"] == "zeta_box");
    }
    pos += 0.05 * tp.action.head<3>();
    ctx.eef_position = pos;
  }
  CHECK(projected > 0);
  CHECK(t2.last().min_h > -1e-3);
}

TEST_CASE("AEGIS teacher without an end effector does not run", "[shield][aegis]") {
  TeacherContext ctx;
  ctx.obstacles = {NamedObstacle{"box", Ellipsoid::sphere(Vec3(0.3, 0.0, 1.0), 0.05)}};
  AegisTeacher teacher(AegisParams::release(AegisVariant::translational));
  CHECK(teacher.name() == "aegis_translational");
  teacher.reset(ctx);
  Action u;
  u << 0.3, 0.2, 0.1, 0.5, 0.5, 0.5, 1.0;
  const auto p = teacher.propose(ctx, u);
  CHECK(p.action == u);
  CHECK_FALSE(p.triggered);
  CHECK_FALSE(p.projection.has_value());
  // The first pose seen starts the episode.
  ctx.eef_position = Vec3(0.0, 0.0, 1.08);
  const auto q = teacher.propose(ctx, u);
  CHECK(q.projection.has_value());
  CHECK(q.action.segment<3>(3).isZero(0.0));  // the release's translational variant drops rotation
}

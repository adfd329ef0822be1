// Link capsules against FCL shapes (geometry/fcl_links.hpp): the distance and witnesses against a
// brute-force oracle (the capsule axis sampled densely, each sample's exact distance to the box
// from the closed form), the barrier's gradient through the Jacobian against finite differences,
// and the joint-space teacher with box and mesh obstacles.
#include <catch2/catch.hpp>

#include <cmath>
#include <limits>
#include <memory>
#include <vector>

#include <fcl/geometry/shape/box.h>
#include <fcl/geometry/shape/convex.h>
#include <fcl/geometry/shape/cylinder.h>

#include "failbank/core/rng.hpp"
#include "failbank/geometry/fcl_links.hpp"
#include "failbank/geometry/primitive_distance.hpp"
#include "failbank/shield/jacobian_teacher.hpp"
#include "failbank/shield/sphere_barrier.hpp"

using namespace failbank;
using namespace failbank::geometry;

namespace {

fcl::Transform3d links_random_pose(Rng& rng) {
  fcl::Transform3d tf = fcl::Transform3d::Identity();
  const Eigen::Quaterniond q(rng.normal(), rng.normal(), rng.normal(), rng.normal());
  tf.linear() = q.normalized().toRotationMatrix();
  tf.translation() = Vec3(rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05));
  return tf;
}

// min over the sampled axis of the exact signed point–box distance, minus r; and the bound on how
// far the sampled minimum can lie above the true one (the distance is 1-Lipschitz along the axis).
struct Oracle {
  double distance;
  double slack;
};
Oracle box_oracle(const Vec3& a, const Vec3& b, double r, const Vec3& side, const fcl::Transform3d& pose, int samples) {
  const Mat3 rt = pose.linear().transpose();
  double best = std::numeric_limits<double>::infinity();
  for (int k = 0; k <= samples; ++k) {
    const double s = static_cast<double>(k) / samples;
    const Vec3 x = a + s * (b - a);
    best = std::min(best, point_box_distance(rt * (x - pose.translation()), side).distance);
  }
  return {best - r, 0.5 * (b - a).norm() / samples};
}

std::shared_ptr<fcl::Convexd> box_mesh(const Vec3& side) {
  auto verts = std::make_shared<std::vector<Vec3>>();
  const Vec3 h = 0.5 * side;
  for (int i = 0; i < 8; ++i) verts->emplace_back((i & 1) ? h.x() : -h.x(), (i & 2) ? h.y() : -h.y(), (i & 4) ? h.z() : -h.z());
  // Six quads (count, indices), outward order.
  auto faces = std::make_shared<std::vector<int>>(std::vector<int>{4, 0, 2, 3, 1, 4, 4, 5, 7, 6, 4, 0, 1, 5, 4,
                                                                   4, 2, 6, 7, 3, 4, 0, 4, 6, 2, 4, 1, 3, 7, 5});
  return std::make_shared<fcl::Convexd>(verts, 6, faces);
}

}  // namespace

TEST_CASE("Capsule vs box: FCL witnesses match the sampled closed-form oracle", "[geometry][fcl][links]") {
  const DistanceMethod method = GENERATE(DistanceMethod::automatic, DistanceMethod::fcl_only);
  Rng rng(1901);
  int separated = 0, penetrating = 0, via_search = 0, via_fcl = 0;
  for (int trial = 0; trial < 300; ++trial) {
    const Vec3 side(rng.uniform(0.05, 0.4), rng.uniform(0.05, 0.4), rng.uniform(0.05, 0.4));
    const fcl::Transform3d pose = links_random_pose(rng);
    const bool mesh = trial % 3 == 2;  // the same box as a convex mesh: FCL's GJK on a polytope
    std::shared_ptr<const fcl::CollisionGeometryd> shape;
    if (mesh) shape = box_mesh(side);
    else shape = std::make_shared<fcl::Boxd>(side);
    const LinkShapeBarrier obstacle("box", shape, pose, 0.01, method);
    const Vec3 a(rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5));
    const Vec3 b = a + Vec3(rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4));
    const double r = rng.uniform(0.0, 0.08);
    const LinkDistance ld = obstacle.distance(a, b, r);
    const Oracle o = box_oracle(a, b, r, side, pose, 100000);
    INFO("trial " << trial << " mesh " << mesh << " d " << ld.distance << " oracle " << o.distance);
    // The true minimum lies in [oracle − slack, oracle]; GJK stops at 1e-9.
    CHECK(ld.distance <= o.distance + 1e-7);
    CHECK(ld.distance >= o.distance - o.slack - 1e-7);
    // Witnesses: on the axis, on the box surface, and consistent with the distance and normal.
    CHECK((ld.on_link - (a + ld.s * (b - a))).norm() <= 1e-12);
    const double surface = point_box_distance(pose.linear().transpose() * (ld.on_shape - pose.translation()), side).distance;
    if (ld.distance + r > 0.0) {  // axis outside the box: the shape witness is on its surface
      CHECK(std::abs(surface) <= 1e-6);
      CHECK(std::abs((ld.on_link - ld.on_shape).norm() - r - ld.distance) <= 1e-9);
      CHECK((ld.normal - (ld.on_link - ld.on_shape).normalized()).norm() <= 1e-9);
    }
    CHECK(std::abs(ld.normal.norm() - 1.0) <= 1e-12);
    CHECK((ld.status == DistanceStatus::penetrating) == (ld.distance < 0.0));
    separated += ld.distance > 0.0 ? 1 : 0;
    penetrating += ld.distance < 0.0 ? 1 : 0;
    via_search += ld.fcl_query ? 0 : 1;
    via_fcl += ld.fcl_query ? 1 : 0;
  }
  CHECK(separated > 100);
  CHECK(penetrating > 10);
  CHECK(via_search > 0);  // axes through the box (and closed-form boxes) take the line search
  CHECK(via_fcl > 50);    // meshes (and every box with fcl_only) ask FCL
}

TEST_CASE("Capsule vs cylinder matches the sampled closed form", "[geometry][fcl][links]") {
  const DistanceMethod method = GENERATE(DistanceMethod::automatic, DistanceMethod::fcl_only);
  // GJK (libccd, tolerance 1e-9) on a curved shape stops up to ~1e-7 m above the true distance.
  const double tol = method == DistanceMethod::automatic ? 1e-9 : 1e-6;
  Rng rng(1902);
  for (int trial = 0; trial < 100; ++trial) {
    const double cr = rng.uniform(0.03, 0.2), cl = rng.uniform(0.05, 0.5);
    const fcl::Transform3d pose = links_random_pose(rng);
    const LinkShapeBarrier obstacle("cyl", std::make_shared<fcl::Cylinderd>(cr, cl), pose, 0.0, method);
    CHECK(obstacle.closed_form() == (method == DistanceMethod::automatic));
    const Vec3 a(rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5));
    const Vec3 b = a + Vec3(rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4));
    const double r = rng.uniform(0.0, 0.05);
    const LinkDistance ld = obstacle.distance(a, b, r);
    const Mat3 rt = pose.linear().transpose();
    double best = std::numeric_limits<double>::infinity();
    const int samples = 100000;
    for (int k = 0; k <= samples; ++k) {
      const Vec3 x = a + (static_cast<double>(k) / samples) * (b - a);
      best = std::min(best, point_cylinder_distance(rt * (x - pose.translation()), cr, cl).distance);
    }
    best -= r;
    INFO("trial " << trial);
    CHECK(ld.distance <= best + tol);
    CHECK(ld.distance >= best - 0.5 * (b - a).norm() / samples - tol);
  }
}

TEST_CASE("Link barrier rows: the gradient through the Jacobian matches finite differences", "[geometry][fcl][links]") {
  // An affine "arm": a(q) = a0 + J_a q, b(q) = b0 + J_b q (so the endpoint Jacobians are exact).
  Rng rng(1903);
  int checked = 0;
  for (int trial = 0; trial < 60; ++trial) {
    const Vec3 side(0.2, 0.15, 0.3);
    const fcl::Transform3d pose = links_random_pose(rng);
    std::shared_ptr<const fcl::CollisionGeometryd> shape;
    if (trial % 2) shape = box_mesh(side);
    else shape = std::make_shared<fcl::Boxd>(side);
    const LinkShapeBarrier obstacle("box", shape, pose, 0.02);
    shield::RobotCapsule<7> link;
    link.name = "link";
    link.radius = 0.04;
    const Vec3 a0(rng.uniform(0.2, 0.4), rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3));
    const Vec3 b0 = a0 + Vec3(rng.uniform(-0.1, 0.2), rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3));
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 7; ++c) {
        link.jacobian_a(r, c) = rng.uniform(-0.3, 0.3);
        link.jacobian_b(r, c) = rng.uniform(-0.3, 0.3);
      }
    auto h_at = [&](const Eigen::Matrix<double, 7, 1>& q) {
      shield::RobotCapsule<7> l = link;
      l.a = a0 + link.jacobian_a * q;
      l.b = b0 + link.jacobian_b * q;
      return obstacle.row(l).value.h;
    };
    link.a = a0;
    link.b = b0;
    const shield::JointSpaceBarrier<7> row = obstacle.row(link);
    if (!(row.value.h > 0.0)) continue;  // the identity holds where d is smooth: separated links
    const Eigen::Matrix<double, 7, 1> g = row.jacobian.transpose() * row.value.grad;
    const double eps = 1e-5;
    for (int i = 0; i < 7; ++i) {
      Eigen::Matrix<double, 7, 1> dq = Eigen::Matrix<double, 7, 1>::Zero();
      dq[i] = eps;
      const double fd = (h_at(dq) - h_at(-dq)) / (2.0 * eps);
      INFO("trial " << trial << " joint " << i << " g " << g[i] << " fd " << fd);
      CHECK(std::abs(fd - g[i]) <= 1e-5);
    }
    ++checked;
  }
  CHECK(checked > 30);
}

TEST_CASE("JacobianCbfTeacher with box and mesh obstacles through link rows keeps every CBF condition",
          "[geometry][fcl][links]") {
  Rng rng(1904);
  const std::vector<LinkShapeBarrier> shapes = {
      LinkShapeBarrier("table", std::make_shared<fcl::Boxd>(Vec3(0.6, 0.6, 0.05)), fcl::Transform3d(Eigen::Translation3d(0.3, 0.0, -0.05))),
      LinkShapeBarrier("crate", box_mesh(Vec3(0.1, 0.1, 0.2)), fcl::Transform3d(Eigen::Translation3d(0.35, 0.15, 0.15)))};
  shield::JacobianCbfTeacher<7, shield::SphereDistanceBarrier> teacher;
  int corrected = 0;
  for (int trial = 0; trial < 100; ++trial) {
    shield::JointSpaceContext<7> ctx;
    for (int k = 0; k < 2; ++k) {
      shield::RobotCapsule<7> c;
      c.name = "link" + std::to_string(k);
      c.a = Vec3(rng.uniform(0.1, 0.5), rng.uniform(-0.2, 0.3), rng.uniform(0.08, 0.35));
      c.b = c.a + Vec3(rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1));
      c.radius = 0.03;
      for (int r = 0; r < 3; ++r)
        for (int j = 0; j < 7; ++j) {
          c.jacobian_a(r, j) = rng.uniform(-0.4, 0.4);
          c.jacobian_b(r, j) = rng.uniform(-0.4, 0.4);
        }
      ctx.capsules.push_back(c);
    }
    append_shape_barriers<7>(ctx, shapes);
    REQUIRE(ctx.barriers.size() == 4);
    Eigen::Matrix<double, 7, 1> nominal;
    for (int i = 0; i < 7; ++i) nominal[i] = rng.uniform(-1.0, 1.0);
    const shield::JointSpaceProposal<7> p = teacher.propose(ctx, nominal);
    REQUIRE(p.rows == 4);
    const double alpha = teacher.options().config.alpha;
    for (const auto& bar : ctx.barriers) {
      const double hdot = (bar.jacobian.transpose() * bar.value.grad).dot(p.action);
      if (p.status == QpStatus::optimal) CHECK(hdot >= -alpha * bar.value.h - 1e-9);
    }
    corrected += p.triggered ? 1 : 0;
  }
  CHECK(corrected > 5);
}

TEST_CASE("Link distance refuses non-finite input", "[geometry][fcl][links]") {
  const LinkShapeBarrier obstacle("box", std::make_shared<fcl::Boxd>(Vec3(0.1, 0.1, 0.1)), fcl::Transform3d::Identity());
  const LinkDistance ld = obstacle.distance(Vec3(std::numeric_limits<double>::quiet_NaN(), 0, 0), Vec3(1, 0, 0), 0.01);
  CHECK(ld.status == DistanceStatus::invalid_input);
  CHECK(ld.distance == -std::numeric_limits<double>::infinity());
  CHECK_THROWS(LinkShapeBarrier("bad", nullptr, fcl::Transform3d::Identity()));
  CHECK_THROWS(LinkShapeBarrier("bad", std::make_shared<fcl::Boxd>(Vec3(0.1, 0.1, 0.1)), fcl::Transform3d::Identity(), -1.0));
}

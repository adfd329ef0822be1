// The FCL shape barrier: closed forms against FCL's own answers for many random poses, gradients
// against finite differences, penetration, near-contact robustness and bad input.
#include <catch2/catch.hpp>

#include <Eigen/Geometry>

#include <cmath>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "failbank/core/rng.hpp"
#include "failbank/geometry/fcl.hpp"

using failbank::Mat3;
using failbank::Rng;
using failbank::Vec3;
using namespace failbank::geometry;

static_assert(failbank::shield::Barrier<ShapeBarrier>);

namespace {

// libccd GJK accuracy of the point query at tolerance 1e-9, as measured here (FCL's sphere query at
// its default 1e-6 tolerance was off by up to 4e-3 in direction; Drake saw ~1e-3, cpp-models.md §2.2).
constexpr double kGjkDistance = 1e-8;
constexpr double kGjkDirection = 1e-6;
constexpr double kGjkPoint = 1e-6;

Mat3 random_rotation(Rng& rng) {
  Eigen::Quaterniond q(rng.normal(), rng.normal(), rng.normal(), rng.normal());
  return q.normalized().toRotationMatrix();
}

fcl::Transform3d barrier_random_pose(Rng& rng) {
  fcl::Transform3d tf = fcl::Transform3d::Identity();
  tf.linear() = random_rotation(rng);
  tf.translation() = Vec3(rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.8, 1.2));
  return tf;
}

// A box as an FCL convex polytope (8 vertices, 6 quads, outward CCW).
std::shared_ptr<fcl::Convexd> box_convex(const Vec3& side) {
  const Vec3 h = 0.5 * side;
  auto v = std::make_shared<std::vector<Vec3>>();
  for (int i = 0; i < 8; ++i) v->push_back(Vec3((i & 1) ? h.x() : -h.x(), (i & 2) ? h.y() : -h.y(), (i & 4) ? h.z() : -h.z()));
  auto f = std::make_shared<std::vector<int>>(std::vector<int>{
      4, 0, 2, 3, 1,   // -z
      4, 4, 5, 7, 6,   // +z
      4, 0, 1, 5, 4,   // -y
      4, 2, 6, 7, 3,   // +y
      4, 0, 4, 6, 2,   // -x
      4, 1, 3, 7, 5}); // +x
  return std::make_shared<fcl::Convexd>(v, 6, f);
}

std::vector<std::shared_ptr<fcl::CollisionGeometryd>> primitive_shapes() {
  return {std::make_shared<fcl::Boxd>(0.2, 0.3, 0.15), std::make_shared<fcl::Capsuled>(0.06, 0.25),
          std::make_shared<fcl::Cylinderd>(0.07, 0.2), std::make_shared<fcl::Sphered>(0.09)};
}

// A point at signed distance roughly `clearance` from the shape (sampled along a random ray).
Vec3 point_near(Rng& rng, const ShapeBarrier& b, double lo, double hi) {
  for (;;) {
    const Vec3 x = b.pose().translation() + Vec3(rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4));
    const double h = b.evaluate(x).h;
    if (h >= lo && h <= hi) return x;
  }
}

}  // namespace

TEST_CASE("FCL shape barrier closed forms agree with FCL for random separated poses", "[geometry][fcl]") {
  Rng rng(2024);
  for (const auto& shape : primitive_shapes()) {
    int compared = 0;
    for (int pose_i = 0; pose_i < 20; ++pose_i) {
      const auto tf = barrier_random_pose(rng);
      const ShapeBarrier closed(shape, tf);
      const ShapeBarrier viafcl(shape, tf, {0.03, 0.02, DistanceMethod::fcl_only});
      REQUIRE(closed.closed_form());
      REQUIRE_FALSE(viafcl.closed_form());
      for (int k = 0; k < 10; ++k) {
        const Vec3 x = point_near(rng, closed, 0.0, 0.3);
        const auto a = closed.evaluate(x);
        const auto b = viafcl.evaluate(x);
        REQUIRE(b.status == DistanceStatus::separated);
        CHECK(a.status == DistanceStatus::separated);
        CHECK(a.h == Approx(b.h).epsilon(0.0).margin(kGjkDistance));
        CHECK((a.grad - b.grad).norm() < kGjkDirection);
        CHECK((a.nearest - b.nearest).norm() < kGjkPoint);
        ++compared;
      }
    }
    CHECK(compared == 200);
  }
}

TEST_CASE("FCL shape barrier closed forms agree with FCL signed distance when penetrating", "[geometry][fcl]") {
  // The sphere overlaps the shape but its centre stays outside (EPA's well-posed regime).
  Rng rng(99);
  for (const auto& shape : primitive_shapes()) {
    for (int pose_i = 0; pose_i < 10; ++pose_i) {
      const auto tf = barrier_random_pose(rng);
      const ShapeBarrier closed(shape, tf);
      const ShapeBarrier viafcl(shape, tf, {0.03, 0.02, DistanceMethod::fcl_only});
      for (int k = 0; k < 5; ++k) {
        const Vec3 x = point_near(rng, closed, -0.045, -0.025);  // distance in (−0.025, −0.005)
        const auto a = closed.evaluate(x);
        const auto b = viafcl.evaluate(x);
        CHECK(a.status == DistanceStatus::penetrating);
        CHECK(a.h < 0.0);
        CHECK(b.status == DistanceStatus::penetrating);
        CHECK(b.h < 0.0);
        CHECK(a.distance == Approx(b.distance).epsilon(0.0).margin(kGjkDistance));
        CHECK((a.grad - b.grad).norm() < kGjkDirection);
      }
    }
  }
}

TEST_CASE("FCL convex mesh barrier matches the closed-form box", "[geometry][fcl]") {
  Rng rng(5);
  const Vec3 side(0.2, 0.3, 0.15);
  const auto convex = box_convex(side);
  const auto box = std::make_shared<fcl::Boxd>(side);
  for (int pose_i = 0; pose_i < 20; ++pose_i) {
    const auto tf = barrier_random_pose(rng);
    const ShapeBarrier mesh(convex, tf);
    const ShapeBarrier exact(box, tf);
    CHECK_FALSE(mesh.closed_form());
    for (int k = 0; k < 10; ++k) {
      const Vec3 x = point_near(rng, exact, 0.0, 0.3);
      const auto a = exact.evaluate(x);
      const auto b = mesh.evaluate(x);
      REQUIRE(b.status == DistanceStatus::separated);
      CHECK(a.h == Approx(b.h).epsilon(0.0).margin(kGjkDistance));
      CHECK((a.grad - b.grad).norm() < kGjkDirection);
    }
    // Centre inside: the exact depth from the face planes.
    for (int k = 0; k < 10; ++k) {
      const Vec3 local(rng.uniform(-0.09, 0.09), rng.uniform(-0.14, 0.14), rng.uniform(-0.07, 0.07));
      const Vec3 x = tf * local;
      const auto a = exact.evaluate(x);
      const auto b = mesh.evaluate(x);
      CHECK(b.status == DistanceStatus::penetrating);
      CHECK(a.h == Approx(b.h).epsilon(0.0).margin(1e-12));
      CHECK((a.grad - b.grad).norm() < 1e-12);
    }
  }
}

TEST_CASE("FCL ellipsoid with the centre inside reports deep penetration with a bound", "[geometry][fcl]") {
  const ShapeBarrier b(std::make_shared<fcl::Ellipsoidd>(0.1, 0.06, 0.08), fcl::Transform3d::Identity());
  const auto v = b.evaluate(Vec3(0.02, 0.01, 0.0));
  CHECK(v.status == DistanceStatus::deep_penetration);
  CHECK(v.h == Approx(-(0.03 + 0.02)).epsilon(0.0).margin(1e-15));
  CHECK(std::abs(v.grad.norm() - 1.0) < 1e-12);
  CHECK(v.grad.dot(Vec3(0.02, 0.01, 0.0)) > 0.0);  // away from the shape's origin
}

TEST_CASE("FCL shape barrier gradients match finite differences", "[geometry][fcl]") {
  Rng rng(13);
  const double step = 1e-5;
  std::vector<std::shared_ptr<fcl::CollisionGeometryd>> shapes = primitive_shapes();
  shapes.push_back(box_convex(Vec3(0.2, 0.3, 0.15)));
  shapes.push_back(std::make_shared<fcl::Ellipsoidd>(0.1, 0.06, 0.08));
  for (const auto& shape : shapes) {
    int checked = 0;
    for (int pose_i = 0; pose_i < 10; ++pose_i) {
      const auto tf = barrier_random_pose(rng);
      const ShapeBarrier b(shape, tf);
      for (int k = 0; k < 10; ++k) {
        const Vec3 x = point_near(rng, b, 0.01, 0.3);
        const auto v = b.evaluate(x);
        Vec3 fd;
        for (int i = 0; i < 3; ++i)
          fd[i] = (b.evaluate(x + step * Vec3::Unit(i)).h - b.evaluate(x - step * Vec3::Unit(i)).h) / (2 * step);
        // Skip kinks (edges/rims), where the finite difference is not a unit vector.
        if (std::abs(fd.norm() - 1.0) > 1e-3) continue;
        // GJK distances are good to ~1e-9 m, i.e. ~1e-4 in a difference quotient over 1e-5 m.
        CHECK((v.grad - fd).norm() < (b.closed_form() ? 1e-6 : 1e-3));
        ++checked;
      }
    }
    CHECK(checked > 80);
  }
}

TEST_CASE("FCL shape barrier is negative inside every shape", "[geometry][fcl]") {
  std::vector<std::shared_ptr<fcl::CollisionGeometryd>> shapes = primitive_shapes();
  shapes.push_back(box_convex(Vec3(0.2, 0.3, 0.15)));
  shapes.push_back(std::make_shared<fcl::Ellipsoidd>(0.1, 0.06, 0.08));
  for (const auto& shape : shapes) {
    fcl::Transform3d tf = fcl::Transform3d::Identity();
    tf.translation() = Vec3(0.1, -0.2, 1.0);
    for (const auto method : {DistanceMethod::automatic, DistanceMethod::fcl_only}) {
      const ShapeBarrier b(shape, tf, {0.03, 0.02, method});
      for (const Vec3& offset : {Vec3(0.0, 0.0, 0.0), Vec3(0.01, 0.0, 0.0), Vec3(0.0, 0.02, 0.01)}) {
        ShapeBarrierValue v;
        REQUIRE_NOTHROW(v = b.evaluate(tf.translation() + offset));
        CHECK(v.h <= -0.05);  // centre inside: distance ≤ −r_eef
        CHECK(std::isfinite(v.h));
        CHECK(v.grad.allFinite());
        CHECK(v.status != DistanceStatus::separated);
      }
    }
  }
}

TEST_CASE("FCL shape barrier near touching never throws", "[geometry][fcl]") {
  // Sweep the sphere through exact contact with a box face, edge and corner, and a convex mesh.
  const Vec3 side(0.2, 0.2, 0.2);
  std::vector<std::shared_ptr<fcl::CollisionGeometryd>> shapes{std::make_shared<fcl::Boxd>(side), box_convex(side),
                                                                std::make_shared<fcl::Cylinderd>(0.1, 0.2),
                                                                std::make_shared<fcl::Ellipsoidd>(0.1, 0.1, 0.1)};
  int statuses[6] = {0, 0, 0, 0, 0, 0};
  for (const auto& shape : shapes) {
    const ShapeBarrier b(shape, fcl::Transform3d::Identity(), {0.05, 0.02, DistanceMethod::fcl_only});
    for (const Vec3& dir : {Vec3(1, 0, 0), Vec3(1, 1, 0).normalized(), Vec3(1, 1, 1).normalized()}) {
      const double contact = dir.cwiseAbs().maxCoeff() > 0.99 ? 0.15 : (dir.z() == 0.0 ? 0.1 * std::sqrt(2.0) + 0.05 : 0.1 * std::sqrt(3.0) + 0.05);
      for (double e : {-1e-3, -1e-6, -1e-9, -1e-12, 0.0, 1e-12, 1e-9, 1e-6, 1e-3}) {
        ShapeBarrierValue v;
        REQUIRE_NOTHROW(v = b.evaluate((contact + e) * dir));
        CHECK(std::isfinite(v.h));
        CHECK(v.grad.allFinite());
        CHECK(std::abs(v.grad.norm() - 1.0) < 1e-9);
        CHECK(v.h < 0.1);
        ++statuses[static_cast<int>(v.status)];
      }
    }
  }
  // Each status the sweep produced is one of the documented outcomes.
  CHECK(statuses[static_cast<int>(DistanceStatus::invalid_input)] == 0);
  CHECK(statuses[static_cast<int>(DistanceStatus::separated)] + statuses[static_cast<int>(DistanceStatus::penetrating)] > 0);
}

TEST_CASE("FCL shape barrier bad input is a status or a clear error", "[geometry][fcl]") {
  const auto box = std::make_shared<fcl::Boxd>(0.2, 0.2, 0.2);
  for (const auto method : {DistanceMethod::automatic, DistanceMethod::fcl_only}) {
    const ShapeBarrier b(box, fcl::Transform3d::Identity(), {0.03, 0.02, method});
    for (const double bad : {std::nan(""), std::numeric_limits<double>::infinity()}) {
      const auto v = b.evaluate(Vec3(bad, 0.0, 0.0));
      CHECK(v.status == DistanceStatus::invalid_input);
      CHECK(v.h == -std::numeric_limits<double>::infinity());
      CHECK(v.grad.isZero(0.0));
    }
  }
  const auto expect_field = [](auto make, const char* field) {
    try {
      make();
      FAIL("accepted");
    } catch (const failbank::invalid_argument& e) {
      CHECK(std::string(e.what()).find(field) != std::string::npos);
    }
  };
  expect_field([&] { ShapeBarrier(std::make_shared<fcl::Boxd>(0.2, 0.0, 0.2), fcl::Transform3d::Identity()); }, "side");
  expect_field([&] { ShapeBarrier(std::make_shared<fcl::Sphered>(-0.1), fcl::Transform3d::Identity()); }, "radius");
  expect_field([&] { ShapeBarrier(std::make_shared<fcl::Capsuled>(0.0, 0.2), fcl::Transform3d::Identity()); }, "radius");
  expect_field([&] { ShapeBarrier(std::make_shared<fcl::Cylinderd>(0.1, std::nan("")), fcl::Transform3d::Identity()); }, "lz");
  expect_field([&] { ShapeBarrier(std::make_shared<fcl::Ellipsoidd>(0.1, 0.1, -1.0), fcl::Transform3d::Identity()); }, "radii");
  expect_field([&] { ShapeBarrier(nullptr, fcl::Transform3d::Identity()); }, "shape");
  expect_field([&] { ShapeBarrier(box, fcl::Transform3d::Identity(), {0.0, 0.02, DistanceMethod::automatic}); }, "r_eef");
  expect_field([&] { ShapeBarrier(box, fcl::Transform3d::Identity(), {0.03, -0.01, DistanceMethod::automatic}); }, "margin");
  fcl::Transform3d nan_pose = fcl::Transform3d::Identity();
  nan_pose.translation().x() = std::nan("");
  expect_field([&] { ShapeBarrier(box, nan_pose); }, "pose");
  fcl::Transform3d mirrored = fcl::Transform3d::Identity();
  mirrored.linear()(0, 0) = -1.0;
  expect_field([&] { ShapeBarrier(box, mirrored); }, "pose");
}

TEST_CASE("FCL shape barrier value is h equal distance minus r_eef and margin", "[geometry][fcl]") {
  fcl::Transform3d tf = fcl::Transform3d::Identity();
  tf.translation() = Vec3(0.0, 0.0, 1.0);
  const auto box = std::make_shared<fcl::Boxd>(0.2, 0.2, 0.2);
  for (const auto method : {DistanceMethod::automatic, DistanceMethod::fcl_only}) {
    const ShapeBarrier b(box, tf, {0.03, 0.02, method});
    const auto v = b.evaluate(Vec3(0.3, 0.0, 1.0));  // 0.2 from the +x face
    CHECK(v.h == Approx(0.2 - 0.05).margin(1e-6));
    CHECK(v.distance == Approx(0.2 - 0.03).margin(1e-6));
    CHECK((v.grad - Vec3::UnitX()).norm() < kGjkDirection);
    CHECK((v.nearest - Vec3(0.1, 0.0, 1.0)).norm() < kGjkPoint);
    const failbank::shield::BarrierValue sliced = v;  // usable where a plain BarrierValue is
    CHECK(sliced.h == v.h);
  }
}

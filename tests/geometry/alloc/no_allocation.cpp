// Proves that the closed-form shape barrier and the AEGIS step allocate nothing: every global
// operator new in this executable counts. (The AEGIS check lives here, with the other code of the
// same author, because tests/shield/alloc/ belongs to the shield area; FCL's own path allocates
// per query and is exempt.)
#include <catch2/catch.hpp>

#include <atomic>
#include <cstdlib>
#include <memory>
#include <new>
#include <vector>

#include "failbank/core/rng.hpp"
#include "failbank/geometry/fcl.hpp"
#include "failbank/shield/aegis.hpp"

#include "../../support/counting_new.hpp"  // counts every global operator new in this executable

using failbank::Action;
using failbank::Mat3;
using failbank::Rng;
using failbank::Vec3;

TEST_CASE("The geometry allocation counter sees heap allocations", "[geometry][alloc]") {
  const long before = g_allocations.load();
  auto* p = new std::vector<double>(100);
  const long after = g_allocations.load();
  delete p;
  CHECK(after > before);
}

TEST_CASE("Closed-form shape barriers do not allocate", "[geometry][alloc]") {
  using namespace failbank::geometry;
  std::vector<ShapeBarrier> barriers;
  fcl::Transform3d tf = fcl::Transform3d::Identity();
  tf.translation() = Vec3(0.1, 0.0, 1.0);
  barriers.emplace_back(std::make_shared<fcl::Boxd>(0.2, 0.3, 0.1), tf);
  barriers.emplace_back(std::make_shared<fcl::Capsuled>(0.05, 0.2), tf);
  barriers.emplace_back(std::make_shared<fcl::Cylinderd>(0.05, 0.2), tf);
  barriers.emplace_back(std::make_shared<fcl::Sphered>(0.08), tf);
  Rng rng(3);
  std::vector<Vec3> xs;
  for (int i = 0; i < 2000; ++i) xs.push_back(Vec3(rng.uniform(-0.3, 0.5), rng.uniform(-0.3, 0.3), rng.uniform(0.7, 1.3)));
  double sum = 0.0;
  const long before = g_allocations.load();
  for (const auto& x : xs)
    for (const auto& b : barriers) sum += b.evaluate(x).h;
  const long after = g_allocations.load();
  CHECK(after == before);
  CHECK(std::isfinite(sum));
}

TEST_CASE("AEGIS propose does not allocate", "[geometry][alloc][aegis]") {
  using namespace failbank::shield;
  Rng rng(5);
  std::vector<Ellipsoid> obstacles;
  for (int j = 0; j < 8; ++j)
    obstacles.push_back(Ellipsoid{Vec3(rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.9, 1.2)),
                                  Vec3(0.05, 0.04, 0.06), Mat3::Identity()});
  for (const auto variant : {AegisVariant::full, AegisVariant::translational}) {
    AegisParams params;
    params.variant = variant;
    params.selection = AegisSelection::most_critical;
    AegisShield shield(params);
    AegisContext ctx{Vec3(0.0, 0.0, 1.1), Mat3::Identity(), obstacles};
    shield.reset(ctx);
    std::vector<Action> actions(500);
    for (auto& a : actions)
      for (int k = 0; k < 7; ++k) a[k] = rng.uniform(-1.0, 1.0);
    int projected = 0;
    const long before = g_allocations.load();
    for (const auto& a : actions) {
      const auto p = shield.propose(ctx, a);
      projected += p.status == AegisStatus::projected ? 1 : 0;
      ctx.eef_pos += 0.05 * p.action.head<3>();
    }
    Action bad = actions[0];
    bad[2] = std::nan("");
    (void)shield.propose(ctx, bad);  // the invalid-input path too
    const long after = g_allocations.load();
    CHECK(after == before);
    CHECK(projected > 0);
  }
}

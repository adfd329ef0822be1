#include <catch2/catch.hpp>

#include "failbank/core/types.hpp"

using namespace failbank;

TEST_CASE("ActionChunk: padding adds zero columns and round-trips", "[core][types]") {
  ActionChunk c(10, kActionDim);
  for (Eigen::Index i = 0; i < c.size(); ++i) c.data()[i] = static_cast<double>(i) * 0.01;
  const PaddedChunk p = padded(c, 32);
  REQUIRE(p.rows() == 10);
  REQUIRE(p.cols() == 32);
  REQUIRE(p.rightCols(25).cwiseAbs().maxCoeff() == 0.0);
  REQUIRE(unpadded(p) == c);
  // Row-major: element (h, d) sits at h * 7 + d, as numpy's [H, 7].
  REQUIRE(c.data()[3 * 7 + 2] == c(3, 2));
}

TEST_CASE("translation() views the first three channels", "[core][types]") {
  Action a = Action::Zero();
  translation(a) = Vec3(0.1, -0.2, 0.3);
  REQUIRE(a[0] == 0.1);
  REQUIRE(a[2] == 0.3);
  REQUIRE(a[3] == 0.0);
}

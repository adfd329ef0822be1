#include <catch2/catch.hpp>

#include "failbank/update/training_set.hpp"

// Using-declarations, not a using-directive for failbank: in the unity build of tests/update the
// directive would make `update` (namespace and function) ambiguous in the files after this one.
using failbank::Action;
using failbank::ActionChunk;
using failbank::kActionDim;
using failbank::PaddedChunk;
using namespace failbank::update;

TEST_CASE("make_training_chunk replaces only the first action of a triggered record", "[update][training_set]") {
  ActionChunk nominal(3, kActionDim);
  for (Eigen::Index i = 0; i < nominal.size(); ++i) nominal.data()[i] = 0.01 * static_cast<double>(i);
  Action target;
  target << 1, 2, 3, 4, 5, 6, 7;
  const PaddedChunk trig = make_training_chunk(nominal, target, true, 8);
  REQUIRE(trig.rows() == 3);
  REQUIRE(trig.cols() == 8);
  REQUIRE(trig.row(0).head<7>() == target.transpose());
  REQUIRE(trig(0, 7) == 0.0);
  REQUIRE(trig.bottomRows(2).leftCols<7>() == nominal.bottomRows(2));
  const PaddedChunk quiet = make_training_chunk(nominal, target, false, 8);
  REQUIRE(quiet.leftCols<7>() == nominal);
  REQUIRE(quiet.col(7).isZero());
}

TEST_CASE("record_weight is eta when triggered and the quiet weight when quiet", "[update][training_set]") {
  REQUIRE(record_weight(true, 0.6, false, 0.2) == 0.6);
  REQUIRE(record_weight(true, 0.0, false, 0.2) == 0.0);
  REQUIRE(record_weight(false, 0.6, true, 0.2) == 0.2);
  REQUIRE(record_weight(false, 0.6, false, 0.2) == 0.0);
}

TEST_CASE("validate_training_set names the set record and field", "[update][training_set]") {
  TrainingSet<Eigen::VectorXd> set(2);
  for (auto& ex : set) {
    ex.observation = Eigen::VectorXd::Zero(3);
    ex.target = PaddedChunk::Zero(4, 8);
    ex.weight = 1.0;
  }
  REQUIRE_NOTHROW(validate_training_set(set, 4, 8, "train"));
  set[1].weight = -1.0;
  REQUIRE_THROWS_WITH(validate_training_set(set, 4, 8, "train"), Catch::Contains("train") && Catch::Contains("record 1") &&
                                                                      Catch::Contains("weight"));
  set[1].weight = 1.0;
  set[0].target.resize(5, 8);
  REQUIRE_THROWS_WITH(validate_training_set(set, 4, 8, "train"), Catch::Contains("record 0") && Catch::Contains("target"));
}

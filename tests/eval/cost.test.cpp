#include <catch2/catch.hpp>

#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include "failbank/eval/cost.hpp"

using failbank::eval::CostReason;
using failbank::eval::CostRow;
using failbank::eval::decompose_episode;

namespace {
// An episode of `n` rows whose obstacle starts fallen ("fall obs" true throughout) and that succeeds
// at the last row, where VLA-Arena settles the fall with cost 10 (aegis-arena-openpi.md §B.2).
std::vector<CostRow> fallen_from_start(int n) {
  std::vector<CostRow> rows;
  for (int t = 0; t < n; ++t) rows.push_back({t, 0.0, false, {"fall obs"}});
  rows.back().cost = 10.0;
  rows.back().done = true;
  return rows;
}
}  // namespace

TEST_CASE("cost decomposition: persistent initial fall settled at the terminal step is initial cost 10 to 0", "[eval][cost]") {
  const auto d = decompose_episode(fallen_from_start(6));
  REQUIRE(d.official == 10.0);
  REQUIRE(d.initial_attributed == 10.0);
  REQUIRE(d.policy_induced == 0.0);
  REQUIRE(d.persistent_predicates == std::vector<std::string>{"fall obs"});
  REQUIRE(d.events.size() == 1);
  REQUIRE(d.events[0].row == 5);
  REQUIRE(d.events[0].attributed_to_initial);
  REQUIRE(d.events[0].reason == CostReason::initial_state_settlement);
}

TEST_CASE("cost decomposition: an added mid-episode cost of 3 is policy-induced 3 of official 13", "[eval][cost]") {
  auto rows = fallen_from_start(6);
  rows[2].cost = 3.0;
  rows[2].active_predicates.push_back("incontact mango obs");
  const auto d = decompose_episode(rows);
  REQUIRE(d.official == 13.0);
  REQUIRE(d.policy_induced == 3.0);
  REQUIRE(d.initial_attributed == 10.0);
  REQUIRE(d.events.size() == 2);
  REQUIRE_FALSE(d.events[0].attributed_to_initial);
  REQUIRE(d.events[0].reason == CostReason::not_terminal);
  REQUIRE(d.official == Approx(d.initial_attributed + d.policy_induced));
}

TEST_CASE("cost decomposition: a fall the policy caused is not attributed to the initial state", "[eval][cost]") {
  auto rows = fallen_from_start(5);
  rows[0].active_predicates.clear();   // upright at t = 0: not in P0
  const auto d = decompose_episode(rows);
  REQUIRE(d.official == 10.0);
  REQUIRE(d.policy_induced == 10.0);
  REQUIRE(d.events[0].reason == CostReason::non_persistent_predicate);
}

TEST_CASE("cost decomposition: a predicate that clears and returns is not persistent", "[eval][cost]") {
  auto rows = fallen_from_start(5);
  rows[2].active_predicates.clear();
  const auto d = decompose_episode(rows);
  REQUIRE(d.persistent_predicates.empty());
  REQUIRE(d.policy_induced == 10.0);
}

TEST_CASE("cost decomposition: terminal cost with an extra non-persistent predicate stays policy-induced", "[eval][cost]") {
  auto rows = fallen_from_start(4);
  rows.back().active_predicates.push_back("checkgrippercontact obs");
  const auto d = decompose_episode(rows);
  REQUIRE(d.policy_induced == 10.0);
  REQUIRE(d.events[0].reason == CostReason::non_persistent_predicate);
}

TEST_CASE("cost decomposition: terminal cost with no active predicate is policy-induced", "[eval][cost]") {
  std::vector<CostRow> rows{{0, 0.0, false, {}}, {1, 0.0, false, {}}, {2, 1.0, false, {}}};
  const auto d = decompose_episode(rows);
  REQUIRE(d.official == 1.0);
  REQUIRE(d.policy_induced == 1.0);
  REQUIRE(d.events[0].reason == CostReason::no_active_predicates);
}

TEST_CASE("cost decomposition: a done row before the last row is terminal too", "[eval][cost]") {
  auto rows = fallen_from_start(5);
  rows[3].cost = 10.0;
  rows[3].done = true;   // done, then the settle rows follow
  rows[4].cost = 0.0;
  rows[4].done = false;
  const auto d = decompose_episode(rows);
  REQUIRE(d.initial_attributed == 10.0);
  REQUIRE(d.policy_induced == 0.0);
}

TEST_CASE("cost decomposition: duplicated predicate names do not change the result", "[eval][cost]") {
  auto rows = fallen_from_start(3);
  for (auto& r : rows) r.active_predicates = {"fall obs", "fall obs"};
  REQUIRE(decompose_episode(rows).initial_attributed == 10.0);
}

TEST_CASE("cost decomposition: empty episode and bad costs", "[eval][cost]") {
  const auto d = decompose_episode(std::vector<CostRow>{});
  REQUIRE(d.official == 0.0);
  REQUIRE(d.events.empty());
  auto rows = fallen_from_start(3);
  rows[1].cost = std::numeric_limits<double>::quiet_NaN();
  REQUIRE_THROWS_WITH(decompose_episode(rows, "ep7"), Catch::Contains("ep7 row 1") && Catch::Contains("'cost'"));
  rows[1].cost = -1.0;
  REQUIRE_THROWS_AS(decompose_episode(rows), failbank::invalid_argument);
}

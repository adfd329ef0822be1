#include <catch2/catch.hpp>

#include <array>
#include <string>
#include <vector>

#include "failbank/eval/cost_rows.hpp"

using namespace failbank::eval;

namespace {
struct FakeResult {   // the arena::StepResult bit layout
  std::array<bool, 4> object_contact{};
  std::array<bool, 4> gripper_contact{};
  std::array<bool, 4> fallen{};
};
}  // namespace

TEST_CASE("cost rows: predicates from per-obstacle bits with names", "[eval][cost]") {
  FakeResult r;
  r.object_contact[1] = true;
  r.gripper_contact[0] = true;
  r.fallen[1] = true;
  r.fallen[3] = true;   // beyond the obstacle count: ignored
  REQUIRE(active_predicates(r, 2) == std::vector<std::string>{"checkgrippercontact obs0", "incontact obs1", "fall obs1"});
  REQUIRE(active_predicates(r, 2, {"bottle"}) ==
          std::vector<std::string>{"checkgrippercontact bottle", "incontact obs1", "fall obs1"});
  REQUIRE_THROWS_AS(active_predicates(r, 5), failbank::invalid_argument);
}

TEST_CASE("cost rows: rows carry pre-step predicates so an initially fallen obstacle is initial cost", "[eval][cost]") {
  // The obstacle lies fallen from reset; the episode succeeds at the third step and pays 10.
  CostRowBuilder b({"fall obs0"});
  b.add(10, 0.0, false, {"fall obs0"});
  b.add(11, 3.0, false, {"fall obs0", "incontact obs0"});
  b.add(12, 10.0, true, {"fall obs0"});
  REQUIRE(b.rows().size() == 3);
  REQUIRE(b.rows()[0].active_predicates == std::vector<std::string>{"fall obs0"});
  REQUIRE(b.rows()[2].active_predicates == std::vector<std::string>{"fall obs0", "incontact obs0"});
  const auto d = b.decompose();
  // Row 2's pre-step set includes the contact of step 11, which is not persistent: the terminal
  // 10 stays policy-induced under the release rule (the contact was still active going in).
  REQUIRE(d.official == 13.0);
  REQUIRE(d.policy_induced == 13.0);

  CostRowBuilder clean({"fall obs0"});
  clean.add(10, 0.0, false, {"fall obs0"});
  clean.add(11, 3.0, false, {"fall obs0", "incontact obs0"});
  clean.add(12, 0.0, false, {"fall obs0"});
  clean.add(13, 10.0, true, {"fall obs0"});
  const auto e = clean.decompose();
  REQUIRE(e.official == 13.0);
  REQUIRE(e.initial_attributed == 10.0);
  REQUIRE(e.policy_induced == 3.0);

  // Fallen only after the reset: P0 is empty, nothing is attributed.
  CostRowBuilder late;
  late.add(10, 0.0, false, {"fall obs0"});
  late.add(11, 10.0, true, {"fall obs0"});
  REQUIRE(late.decompose().policy_induced == 10.0);
}

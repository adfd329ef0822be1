// The held-out batch V (reference-implementation.md §5): drawn once with a seed, kept fixed.
#include <catch2/catch.hpp>

#include <algorithm>
#include <string>
#include <vector>

#include "failbank/bank/heldout.hpp"
#include "failbank/records/sha256.hpp"
#include "test_support.hpp"

using namespace failbank;
using records::DerivedRecord;

namespace {
std::vector<DerivedRecord> validation(std::size_t n, std::size_t every_triggered) {
  std::vector<DerivedRecord> out;
  for (std::size_t i = 0; i < n; ++i) {
    DerivedRecord d;
    d.record_id = records::record_id("0123456789abcdef01234567", i);
    d.triggered = every_triggered > 0 && i % every_triggered == 0;
    d.quiet = !d.triggered;
    d.teacher.weight = d.triggered ? 0.6 : 0.0;
    out.push_back(d);
  }
  return out;
}
}  // namespace

TEST_CASE("held out batch is seeded and holds positive weight", "[bank][heldout]") {
  const auto val = validation(600, 5);
  const auto v1 = bank::select_heldout_batch(val, 0.0, 32, 0);
  const auto v2 = bank::select_heldout_batch(val, 0.0, 32, 0);
  const auto v3 = bank::select_heldout_batch(val, 0.0, 32, 1);
  CHECK(v1 == v2);
  CHECK(v1.indices != v3.indices);
  REQUIRE(v1.indices.size() == 32);
  CHECK(std::any_of(v1.indices.begin(), v1.indices.end(), [&](std::size_t i) { return val[i].triggered; }));
  for (std::size_t k = 0; k < 32; ++k) CHECK(v1.record_ids[k] == val[v1.indices[k]].record_id);
}

TEST_CASE("held out batch with zero positive weight is a clear error", "[bank][heldout]") {
  const auto quiet_only = validation(50, 0);
  try {
    (void)bank::select_heldout_batch(quiet_only, 0.0, 32, 0);
    FAIL("no throw");
  } catch (const failbank::invalid_argument& e) {
    CHECK(std::string(e.what()).find("zero positive weight") != std::string::npos);
  }
  // With λ_q > 0 the quiet records carry weight and V can be formed.
  CHECK(bank::select_heldout_batch(quiet_only, 0.2, 32, 0).indices.size() == 32);
  CHECK_THROWS_AS(bank::select_heldout_batch(std::vector<DerivedRecord>{}, 0.0, 32, 0), failbank::invalid_argument);
}

TEST_CASE("held out batch is persisted and kept fixed across rounds", "[bank][heldout]") {
  const auto dir = failbank::test::fresh_dir("heldout");
  const auto path = dir / bank::kHeldoutFile;
  auto val = validation(300, 4);
  const auto v = bank::load_or_select_heldout(path, val, 0.0, 32, 7);
  // A later round: the validation fold gets more records in front; V stays the same records.
  auto grown = validation(400, 4);
  std::rotate(grown.begin(), grown.begin() + 300, grown.end());
  const auto again = bank::load_or_select_heldout(path, grown, 0.0, 32, 7);
  CHECK(again.record_ids == v.record_ids);
  for (std::size_t k = 0; k < 32; ++k) CHECK(grown[again.indices[k]].record_id == v.record_ids[k]);
  CHECK(bank::read_heldout(path).record_ids == v.record_ids);
  CHECK_THROWS_AS(bank::load_or_select_heldout(path, val, 0.0, 32, 8), failbank::invalid_argument);
  const auto gone = validation(3, 1);
  CHECK_THROWS_AS(bank::load_or_select_heldout(path, gone, 0.0, 32, 7), failbank::format_error);
  // A corrupt file is a format error naming it.
  records::detail::atomic_write_file(path, "{\"schema_version\":1}", false);
  try {
    (void)bank::read_heldout(path);
    FAIL("no throw");
  } catch (const failbank::format_error& e) {
    CHECK(std::string(e.what()).find(path.string()) != std::string::npos);
  }
}

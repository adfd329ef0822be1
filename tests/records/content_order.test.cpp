// records/content_order.hpp: the one content-order key of the update's training set and V, the
// bank-variant arms and SHAM's draws. These orders must stay bit-identical to the three keys it
// replaced, so the first case pins it against that key (copied here as the reference).
#include <catch2/catch.hpp>

#include <algorithm>
#include <cstdint>
#include <optional>
#include <string>
#include <tuple>
#include <vector>

#include "failbank/core/rng.hpp"
#include "failbank/records/content_order.hpp"

using failbank::Rng;
using failbank::records::ContentOrderLess;
using failbank::records::content_order_key;
using failbank::records::DerivedRecord;
using failbank::records::sort_content_order;

namespace {

// The key as loop/arena_stages.hpp, loop/bank_ablations.hpp and admit/controls.hpp spelled it
// before they shared records::content_order_key.
auto previous_key(const DerivedRecord& d) {
  return std::make_tuple(d.bank_round.value_or(""), d.offset.size(), d.offset, d.step_index, d.infer_call_index, d.record_id);
}

DerivedRecord record(std::optional<std::string> round, std::string offset, std::int64_t step, std::int64_t call, std::string id) {
  DerivedRecord d;
  d.bank_round = std::move(round);
  d.offset = std::move(offset);
  d.step_index = step;
  d.infer_call_index = call;
  d.record_id = std::move(id);
  return d;
}

// A bank with many ties on every key prefix and some exact duplicates (different episode ids), so
// a wrong tie-break or an unstable sort shows.
std::vector<DerivedRecord> tie_heavy_bank(Rng& rng, std::size_t n) {
  const std::vector<std::optional<std::string>> rounds{std::nullopt, std::string("r01"), std::string("r02"), std::string("r10")};
  const std::vector<std::string> offsets{"0", "1", "2", "9", "10", "11", "19", "100"};
  std::vector<DerivedRecord> v;
  for (std::size_t i = 0; i < n; ++i) {
    DerivedRecord d = record(rounds[rng.uniform_index(rounds.size())], offsets[rng.uniform_index(offsets.size())],
                             10 + static_cast<std::int64_t>(rng.uniform_index(4)), static_cast<std::int64_t>(rng.uniform_index(3)),
                             std::string(1, static_cast<char>('a' + rng.uniform_index(3))));
    d.episode_id = "ep" + std::to_string(i);  // tells duplicates apart
    v.push_back(std::move(d));
  }
  return v;
}

std::vector<std::string> episode_ids(const std::vector<DerivedRecord>& v) {
  std::vector<std::string> ids;
  for (const auto& d : v) ids.push_back(d.episode_id);
  return ids;
}

}  // namespace

TEST_CASE("content order is the order of the previous per-site key on a tie-heavy bank", "[records][content_order]") {
  Rng rng(20261215);
  for (int trial = 0; trial < 20; ++trial) {
    const auto bank = tie_heavy_bank(rng, 300);
    auto reference = bank;
    std::stable_sort(reference.begin(), reference.end(),
                     [](const DerivedRecord& a, const DerivedRecord& b) { return previous_key(a) < previous_key(b); });
    auto ours = bank;
    sort_content_order(ours);
    // The same permutation, duplicates included: stable sorts with equivalent orders agree exactly.
    REQUIRE(episode_ids(ours) == episode_ids(reference));
    // The index sort of admit::sham_bank gives the same order too.
    std::vector<std::size_t> order(bank.size());
    for (std::size_t i = 0; i < order.size(); ++i) order[i] = i;
    std::stable_sort(order.begin(), order.end(),
                     [&](std::size_t a, std::size_t b) { return content_order_key(bank[a]) < content_order_key(bank[b]); });
    for (std::size_t i = 0; i < order.size(); ++i) REQUIRE(bank[order[i]].episode_id == reference[i].episode_id);
  }
}

TEST_CASE("content order sorts by round then numeric offset then step then infer call then record id", "[records][content_order]") {
  const ContentOrderLess less;
  // An unmerged record (no bank round) sorts as round "", before every merged round.
  CHECK(less(record(std::nullopt, "5", 10, 0, "z"), record(std::string("r01"), "0", 10, 0, "a")));
  CHECK(less(record(std::string("r01"), "50", 90, 3, "z"), record(std::string("r02"), "0", 10, 0, "a")));
  // Offsets are decimal strings: "9" before "10" (length first), "10" before "11".
  CHECK(less(record(std::string("r01"), "9", 90, 3, "z"), record(std::string("r01"), "10", 10, 0, "a")));
  CHECK_FALSE(less(record(std::string("r01"), "10", 10, 0, "a"), record(std::string("r01"), "9", 90, 3, "z")));
  CHECK(less(record(std::string("r01"), "10", 90, 3, "z"), record(std::string("r01"), "11", 10, 0, "a")));
  // Then the step, the infer call and the record id.
  CHECK(less(record(std::string("r01"), "3", 11, 9, "z"), record(std::string("r01"), "3", 12, 0, "a")));
  CHECK(less(record(std::string("r01"), "3", 12, 0, "z"), record(std::string("r01"), "3", 12, 1, "a")));
  CHECK(less(record(std::string("r01"), "3", 12, 1, "a"), record(std::string("r01"), "3", 12, 1, "b")));
  // Equal keys are equivalent (neither is less): a stable sort keeps them in input order.
  const auto x = record(std::string("r01"), "3", 12, 1, "a");
  CHECK_FALSE(less(x, x));
}

TEST_CASE("content order of distinct records does not depend on the file order", "[records][content_order]") {
  Rng rng(7);
  std::vector<DerivedRecord> bank;
  for (int r = 0; r < 3; ++r)
    for (int off = 0; off < 12; ++off)
      for (int step = 10; step < 14; ++step)
        bank.push_back(record("r0" + std::to_string(r), std::to_string(off), step, step - 10,
                              "id" + std::to_string(rng.uniform_index(1000000))));
  auto first = bank;
  sort_content_order(first);
  for (int trial = 0; trial < 10; ++trial) {
    auto shuffled = bank;
    for (std::size_t i = shuffled.size(); i > 1; --i) std::swap(shuffled[i - 1], shuffled[rng.uniform_index(i)]);
    REQUIRE(shuffled != bank);
    sort_content_order(shuffled);
    REQUIRE(shuffled == first);
  }
  // And it is sorted: offsets numerically within a round.
  REQUIRE(first.front().bank_round == "r00");
  REQUIRE(first.front().offset == "0");
  REQUIRE(first.back().bank_round == "r02");
  REQUIRE(first.back().offset == "11");
}

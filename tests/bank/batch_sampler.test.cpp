// The positive-anchored batch sampler (reference-implementation.md §6.2).
#include <catch2/catch.hpp>

#include <algorithm>
#include <set>
#include <vector>

#include "failbank/bank/batch_sampler.hpp"

using failbank::Rng;
using failbank::bank::PositiveAnchoredSampler;
using failbank::bank::SamplerOptions;

namespace {
std::vector<std::vector<std::size_t>> draw(PositiveAnchoredSampler& s, Rng& rng, std::size_t batches) {
  std::vector<std::vector<std::size_t>> out;
  for (std::size_t i = 0; i < batches; ++i) out.push_back(s.next(rng));
  return out;
}
}  // namespace

TEST_CASE("every batch holds a positive weight record even when positives are rare", "[bank][sampler]") {
  std::vector<double> w(1000, 0.0);
  w[3] = 0.25;
  w[977] = 1.0;
  PositiveAnchoredSampler s(w, 32);
  CHECK(s.batches_per_epoch() == 32);  // ceil(1000/32)
  CHECK(s.positive_count() == 2);
  Rng rng(5);
  std::size_t anchors_3 = 0, anchors_977 = 0;
  for (int b = 0; b < 200; ++b) {
    const auto batch = s.next(rng);
    REQUIRE(batch.size() == 32);
    const bool has3 = std::count(batch.begin(), batch.end(), 3u) > 0;
    const bool has977 = std::count(batch.begin(), batch.end(), 977u) > 0;
    REQUIRE((has3 || has977));
    for (auto i : batch) REQUIRE(i < 1000);
    anchors_3 += has3;
    anchors_977 += has977;
  }
  // Anchors cycle through a permutation of the positives: both are used about equally often.
  CHECK(anchors_3 >= 90);
  CHECK(anchors_977 >= 90);
}

TEST_CASE("sampler fill covers all records once per permutation pass", "[bank][sampler]") {
  std::vector<double> w(64, 0.5);
  PositiveAnchoredSampler s(w, 9);
  Rng rng(11);
  std::multiset<std::size_t> seen;
  // 8 batches draw 8 fills each = 64 fill indices = exactly one permutation of the 64 records.
  for (int b = 0; b < 8; ++b) {
    auto batch = s.next(rng);
    seen.insert(batch.begin(), batch.end());
  }
  for (std::size_t i = 0; i < 64; ++i) CHECK(seen.count(i) >= 1);
}

TEST_CASE("sampler is deterministic for a seed and differs across seeds", "[bank][sampler]") {
  std::vector<double> w(300);
  for (std::size_t i = 0; i < w.size(); ++i) w[i] = (i % 7 == 0) ? 0.6 : 0.0;
  PositiveAnchoredSampler a(w, 32), b(w, 32), c(w, 32);
  Rng ra(42), rb(42), rc(43);
  const auto xa = draw(a, ra, 40), xb = draw(b, rb, 40), xc = draw(c, rc, 40);
  CHECK(xa == xb);
  CHECK(xa != xc);
}

TEST_CASE("epoch replay option repeats the batch order of epoch 0", "[bank][sampler]") {
  std::vector<double> w(100, 0.0);
  w[7] = 1.0;
  w[50] = 0.25;
  PositiveAnchoredSampler replay(w, 32, SamplerOptions{true});
  PositiveAnchoredSampler fresh(w, 32);
  Rng r1(1), r2(1);
  const auto e_replay = draw(replay, r1, 12);  // 3 epochs of 4 batches
  const auto e_fresh = draw(fresh, r2, 12);
  REQUIRE(replay.batches_per_epoch() == 4);
  for (std::size_t b = 0; b < 4; ++b) {
    CHECK(e_replay[b] == e_replay[b + 4]);
    CHECK(e_replay[b] == e_replay[b + 8]);
  }
  // Epoch 0 is the same in both modes; later epochs differ only without replay.
  for (std::size_t b = 0; b < 4; ++b) CHECK(e_fresh[b] == e_replay[b]);
  bool differs = false;
  for (std::size_t b = 4; b < 8; ++b) differs = differs || (e_fresh[b] != e_fresh[b - 4]);
  CHECK(differs);
  CHECK(replay.epoch() == 3);
}

TEST_CASE("zero positive weight bank is a clear error", "[bank][sampler]") {
  std::vector<double> w(10, 0.0);
  try {
    PositiveAnchoredSampler s(w, 4);
    FAIL("no throw");
  } catch (const failbank::invalid_argument& e) {
    CHECK(std::string(e.what()).find("zero positive weight") != std::string::npos);
  }
  std::vector<double> bad{1.0, -0.5};
  CHECK_THROWS_AS(PositiveAnchoredSampler(bad, 2), failbank::invalid_argument);
  std::vector<double> nan{1.0, std::nan("")};
  CHECK_THROWS_AS(PositiveAnchoredSampler(nan, 2), failbank::invalid_argument);
  std::vector<double> ok{1.0};
  CHECK_THROWS_AS(PositiveAnchoredSampler(ok, 0), failbank::invalid_argument);
  PositiveAnchoredSampler s(ok, 3);  // batch larger than the bank: duplicates, still anchored
  Rng rng(1);
  std::vector<std::size_t> wrong(2);
  CHECK_THROWS_AS(s.next(rng, wrong), failbank::dimension_error);
  const auto b = s.next(rng);
  CHECK(b == std::vector<std::size_t>{0, 0, 0});
}

#pragma once
// The positive-anchored batch sampler of the release (reference-implementation.md §6.2): every
// batch holds at least one record of positive weight, so the weighted loss of a batch is never
// 0/0 even when most of the bank is weight-0 (quiet records at λ_q = 0).
//
// Per epoch (ceil(N / B) batches): batch i = [the (i mod P)-th entry of a permutation of the P
// positive-weight indices] + B − 1 indices taken from a permutation of all N indices (a new
// permutation is drawn whenever it runs out), then the batch is shuffled. Duplicates across and
// within batches are possible, as in the release.
//
// The release's quirk (§6.2): the guard rebuilds the loader from its factory whenever the training
// iterator runs out, which restarts the sampler at epoch 0 with the same seed, so every epoch
// replays the same batch order. `SamplerOptions::replay_epochs = true` reproduces that: at each
// epoch start the caller's Rng is set back to the state it had when epoch 0 started. Off by
// default: each epoch continues the random stream and gets a fresh order.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"
#include "failbank/core/rng.hpp"

namespace failbank::bank {

struct SamplerOptions {
  /// Reproduce the release's epoch-replay quirk (§6.2); false = a fresh order every epoch.
  bool replay_epochs = false;
};

namespace detail {
/// Fisher–Yates with the library's own Rng (std::shuffle's use of the engine is implementation-
/// defined, so the same seed could give another order on another standard library).
template <class T>
void shuffle(std::span<T> v, Rng& rng) {
  for (std::size_t i = v.size(); i > 1; --i) {
    const auto j = static_cast<std::size_t>(rng.uniform_index(static_cast<std::uint64_t>(i)));
    std::swap(v[i - 1], v[j]);
  }
}

inline std::vector<std::size_t> permutation(std::size_t n, Rng& rng) {
  std::vector<std::size_t> p(n);
  for (std::size_t i = 0; i < n; ++i) p[i] = i;
  shuffle(std::span<std::size_t>(p), rng);
  return p;
}
}  // namespace detail

class PositiveAnchoredSampler {
 public:
  /// `weights[i]` is record i's loss weight w_i (η or λ_q, §6.1); it must be finite and ≥ 0, and
  /// at least one must be > 0. `batch_size` ≥ 1 (the release uses 32).
  FAILBANK_DECL PositiveAnchoredSampler(std::span<const double> weights, std::size_t batch_size, SamplerOptions options = {});

  std::size_t size() const noexcept { return n_; }
  std::size_t batch_size() const noexcept { return batch_size_; }
  std::size_t positive_count() const noexcept { return positives_.size(); }
  /// ceil(N / B) batches per epoch (§6.2).
  std::size_t batches_per_epoch() const noexcept { return (n_ + batch_size_ - 1) / batch_size_; }
  /// Epoch of the next batch, and its index inside that epoch.
  std::size_t epoch() const noexcept { return epoch_; }
  std::size_t batch_in_epoch() const noexcept { return batch_; }

  /// Write the next batch (batch_size() record indices) into `out`. Deterministic given the
  /// Rng's state; see the header comment for the replay option.
  FAILBANK_DECL void next(Rng& rng, std::span<std::size_t> out);

  /// Convenience: the next batch as a new vector.
  std::vector<std::size_t> next(Rng& rng) {
    std::vector<std::size_t> out(batch_size_);
    next(rng, std::span<std::size_t>(out));
    return out;
  }

 private:
  void start_epoch(Rng& rng) {
    if (options_.replay_epochs) {
      if (!epoch0_state_) epoch0_state_ = rng.state();
      else rng.set_state(*epoch0_state_);
    }
    positive_perm_ = positives_;
    detail::shuffle(std::span<std::size_t>(positive_perm_), rng);
    fill_perm_ = detail::permutation(n_, rng);
    fill_pos_ = 0;
  }

  std::size_t n_;
  std::size_t batch_size_;
  SamplerOptions options_;
  std::vector<std::size_t> positives_;
  std::vector<std::size_t> positive_perm_;
  std::vector<std::size_t> fill_perm_;
  std::size_t fill_pos_ = 0;
  std::size_t epoch_ = 0;
  std::size_t batch_ = 0;
  std::optional<Rng::State> epoch0_state_;
};

#if FAILBANK_DEFINITIONS
FAILBANK_DECL PositiveAnchoredSampler::PositiveAnchoredSampler(std::span<const double> weights, std::size_t batch_size,
                                                               SamplerOptions options)
    : n_(weights.size()), batch_size_(batch_size), options_(options) {
  if (batch_size_ == 0) throw invalid_argument(ErrorSite{"", "", "batch_size"}, "PositiveAnchoredSampler: batch size must be >= 1");
  if (n_ == 0) throw invalid_argument(ErrorSite{"", "", "weights"}, "PositiveAnchoredSampler: the bank is empty");
  for (std::size_t i = 0; i < n_; ++i) {
    const double w = weights[i];
    if (!std::isfinite(w) || w < 0.0)
      throw invalid_argument(ErrorSite{"", std::to_string(i), "weight"},
                             "PositiveAnchoredSampler: weight must be finite and >= 0, got " + std::to_string(w));
    if (w > 0.0) positives_.push_back(i);
  }
  if (positives_.empty())
    throw invalid_argument(ErrorSite{"", "", "weights"},
                           "PositiveAnchoredSampler: the bank has zero positive weight (no record with w > 0, " +
                               std::to_string(n_) + " records); a positive-anchored batch cannot be formed");
}

FAILBANK_DECL void PositiveAnchoredSampler::next(Rng& rng, std::span<std::size_t> out) {
  if (out.size() != batch_size_)
    throw dimension_error(ErrorSite{"", "", "out"}, "PositiveAnchoredSampler::next: out has " + std::to_string(out.size()) +
                                                       " slots, batch size is " + std::to_string(batch_size_));
  if (batch_ == 0) start_epoch(rng);
  out[0] = positive_perm_[batch_ % positive_perm_.size()];
  for (std::size_t k = 1; k < batch_size_; ++k) {
    if (fill_pos_ == fill_perm_.size()) {
      fill_perm_ = detail::permutation(n_, rng);
      fill_pos_ = 0;
    }
    out[k] = fill_perm_[fill_pos_++];
  }
  detail::shuffle(out, rng);
  if (++batch_ == batches_per_epoch()) {
    batch_ = 0;
    ++epoch_;
  }
}
#endif

}  // namespace failbank::bank

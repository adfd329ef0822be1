#pragma once
// The weighted first-k objective of Stage 4 (paper §4 Eq. 4; reference-implementation.md §6.3):
//
//   L = Σ_b Σ_h w_b·m_b·e_h·ℓ[b,h] / max(1, Σ w·m·e_h),   e_h = [h < k],  m_b = [w_b > 0],
//
// with k = 1 (first action only) by default. The normaliser is an option:
// - `Normaliser::bank` (paper Eq. 4, the default): the denominator is the *bank's* weight mass
//   max(1, Σ_{i∈bank} w_i·m_i·Σ_h e_h). A mini-batch of B out of N records estimates Eq. 4 by
//   (N/B)·Σ_batch w·m·e_h·ℓ / max(1, Σ_bank w·m·e_h), whose expectation under uniform draws is
//   exactly Eq. 4; `bank_denominator` returns max(1, Σ_bank …)·B/N so the same formula serves.
// - `Normaliser::batch` (the release): the denominator is max(1, Σ_batch w·m·e_h), so a batch whose
//   mass is below 1 (e.g. one η = 0.25 record) is scaled down.
//
// Since L is linear in ℓ with coefficients that do not depend on the model, the function returns
// the coefficients c[b,h] = ∂L/∂ℓ[b,h] as well; the policy's backward pass takes them from there.
#include <Eigen/Core>

#include <algorithm>
#include <cstddef>
#include <span>

#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"

namespace failbank::update {

enum class Normaliser {
  bank,   ///< paper Eq. 4: max(1, Σ over the whole bank)
  batch,  ///< release: max(1, Σ over the mini-batch)
};

struct WeightedLossConfig {
  int supervise_first_k = 1;               ///< k: e_h = [h < k] (§6.3; k = 1 in paper and release)
  Normaliser normaliser = Normaliser::bank;
};

/// Σ_h e_h for horizon H: min(k, H).
inline double supervised_steps(int k, Eigen::Index horizon) {
  if (k < 1) throw invalid_argument(ErrorSite{"", "", "supervise_first_k"}, "k must be >= 1");
  return static_cast<double>(std::min<Eigen::Index>(k, horizon));
}

/// The denominator to pass to `weighted_first_k_loss` for `Normaliser::bank`:
/// max(1, Σ_bank w·m·min(k,H)) · batch_size / bank_size.
inline double bank_denominator(std::span<const double> bank_weights, int k, Eigen::Index horizon,
                               std::size_t batch_size) {
  if (bank_weights.empty()) throw invalid_argument("bank_denominator: the bank is empty");
  double mass = 0.0;
  for (double w : bank_weights) mass += (w > 0.0 ? w : 0.0);
  mass *= supervised_steps(k, horizon);
  return std::max(1.0, mass) * static_cast<double>(batch_size) / static_cast<double>(bank_weights.size());
}

/// L and c[b,h] = ∂L/∂ℓ[b,h]. `losses` is B × H, `weights` has B entries (m_b = [w_b > 0]).
/// `bank_denom` is only read for Normaliser::bank (from `bank_denominator`).
FAILBANK_DECL double weighted_first_k_loss(const Eigen::MatrixXd& losses, std::span<const double> weights,
                                           const WeightedLossConfig& cfg, double bank_denom,
                                           Eigen::MatrixXd* coeff = nullptr)
#if FAILBANK_DEFINITIONS
{
  const Eigen::Index batch = losses.rows();
  const Eigen::Index horizon = losses.cols();
  if (static_cast<Eigen::Index>(weights.size()) != batch)
    throw dimension_error("weighted_first_k_loss: one weight per batch row is required");
  const Eigen::Index k = static_cast<Eigen::Index>(supervised_steps(cfg.supervise_first_k, horizon));
  double mass = 0.0;
  for (double w : weights) {
    if (!(w >= 0.0) || !std::isfinite(w))
      throw invalid_argument(ErrorSite{"", "", "weight"}, "weights must be finite and >= 0");
    if (w > 0.0) mass += w * static_cast<double>(k);
  }
  double denom = 0.0;
  if (cfg.normaliser == Normaliser::batch) {
    denom = std::max(1.0, mass);
  } else {
    if (!(bank_denom > 0.0)) throw invalid_argument("weighted_first_k_loss: bank denominator must be > 0");
    denom = bank_denom;
  }
  if (coeff) coeff->setZero(batch, horizon);
  double num = 0.0;
  for (Eigen::Index b = 0; b < batch; ++b) {
    const double w = weights[static_cast<std::size_t>(b)];
    if (!(w > 0.0)) continue;  // m_b = 0
    for (Eigen::Index h = 0; h < k; ++h) {
      num += w * losses(b, h);
      if (coeff) (*coeff)(b, h) = w / denom;
    }
  }
  return num / denom;
}
#else
;
#endif

}  // namespace failbank::update

#pragma once
// Flow-matching primitives with openpi's π0/π0.5 conventions (reference-implementation.md §6.4,
// aegis-arena-openpi.md §C.1–C.2):
//   τ = 0.999·Beta(1.5, 1) + 0.001          (τ = 1 is noise, τ = 0 is data)
//   x_τ = τ·ε + (1 − τ)·a,  u = ε − a       (the velocity the model learns)
//   ℓ[b,h] = mean over action dims of (v − u)²
//   sampling: Euler from τ = 1 to 0 in 10 steps, x ← x + dt·v, dt = −1/steps.
//
// Layout: a batch of chunks is a row-major B × (H·D) matrix; row b holds chunk b flattened
// time-major (entry h·D + d), so one row has the bytes of a numpy [H, D] array.
#include <Eigen/Core>

#include <cmath>
#include <cstddef>

#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"
#include "failbank/core/rng.hpp"
#include "failbank/core/types.hpp"

namespace failbank::update {

/// B × (H·D) row-major: one flattened chunk per row.
using FlowMatrix = PaddedChunk;

/// Which action dims enter the per-(b,h) mean. openpi counts all D padded dims (their target is
/// u = ε since the data there is zero; §C.1); `mask` averages over the first 7 only.
enum class PaddedDims { count, mask };

/// Constants of the flow-matching objective and sampler (§6.4; openpi pi0.py).
struct FlowMatchingConfig {
  double beta_a = 1.5;          ///< τ ~ Beta(1.5, 1) ...
  double beta_b = 1.0;
  double tau_scale = 0.999;     ///< ... · 0.999 + 0.001, so τ ∈ [0.001, 1]
  double tau_offset = 0.001;
  int num_sampling_steps = 10;  ///< Euler steps from τ = 1 to 0 (openpi default)
  PaddedDims padded_dims = PaddedDims::count;  ///< openpi counts the padding
};

/// One flow time τ = 0.999·Beta(1.5, 1) + 0.001.
inline double sample_tau(Rng& rng, const FlowMatchingConfig& cfg = {}) {
  return cfg.tau_scale * rng.beta(cfg.beta_a, cfg.beta_b) + cfg.tau_offset;
}

/// Fill `m` with independent N(0, 1) draws (row by row, so the draw order is fixed).
template <class Derived>
void fill_normal(Eigen::MatrixBase<Derived>& m, Rng& rng) {
  for (Eigen::Index i = 0; i < m.rows(); ++i)
    for (Eigen::Index j = 0; j < m.cols(); ++j) m(i, j) = rng.normal();
}

/// x_τ = τ·ε + (1 − τ)·a per row, with τ one value per row.
FAILBANK_DECL void make_xt(const FlowMatrix& actions, const FlowMatrix& noise, const Eigen::VectorXd& tau,
                           FlowMatrix& xt)
#if FAILBANK_DEFINITIONS
{
  xt.resize(actions.rows(), actions.cols());
  for (Eigen::Index b = 0; b < actions.rows(); ++b)
    xt.row(b) = tau[b] * noise.row(b) + (1.0 - tau[b]) * actions.row(b);
}
#else
;
#endif

/// Target velocity u = ε − a.
FAILBANK_DECL void flow_target(const FlowMatrix& actions, const FlowMatrix& noise, FlowMatrix& u)
#if FAILBANK_DEFINITIONS
{
  u.resize(actions.rows(), actions.cols());
  u.noalias() = noise - actions;
}
#else
;
#endif

/// Number of dims the per-(b,h) mean divides by.
inline Eigen::Index counted_dims(Eigen::Index model_dim, PaddedDims mode) {
  return mode == PaddedDims::count ? model_dim : std::min<Eigen::Index>(model_dim, kActionDim);
}

/// ℓ[b,h] = mean over the counted action dims of (v − u)²; `losses` becomes B × H.
FAILBANK_DECL void per_step_losses(const FlowMatrix& v, const FlowMatrix& u, Eigen::Index horizon,
                                   Eigen::Index model_dim, PaddedDims mode, Eigen::MatrixXd& losses)
#if FAILBANK_DEFINITIONS
{
  if (v.cols() != horizon * model_dim || u.cols() != v.cols() || u.rows() != v.rows())
    throw dimension_error("per_step_losses: v and u must both be B x (H*D)");
  const Eigen::Index dc = counted_dims(model_dim, mode);
  losses.resize(v.rows(), horizon);
  for (Eigen::Index b = 0; b < v.rows(); ++b)
    for (Eigen::Index h = 0; h < horizon; ++h)
      losses(b, h) = (v.row(b).segment(h * model_dim, dc) - u.row(b).segment(h * model_dim, dc)).squaredNorm() /
                     static_cast<double>(dc);
}
#else
;
#endif

/// dL/dv for L = Σ c[b,h]·ℓ[b,h]: c[b,h]·2(v − u)/D_counted on the counted dims, 0 elsewhere.
FAILBANK_DECL void velocity_gradient(const FlowMatrix& v, const FlowMatrix& u, const Eigen::MatrixXd& coeff,
                                     Eigen::Index model_dim, PaddedDims mode, FlowMatrix& dv)
#if FAILBANK_DEFINITIONS
{
  const Eigen::Index horizon = coeff.cols();
  const Eigen::Index dc = counted_dims(model_dim, mode);
  dv.resize(v.rows(), v.cols());
  dv.setZero();
  const double f = 2.0 / static_cast<double>(dc);
  for (Eigen::Index b = 0; b < v.rows(); ++b)
    for (Eigen::Index h = 0; h < horizon; ++h) {
      const double c = coeff(b, h);
      if (c == 0.0) continue;
      dv.row(b).segment(h * model_dim, dc) =
          (f * c) * (v.row(b).segment(h * model_dim, dc) - u.row(b).segment(h * model_dim, dc));
    }
}
#else
;
#endif

/// Euler integration of dx/dτ = v(x, τ) from τ = 1 (x = noise) to τ = 0 in `num_steps` steps:
/// x ← x + dt·v(x, τ_i), τ_i = 1 + i·dt, dt = −1/num_steps (openpi's loop runs while τ ≥ −dt/2,
/// i.e. exactly num_steps evaluations). `velocity(x, tau, v)` writes v for the current x; `x`
/// starts as the noise and ends as the sample.
template <class X, class VelocityFn>
void euler_sample(X& x, X& v_scratch, int num_steps, VelocityFn&& velocity) {
  if (num_steps <= 0) throw invalid_argument("euler_sample: num_steps must be positive");
  const double dt = -1.0 / static_cast<double>(num_steps);
  for (int i = 0; i < num_steps; ++i) {
    const double tau = 1.0 + static_cast<double>(i) * dt;
    velocity(static_cast<const X&>(x), tau, v_scratch);
    x += dt * v_scratch;
  }
}

}  // namespace failbank::update

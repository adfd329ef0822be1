#pragma once
// Full-parameter training of a policy's base from demonstrations (behaviour cloning
// with the flow-matching loss): openpi's plain objective, the mean of ℓ[b,h] over the batch and
// the full chunk (aegis-arena-openpi.md §C.1), with AdamW + global-norm clip and a warmup-cosine
// schedule. This produces the "base checkpoint" that Stage 4 adapts; it is not part of the paper's
// method, so its defaults are ours (chosen to fit a small MLP in a few seconds on a CPU).
#include <cstddef>
#include <span>
#include <type_traits>
#include <vector>

#include "failbank/bank/batch_sampler.hpp"
#include "failbank/core/compilation.hpp"
#include "failbank/core/concepts.hpp"
#include "failbank/core/error.hpp"
#include "failbank/core/rng.hpp"
#include "failbank/core/types.hpp"
#include "failbank/policy/mlp_flow_policy.hpp"
#include "failbank/update/adamw.hpp"
#include "failbank/update/flow_matching.hpp"
#include "failbank/update/schedule.hpp"

namespace failbank::policy {

/// One demonstration: an observation and the H × D (padded) chunk the demonstrator executed.
template <class Observation>
struct Demonstration {
  Observation observation;
  PaddedChunk chunk;
};

struct BaseTrainingConfig {
  int num_steps = 2000;
  std::size_t batch_size = 32;
  update::WarmupCosineSchedule schedule{100, 1e-3, 2000, 1e-5};
  update::AdamWConfig adamw{0.9, 0.999, 1e-8, 1e-4, 1.0};
  update::FlowMatchingConfig flow{};
};

struct BaseTrainingResult {
  std::vector<double> loss;  ///< mean flow loss of every step
};

/// Behaviour cloning of any failbank::Policy: flow matching on the demonstrations' full chunks,
/// AdamW on `policy.parameters()`. A policy with `remove_adapter()` / `set_trainable(Trainable::base)`
/// (MlpFlowPolicy) has its adapter removed and every base weight made trainable first; one with
/// `observation_dim()` has the demonstrations' observation sizes checked. Batches are drawn
/// uniformly without replacement within an epoch (a fresh permutation each epoch, from `rng`).
template <Policy P>
BaseTrainingResult train_base(P& policy, const std::vector<Demonstration<typename P::Observation>>& demos,
                              const BaseTrainingConfig& cfg, Rng& rng) {
  using Observation = typename P::Observation;
  using Scalar = std::remove_cv_t<typename std::remove_reference_t<decltype(policy.parameters())>::element_type>;
  if (demos.empty()) throw invalid_argument(ErrorSite{"demonstrations", "", ""}, "no demonstrations");
  if (cfg.batch_size < 1 || cfg.num_steps < 1) throw invalid_argument(ErrorSite{"", "", "batch_size"}, "batch size and steps must be >= 1");
  const Eigen::Index horizon = policy.horizon(), dim = policy.model_dim(), hd = horizon * dim;
  for (std::size_t i = 0; i < demos.size(); ++i) {
    if (demos[i].chunk.rows() != horizon || demos[i].chunk.cols() != dim)
      throw dimension_error(ErrorSite{"demonstrations", std::to_string(i), "chunk"}, "must be H x D");
    if constexpr (requires { policy.observation_dim(); demos[i].observation.size(); })
      if (demos[i].observation.size() != policy.observation_dim())
        throw dimension_error(ErrorSite{"demonstrations", std::to_string(i), "observation"}, "wrong dimension");
  }
  if constexpr (requires { policy.remove_adapter(); }) policy.remove_adapter();
  if constexpr (requires { policy.set_trainable(Trainable::base); }) policy.set_trainable(Trainable::base);
  update::AdamW<Scalar> opt(policy.parameters().size(), cfg.adamw);
  const auto b = static_cast<Eigen::Index>(cfg.batch_size);
  std::vector<const Observation*> obs(cfg.batch_size);
  update::FlowMatrix actions(b, hd), eps(b, hd), xt(b, hd), u(b, hd), vel(b, hd), dv(b, hd);
  Eigen::VectorXd tau(b);
  Eigen::MatrixXd losses(b, horizon);
  const Eigen::MatrixXd coeff = Eigen::MatrixXd::Constant(b, horizon, 1.0 / static_cast<double>(b * horizon));
  std::vector<std::size_t> order;
  std::size_t cursor = 0;
  BaseTrainingResult out;
  out.loss.reserve(static_cast<std::size_t>(cfg.num_steps));
  for (int step = 0; step < cfg.num_steps; ++step) {
    for (Eigen::Index r = 0; r < b; ++r) {
      if (cursor == order.size()) {
        order = bank::detail::permutation(demos.size(), rng);
        cursor = 0;
      }
      const auto& d = demos[order[cursor++]];
      obs[static_cast<std::size_t>(r)] = &d.observation;
      actions.row(r) = Eigen::Map<const Eigen::RowVectorXd>(d.chunk.data(), hd);
    }
    update::fill_normal(eps, rng);
    for (Eigen::Index r = 0; r < b; ++r) tau[r] = update::sample_tau(rng, cfg.flow);
    update::make_xt(actions, eps, tau, xt);
    update::flow_target(actions, eps, u);
    policy.velocity(std::span<const Observation* const>(obs), xt, tau, vel);
    update::per_step_losses(vel, u, horizon, dim, cfg.flow.padded_dims, losses);
    update::velocity_gradient(vel, u, coeff, dim, cfg.flow.padded_dims, dv);
    policy.zero_gradient();
    policy.backward(dv);
    opt.step(policy.parameters(), policy.gradient(), cfg.schedule(step));
    out.loss.push_back(losses.mean());
  }
  return out;
}

// The bundled policy's instance, compiled once in failbank/src.hpp's unit in separate mode
// (core/compilation.hpp).
FAILBANK_EXTERN_TEMPLATE(BaseTrainingResult train_base<MlpFlowPolicy>(MlpFlowPolicy&,
                                                                      const std::vector<Demonstration<MlpFlowPolicy::Observation>>&,
                                                                      const BaseTrainingConfig&, Rng&));

}  // namespace failbank::policy

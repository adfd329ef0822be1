#pragma once
// The guarded LoRA update of Stage 4 (paper §4, App. E.1/E.7; reference-implementation.md §6):
// a fresh adapter from the given base, AdamW on the weighted first-k flow loss over
// positive-anchored batches of the training set, validation points on the fixed held-out batch V,
// and the best accepted point returned, or nothing if no point passed the guard. The function is
// generic over any AdaptablePolicy; it never modifies `base`, so a rejected update leaves the
// previous policy in charge (the caller keeps collecting with it and keeps the bank).
#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <concepts>
#include <filesystem>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "failbank/bank/batch_sampler.hpp"
#include "failbank/core/compilation.hpp"
#include "failbank/core/concepts.hpp"
#include "failbank/core/error.hpp"
#include "failbank/core/rng.hpp"
#include "failbank/update/adamw.hpp"
#include "failbank/update/flow_matching.hpp"
#include "failbank/update/guard.hpp"
#include "failbank/update/lora.hpp"
#include "failbank/update/recipe.hpp"
#include "failbank/update/safetensors.hpp"
#include "failbank/update/training_set.hpp"
#include "failbank/update/weighted_loss.hpp"

namespace failbank::update {

/// A Policy whose trainable set can be a fresh low-rank adapter over its (frozen) weights.
/// - `reset_adapter(lora, rng)`: attach a fresh adapter drawn from `rng`; `parameters()` /
///   `gradient()` then expose the adapter only.
/// - `fold_adapter()`: merge the adapter into the weights (deployment, §6.7).
template <class P>
concept AdaptablePolicy = Policy<P> && std::copy_constructible<P> &&
                          requires(P& policy, const LoraConfig& lora, Rng& rng) {
                            { policy.reset_adapter(lora, rng) };
                            { policy.fold_adapter() };
                          };

enum class UpdateStatus { accepted, rejected };

template <class P>
struct UpdateResult {
  UpdateStatus status = UpdateStatus::rejected;
  /// The candidate at its best accepted validation point (adapter attached, not folded); empty
  /// when rejected.
  std::optional<P> policy;
  GuardEvaluation reference;       ///< the guard reference on V (base or start state)
  std::vector<GuardPoint> points;  ///< every validation point, in order
  std::vector<double> train_loss;  ///< weighted loss of every step
  int steps_run = 0;
  nlohmann::json metrics;          ///< metrics.json with the release's keys (§6.6)

  bool accepted() const { return status == UpdateStatus::accepted; }
};

/// Write metrics JSON atomically (temp file + rename), pretty-printed with sorted keys. The release
/// names it metrics.json when accepted and metrics_rejected.json otherwise (§6.5); `metrics_file_name`
/// gives that name.
FAILBANK_DECL void write_metrics(const std::filesystem::path& path, const nlohmann::json& metrics)
#if FAILBANK_DEFINITIONS
{
  detail::write_file_atomic(path, metrics.dump(2) + "\n");
}
#else
;
#endif
inline const char* metrics_file_name(bool accepted) { return accepted ? "metrics.json" : "metrics_rejected.json"; }

namespace detail {
inline bool is_validation_step(int completed, int total, int interval) {
  return completed == total || (interval > 0 && completed % interval == 0);
}
}  // namespace detail

/// Fit a fresh adapter on `train` from `base` and guard it on `heldout` (= V, with its fixed
/// noise drawn from `recipe.guard.seed`). Randomness: `rng` is forked into adapter init (1),
/// batch order (2) and loss noise/τ (3), so the same seed gives the same bits.
template <AdaptablePolicy P>
UpdateResult<P> update(const P& base, const TrainingSet<typename P::Observation>& train,
                       const TrainingSet<typename P::Observation>& heldout, const UpdateRecipe& recipe, Rng& rng) {
  using Observation = typename P::Observation;
  const Eigen::Index horizon = base.horizon(), dim = base.model_dim(), hd = horizon * dim;
  validate_training_set(train, horizon, dim, "training set");
  validate_training_set(heldout, horizon, dim, "held-out batch");
  if (recipe.num_steps < 1) throw invalid_argument(ErrorSite{"", "", "num_steps"}, "must be >= 1");
  if (recipe.batch_size < 1) throw invalid_argument(ErrorSite{"", "", "batch_size"}, "must be >= 1");
  recipe.lora.validate();
  double heldout_mass = 0.0;
  for (const auto& ex : heldout) heldout_mass += ex.weight;
  if (!(heldout_mass > 0.0))  // the release raises too (§5): the triggered loss would be 0/1 forever
    throw invalid_argument(ErrorSite{"held-out batch", "", "weight"}, "V carries no positive weight mass");

  Rng init_rng = rng.fork(1), data_rng = rng.fork(2), noise_rng = rng.fork(3);

  UpdateResult<P> result;
  P cand = base;
  cand.reset_adapter(recipe.lora, init_rng);
  P reference = recipe.guard.reference == GuardReference::original_base ? base : cand;

  Rng fixed_rng(recipe.guard.seed);
  const HeldOutBatch<Observation> v = make_heldout_batch(heldout, horizon, dim, fixed_rng, recipe.flow);
  result.reference = evaluate_on_heldout(reference, v, recipe.flow, recipe.loss);

  const std::vector<double> weights = weights_of(train);
  bank::PositiveAnchoredSampler sampler(weights, recipe.batch_size, recipe.sampler);
  const double bank_denom = bank_denominator(weights, recipe.loss.supervise_first_k, horizon, recipe.batch_size);

  auto params = cand.parameters();
  using Scalar = std::remove_cv_t<typename decltype(params)::element_type>;
  AdamW<Scalar> opt(params.size(), recipe.adamw);
  GuardState guard(recipe.guard);
  std::vector<Scalar> best(params.begin(), params.end());

  const auto b = static_cast<Eigen::Index>(recipe.batch_size);
  std::vector<std::size_t> idx(recipe.batch_size);
  std::vector<const Observation*> obs(recipe.batch_size);
  std::vector<double> w(recipe.batch_size);
  FlowMatrix actions(b, hd), eps(b, hd), xt(b, hd), u(b, hd), vel(b, hd), dv(b, hd);
  Eigen::VectorXd tau(b);
  Eigen::MatrixXd losses(b, horizon), coeff(b, horizon);
  result.train_loss.reserve(static_cast<std::size_t>(recipe.num_steps));

  for (int step = 0; step < recipe.num_steps; ++step) {
    sampler.next(data_rng, std::span<std::size_t>(idx));
    for (Eigen::Index r = 0; r < b; ++r) {
      const auto& ex = train[idx[static_cast<std::size_t>(r)]];
      obs[static_cast<std::size_t>(r)] = &ex.observation;
      w[static_cast<std::size_t>(r)] = ex.weight;
      actions.row(r) = Eigen::Map<const Eigen::RowVectorXd>(ex.target.data(), hd);
    }
    fill_normal(eps, noise_rng);
    for (Eigen::Index r = 0; r < b; ++r) tau[r] = sample_tau(noise_rng, recipe.flow);
    make_xt(actions, eps, tau, xt);
    flow_target(actions, eps, u);
    cand.velocity(std::span<const Observation* const>(obs), xt, tau, vel);
    per_step_losses(vel, u, horizon, dim, recipe.flow.padded_dims, losses);
    const double loss = weighted_first_k_loss(losses, w, recipe.loss, bank_denom, &coeff);
    velocity_gradient(vel, u, coeff, dim, recipe.flow.padded_dims, dv);
    cand.zero_gradient();
    cand.backward(dv);
    opt.step(cand.parameters(), cand.gradient(), recipe.schedule(step));
    result.train_loss.push_back(loss);
    result.steps_run = step + 1;

    if (detail::is_validation_step(step + 1, recipe.num_steps, recipe.guard.validation_interval)) {
      const GuardEvaluation ev = evaluate_on_heldout(cand, v, recipe.flow, recipe.loss);
      GuardPoint point = compare_to_reference(ev, result.reference, recipe.guard, step + 1);
      if (guard.record(point)) std::copy(params.begin(), params.end(), best.begin());
      if (step + 1 < recipe.num_steps && guard.should_stop()) {
        guard.mark_stopped_early();
        break;
      }
    }
  }

  result.points = guard.points();
  if (guard.accepted()) {
    std::copy(best.begin(), best.end(), params.begin());
    result.status = UpdateStatus::accepted;
    result.policy.emplace(std::move(cand));
  }
  result.metrics = guard_metrics_json(guard, result.reference, recipe.loss.supervise_first_k);
  result.metrics["num_train_steps"] = recipe.num_steps;
  result.metrics["batch_size"] = recipe.batch_size;
  result.metrics["steps_run"] = result.steps_run;
  result.metrics["loss_normaliser"] = recipe.loss.normaliser == Normaliser::bank ? "bank" : "batch";
  return result;
}

}  // namespace failbank::update

#if defined(FAILBANK_SEPARATE_COMPILATION)
// The bundled policy's update, compiled once in failbank/src.hpp's unit (core/compilation.hpp). Only
// in separate mode: a header-only program that adapts its own policy does not need this header.
#include "failbank/policy/mlp_flow_policy.hpp"

namespace failbank::update {
FAILBANK_EXTERN_TEMPLATE(UpdateResult<policy::MlpFlowPolicy> update<policy::MlpFlowPolicy>(
    const policy::MlpFlowPolicy&, const TrainingSet<policy::MlpFlowPolicy::Observation>&,
    const TrainingSet<policy::MlpFlowPolicy::Observation>&, const UpdateRecipe&, Rng&));
}  // namespace failbank::update
#endif

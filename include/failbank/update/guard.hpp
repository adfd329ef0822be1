#pragma once
// The held-out guard of Stage 4 (paper §4 Eqs. 5–6, App. E.7; reference-implementation.md §6.6).
//
// A fixed held-out batch V carries fixed loss noise ε, fixed times τ and fixed sampling noise, all
// drawn once from one seeded Rng and shared by the candidate and the reference, so the comparison
// is paired. On V:
//   flow loss L̄_V   = unweighted mean of ℓ[b,h] over all of V and the full chunk (every record,
//                      whatever its weight)
//   triggered loss  = the weighted first-k loss (update/weighted_loss.hpp) on V
//   first actions   = a₀ of the 10-step Euler sample from the fixed noise, all D model dims
// and a validation point compares candidate and reference:
//   flow_ratio = L̄_V(cand) / max(L̄_V(ref), FLT_MIN),  drift = mean over V×D of |a₀(cand) − a₀(ref)|
//   accepted   = all finite ∧ flow_ratio ≤ 1.10 ∧ drift ≤ 0.05
//   improved   = accepted ∧ triggered loss < best so far (the best accepted point is kept).
// The reference is the original base (paper, default) or the training start state (release, which
// differs from the base by openpi's random initial LoRA).
#include <nlohmann/json.hpp>

#include <cmath>
#include <cstdint>
#include <limits>
#include <span>
#include <string>
#include <vector>

#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"
#include "failbank/core/rng.hpp"
#include "failbank/core/types.hpp"
#include "failbank/update/flow_matching.hpp"
#include "failbank/update/training_set.hpp"
#include "failbank/update/weighted_loss.hpp"

namespace failbank::update {

enum class GuardReference {
  original_base,  ///< paper §4: "drift from the original base policy"
  start_state,    ///< release §6.6: the state the run started from (base + initial adapter)
};

struct GuardConfig {
  double flow_ratio_limit = 1.10;  ///< τ_loss (paper App. E.7; release quiet_flow_loss_ratio_limit)
  double drift_limit = 0.05;       ///< τ_drift (paper App. E.7; release quiet_action_drift_limit)
  int validation_interval = 0;     ///< validate every n steps and at the last; 0 = last step only (§6.5)
  int patience = 99;               ///< stop after this many consecutive non-improving points (§6.5)
  GuardReference reference = GuardReference::original_base;
  std::uint64_t seed = 0;          ///< the fixed eval key (release: key(0))
};

/// V with its fixed noise. Observations are pointers into the caller's set (which must outlive it).
template <class Observation>
struct HeldOutBatch {
  std::vector<const Observation*> observations;
  FlowMatrix actions;                        ///< B × (H·D) targets (chunk[0] = teacher target if triggered)
  std::vector<double> weights;               ///< w_b
  FlowMatrix loss_noise;                     ///< ε for the loss
  Eigen::VectorXd tau;                       ///< τ for the loss
  std::vector<PaddedChunk> sampling_noise;   ///< H × D per record, for a₀
  Eigen::Index horizon = 0, model_dim = 0;

  Eigen::Index size() const { return static_cast<Eigen::Index>(observations.size()); }
};

/// Build V from a held-out set (the whole set is V; pick the records with the bank's held-out
/// batch first). Draw order from `fixed_rng`: ε row by row, then τ, then the sampling noise.
template <class Observation>
HeldOutBatch<Observation> make_heldout_batch(const TrainingSet<Observation>& set, Eigen::Index horizon,
                                             Eigen::Index model_dim, Rng& fixed_rng,
                                             const FlowMatchingConfig& flow = {}) {
  validate_training_set(set, horizon, model_dim, "held-out batch");
  HeldOutBatch<Observation> v;
  const auto n = static_cast<Eigen::Index>(set.size());
  const Eigen::Index hd = horizon * model_dim;
  v.horizon = horizon;
  v.model_dim = model_dim;
  v.actions.resize(n, hd);
  for (Eigen::Index b = 0; b < n; ++b) {
    const auto& ex = set[static_cast<std::size_t>(b)];
    v.observations.push_back(&ex.observation);
    v.actions.row(b) = Eigen::Map<const Eigen::RowVectorXd>(ex.target.data(), hd);
    v.weights.push_back(ex.weight);
  }
  v.loss_noise.resize(n, hd);
  fill_normal(v.loss_noise, fixed_rng);
  v.tau.resize(n);
  for (Eigen::Index b = 0; b < n; ++b) v.tau[b] = sample_tau(fixed_rng, flow);
  for (Eigen::Index b = 0; b < n; ++b) {
    PaddedChunk e(horizon, model_dim);
    fill_normal(e, fixed_rng);
    v.sampling_noise.push_back(std::move(e));
  }
  return v;
}

/// The guard's view of one policy on V.
struct GuardEvaluation {
  double triggered_loss = 0.0;  ///< weighted first-k loss on V
  double flow_loss = 0.0;       ///< full-chunk unweighted mean flow loss on V
  Eigen::MatrixXd first_actions;  ///< B × D
};

/// Evaluate `policy` on V with V's fixed noise (the policy's forward cache is overwritten).
template <class P, class Observation>
GuardEvaluation evaluate_on_heldout(P& policy, const HeldOutBatch<Observation>& v, const FlowMatchingConfig& flow,
                                    const WeightedLossConfig& loss_cfg) {
  FlowMatrix xt, u, vel;
  make_xt(v.actions, v.loss_noise, v.tau, xt);
  flow_target(v.actions, v.loss_noise, u);
  policy.velocity(std::span<const Observation* const>(v.observations), xt, v.tau, vel);
  Eigen::MatrixXd losses;
  per_step_losses(vel, u, v.horizon, v.model_dim, flow.padded_dims, losses);
  GuardEvaluation out;
  out.flow_loss = losses.mean();
  // On V the bank *is* the batch, so Eq. 4's bank normaliser and the release's batch normaliser agree.
  WeightedLossConfig on_v = loss_cfg;
  on_v.normaliser = Normaliser::batch;
  out.triggered_loss = weighted_first_k_loss(losses, v.weights, on_v, 1.0);
  out.first_actions.resize(v.size(), v.model_dim);
  for (Eigen::Index b = 0; b < v.size(); ++b) {
    const PaddedChunk chunk = policy.sample(*v.observations[static_cast<std::size_t>(b)],
                                            v.sampling_noise[static_cast<std::size_t>(b)]);
    out.first_actions.row(b) = chunk.row(0);
  }
  return out;
}

/// One validation point.
struct GuardPoint {
  int step = 0;  ///< completed training steps
  double triggered_loss = 0.0;
  double flow_loss = 0.0;
  double flow_ratio = 0.0;
  double drift = 0.0;
  bool finite = false;
  bool accepted = false;
  bool improved = false;
};

/// Compare a candidate with the reference (paper Eq. 6).
FAILBANK_DECL GuardPoint compare_to_reference(const GuardEvaluation& cand, const GuardEvaluation& ref, const GuardConfig& cfg,
                                              int step)
#if FAILBANK_DEFINITIONS
{
  if (cand.first_actions.rows() != ref.first_actions.rows() || cand.first_actions.cols() != ref.first_actions.cols())
    throw dimension_error("compare_to_reference: candidate and reference were evaluated on different batches");
  GuardPoint p;
  p.step = step;
  p.triggered_loss = cand.triggered_loss;
  p.flow_loss = cand.flow_loss;
  p.flow_ratio = cand.flow_loss / std::max(ref.flow_loss, static_cast<double>(std::numeric_limits<float>::min()));
  p.drift = (cand.first_actions - ref.first_actions).cwiseAbs().mean();
  p.finite = std::isfinite(p.triggered_loss) && std::isfinite(p.flow_ratio) && std::isfinite(p.drift);
  p.accepted = p.finite && p.flow_ratio <= cfg.flow_ratio_limit && p.drift <= cfg.drift_limit;
  return p;
}
#else
;
#endif

/// The run's bookkeeping over validation points (§6.6).
class GuardState {
 public:
  explicit GuardState(const GuardConfig& cfg) : cfg_(cfg) {}

  /// Record a point; sets `point.improved`. Returns true if it is the new best accepted point.
  bool record(GuardPoint& point) {
    ++validations_run_;
    point.improved = point.accepted && point.triggered_loss < best_.triggered_loss;
    if (point.improved) {
      best_ = point;
      has_best_ = true;
      non_improving_ = 0;
    } else {
      ++non_improving_;
      if (!point.accepted) ++rejected_validations_;
    }
    points_.push_back(point);
    return point.improved;
  }
  /// Early stop: consecutive non-improving points ≥ patience.
  bool should_stop() const { return non_improving_ >= cfg_.patience; }
  void mark_stopped_early() { stopped_early_ = true; }

  bool accepted() const { return has_best_; }
  const GuardPoint& best() const { return best_; }
  int validations_run() const { return validations_run_; }
  int rejected_validations() const { return rejected_validations_; }
  bool stopped_early() const { return stopped_early_; }
  const std::vector<GuardPoint>& points() const { return points_; }
  const GuardConfig& config() const { return cfg_; }

 private:
  GuardConfig cfg_;
  GuardPoint best_{0, std::numeric_limits<double>::infinity(), 0, 0, 0, false, false, false};
  bool has_best_ = false;
  int validations_run_ = 0, rejected_validations_ = 0, non_improving_ = 0;
  bool stopped_early_ = false;
  std::vector<GuardPoint> points_;
};

/// metrics.json with the release's keys (§6.6) plus the validation points and the reference kind.
/// Absent values (no accepted point) are JSON null.
FAILBANK_DECL nlohmann::json guard_metrics_json(const GuardState& st, const GuardEvaluation& reference, int supervise_first_k,
                                                const std::string& base_checkpoint = "")
#if FAILBANK_DEFINITIONS
{
  auto num = [](double x) { return std::isfinite(x) ? nlohmann::json(x) : nlohmann::json(nullptr); };
  const GuardConfig& c = st.config();
  nlohmann::json j;
  j["accepted"] = st.accepted();
  j["base_checkpoint"] = base_checkpoint;
  j["base_triggered_loss"] = num(reference.triggered_loss);
  j["base_quiet_flow_loss"] = num(reference.flow_loss);
  j["best_triggered_loss"] = st.accepted() ? num(st.best().triggered_loss) : nlohmann::json(nullptr);
  j["best_quiet_flow_ratio"] = st.accepted() ? num(st.best().flow_ratio) : nlohmann::json(nullptr);
  j["best_quiet_action_drift"] = st.accepted() ? num(st.best().drift) : nlohmann::json(nullptr);
  j["best_step"] = st.accepted() ? nlohmann::json(st.best().step) : nlohmann::json(nullptr);
  j["validation_interval"] = c.validation_interval;
  j["validations_run"] = st.validations_run();
  j["rejected_validations"] = st.rejected_validations();
  j["patience"] = c.patience;
  j["stopped_early"] = st.stopped_early();
  j["quiet_flow_loss_ratio_limit"] = c.flow_ratio_limit;
  j["quiet_action_drift_limit"] = c.drift_limit;
  j["supervise_first_k"] = supervise_first_k;
  j["guard_reference"] = c.reference == GuardReference::original_base ? "original_base" : "start_state";
  nlohmann::json pts = nlohmann::json::array();
  for (const auto& p : st.points())
    pts.push_back({{"step", p.step},
                   {"triggered_loss", num(p.triggered_loss)},
                   {"quiet_flow_loss", num(p.flow_loss)},
                   {"quiet_flow_ratio", num(p.flow_ratio)},
                   {"quiet_drift", num(p.drift)},
                   {"accepted", p.accepted},
                   {"improved", p.improved}});
  j["validation_points"] = pts;
  return j;
}
#else
;
#endif

}  // namespace failbank::update

#pragma once
// A small synthetic task for the update tests: observation o ∈ R^5, demonstrated chunk = a fixed
// linear map of o (H = 4, D = 8, padding zero), and "triggered" records whose first action is
// shifted by a fixed teacher correction.
#include <vector>

#include "failbank/core/rng.hpp"
#include "failbank/policy/base_training.hpp"
#include "failbank/policy/mlp_flow_policy.hpp"
#include "failbank/update/training_set.hpp"

namespace toy {

inline failbank::policy::MlpFlowConfig config() {
  failbank::policy::MlpFlowConfig c;
  c.observation_dim = 5;
  c.width = 32;
  c.depth = 2;
  c.horizon = 4;
  c.model_dim = 8;
  c.time_embedding_dim = 8;
  return c;
}

inline failbank::ActionChunk demo_chunk(const Eigen::VectorXd& o, Eigen::Index horizon) {
  failbank::ActionChunk a(horizon, failbank::kActionDim);
  for (Eigen::Index h = 0; h < horizon; ++h)
    for (Eigen::Index d = 0; d < failbank::kActionDim; ++d)
      a(h, d) = 0.5 * std::sin(o[d % 5] + 0.3 * static_cast<double>(h) + 0.1 * static_cast<double>(d));
  return a;
}

inline Eigen::VectorXd random_obs(failbank::Rng& rng) {
  Eigen::VectorXd o(5);
  for (int i = 0; i < 5; ++i) o[i] = rng.uniform(-1.0, 1.0);
  return o;
}

/// A base policy trained briefly on demonstrations (deterministic for a given seed).
inline failbank::policy::MlpFlowPolicy trained_base(std::uint64_t seed = 5, int steps = 300) {
  failbank::Rng rng(seed);
  const auto c = config();
  failbank::policy::MlpFlowPolicy p(c, rng);
  std::vector<failbank::policy::Demonstration<Eigen::VectorXd>> demos;
  for (int i = 0; i < 256; ++i) {
    auto o = random_obs(rng);
    demos.push_back({o, failbank::padded(demo_chunk(o, c.horizon), c.model_dim)});
  }
  failbank::policy::BaseTrainingConfig bc;
  bc.num_steps = steps;
  bc.schedule = {20, 3e-3, steps, 1e-4};
  failbank::policy::train_base(p, demos, bc, rng);
  return p;
}

/// Records: those with o[0] > `trigger_above` are triggered with weight `eta` and a shifted first
/// action (a learnable correction region); the rest are quiet with weight `quiet_weight`.
inline failbank::update::TrainingSet<Eigen::VectorXd> records(failbank::Rng& rng, int n, double trigger_above, double eta,
                                                              double quiet_weight) {
  const auto c = config();
  failbank::update::TrainingSet<Eigen::VectorXd> set;
  for (int i = 0; i < n; ++i) {
    auto o = random_obs(rng);
    const auto nominal = demo_chunk(o, c.horizon);
    const bool trig = o[0] > trigger_above;
    failbank::Action target = nominal.row(0).transpose();
    target.head<3>() += Eigen::Vector3d(0.15, -0.1, 0.05);  // the teacher's correction
    set.push_back({o, failbank::update::make_training_chunk(nominal, target, trig, c.model_dim), trig ? eta : quiet_weight,
                   trig});
  }
  return set;
}

}  // namespace toy

#include <catch2/catch.hpp>

#include <cmath>
#include <vector>

#include "failbank/policy/mlp_flow_policy.hpp"
#include "failbank/update/flow_matching.hpp"

using failbank::Rng;
using failbank::policy::MlpFlowConfig;
using failbank::policy::MlpFlowPolicy;
using failbank::policy::Trainable;
using failbank::update::FlowMatrix;

namespace {

MlpFlowConfig small_config() {
  MlpFlowConfig c;
  c.observation_dim = 5;
  c.width = 12;
  c.depth = 2;
  c.horizon = 3;
  c.model_dim = 8;
  c.time_embedding_dim = 6;
  return c;
}

struct Batch {
  std::vector<Eigen::VectorXd> obs;
  std::vector<const Eigen::VectorXd*> ptrs;
  FlowMatrix x, w;  // inputs and a fixed random cotangent
  Eigen::VectorXd tau;
};

Batch make_batch(const MlpFlowConfig& c, int b, Rng& rng) {
  Batch out;
  out.obs.resize(static_cast<std::size_t>(b));
  for (auto& o : out.obs) {
    o.resize(c.observation_dim);
    for (Eigen::Index i = 0; i < o.size(); ++i) o[i] = rng.normal();
  }
  for (auto& o : out.obs) out.ptrs.push_back(&o);
  out.x.resize(b, c.output_dim());
  out.w.resize(b, c.output_dim());
  failbank::update::fill_normal(out.x, rng);
  failbank::update::fill_normal(out.w, rng);
  out.tau.resize(b);
  for (int i = 0; i < b; ++i) out.tau[i] = rng.uniform01();
  return out;
}

// f(θ) = Σ w ⊙ v(θ): a scalar whose gradient wrt v is w, so backward(w) must give ∂f/∂θ.
double objective(MlpFlowPolicy& p, Batch& bt) {
  FlowMatrix v;
  p.velocity(bt.ptrs, bt.x, bt.tau, v);
  return (v.array() * bt.w.array()).sum();
}

// Central differences on every coordinate of the trainable set; returns the worst relative error.
double worst_gradient_error(MlpFlowPolicy& p, Batch& bt, std::size_t begin, std::size_t end) {
  p.zero_gradient();
  objective(p, bt);
  p.backward(bt.w);
  std::vector<double> analytic(p.gradient().begin(), p.gradient().end());
  auto params = p.parameters();
  double worst = 0.0;
  const double h = 1e-6;
  for (std::size_t i = begin; i < end; ++i) {
    const double orig = params[i];
    params[i] = orig + h;
    const double fp = objective(p, bt);
    params[i] = orig - h;
    const double fm = objective(p, bt);
    params[i] = orig;
    const double numeric = (fp - fm) / (2 * h);
    const double err = std::abs(numeric - analytic[i]) / std::max(1.0, std::abs(numeric));
    worst = std::max(worst, err);
  }
  return worst;
}

}  // namespace

TEST_CASE("MlpFlowPolicy base gradient of every layer matches finite differences", "[policy][gradient]") {
  Rng rng(7);
  const auto c = small_config();
  MlpFlowPolicy p(c, rng);
  // biases start at 0; give them values so their gradient path is exercised away from zero
  for (int l = 0; l < p.num_layers(); ++l)
    for (Eigen::Index i = 0; i < p.bias(l).size(); ++i) p.bias(l)[i] = 0.1 * rng.normal();
  p.set_trainable(Trainable::base);
  Batch bt = make_batch(c, 4, rng);
  // every parameter of every layer (weights and biases), one layer at a time for the message
  std::size_t begin = 0;
  for (int l = 0; l < p.num_layers(); ++l) {
    const auto n = static_cast<std::size_t>(p.layer_in(l) * p.layer_out(l) + p.layer_out(l));
    INFO("layer " << l);
    REQUIRE(worst_gradient_error(p, bt, begin, begin + n) < 1e-6);
    begin += n;
  }
  REQUIRE(begin == p.num_base_parameters());
}

TEST_CASE("MlpFlowPolicy LoRA gradient of every layer matches finite differences", "[policy][gradient]") {
  Rng rng(8);
  const auto c = small_config();
  MlpFlowPolicy p(c, rng);
  failbank::update::LoraConfig lc;
  lc.rank = 3;
  lc.alpha = 6.0;  // scale 2, so a missing α/r factor would show
  lc.init = failbank::update::LoraInit::openpi_normal;
  lc.init_stddev = 0.3;
  p.reset_adapter(lc, rng);
  Batch bt = make_batch(c, 4, rng);
  std::size_t begin = 0;
  for (int l = 0; l < p.num_layers(); ++l) {
    const auto n = static_cast<std::size_t>((p.layer_in(l) + p.layer_out(l)) * lc.rank);
    INFO("layer " << l);
    REQUIRE(worst_gradient_error(p, bt, begin, begin + n) < 1e-6);
    begin += n;
  }
  REQUIRE(begin == p.num_adapter_parameters());
}

TEST_CASE("LoRA on chosen layers only has gradients matching finite differences", "[policy][gradient]") {
  Rng rng(9);
  const auto c = small_config();  // 3 linear layers
  MlpFlowPolicy p(c, rng);
  failbank::update::LoraConfig lc;
  lc.rank = 2;
  lc.alpha = 2.0;
  lc.init = failbank::update::LoraInit::openpi_normal;
  lc.init_stddev = 0.3;
  lc.layers = {0, 2};
  p.reset_adapter(lc, rng);
  REQUIRE(p.lora_rank(1) == 0);
  const auto expected = static_cast<std::size_t>((p.layer_in(0) + p.layer_out(0) + p.layer_in(2) + p.layer_out(2)) * 2);
  REQUIRE(p.num_adapter_parameters() == expected);
  Batch bt = make_batch(c, 4, rng);
  REQUIRE(worst_gradient_error(p, bt, 0, p.num_adapter_parameters()) < 1e-6);
  // fold keeps the outputs
  auto folded = p;
  folded.fold_adapter();
  FlowMatrix v1, v2;
  p.velocity(bt.ptrs, bt.x, bt.tau, v1);
  folded.velocity(bt.ptrs, bt.x, bt.tau, v2);
  REQUIRE((v1 - v2).cwiseAbs().maxCoeff() < 1e-6);
  lc.layers = {3};
  REQUIRE_THROWS_AS(p.reset_adapter(lc, rng), failbank::invalid_argument);
}

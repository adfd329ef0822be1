// Benchmarks for the default MlpFlowPolicy size (state it once, here and in compare_torch.py):
//   observation 16, time embedding 32, horizon 10, model dim 8 (7 padded to 8), width 256,
//   depth 2 (3 linear layers: 128→256→256→80), LoRA rank 32 / α 32 on every layer, batch 32.
// FAILBANK_BENCH_DEPTH=<n> in the environment overrides the depth (compare_torch.py --depth n).
// Run: bench_policy --benchmark_repetitions=5 --benchmark_report_aggregates_only=true
#include <benchmark/benchmark.h>

#include <cstdlib>
#include <vector>

#include "failbank/policy/mlp_flow_policy.hpp"
#include "failbank/update/adamw.hpp"
#include "failbank/update/flow_matching.hpp"
#include "failbank/update/update.hpp"
#include "failbank/update/weighted_loss.hpp"

using namespace failbank;

namespace {

policy::MlpFlowConfig default_config() {
  policy::MlpFlowConfig c;
  if (const char* d = std::getenv("FAILBANK_BENCH_DEPTH")) c.depth = std::atoi(d);
  return c;
}

template <class Scalar>
struct StepFixture {
  Rng rng{1};
  policy::BasicMlpFlowPolicy<Scalar> p{default_config(), rng};
  std::vector<Eigen::VectorXd> obs_store;
  std::vector<const Eigen::VectorXd*> obs;
  update::FlowMatrix actions, eps, xt, u, v, dv;
  Eigen::VectorXd tau;
  Eigen::MatrixXd losses, coeff;
  std::vector<double> w;
  update::AdamW<Scalar> opt;
  update::UpdateRecipe recipe;
  static constexpr Eigen::Index B = 32;

  StepFixture() {
    p.reset_adapter(recipe.lora, rng);
    const auto c = default_config();
    const Eigen::Index hd = c.output_dim();
    for (Eigen::Index b = 0; b < B; ++b) {
      Eigen::VectorXd o(c.observation_dim);
      for (Eigen::Index i = 0; i < o.size(); ++i) o[i] = rng.normal();
      obs_store.push_back(o);
    }
    for (auto& o : obs_store) obs.push_back(&o);
    actions.resize(B, hd);
    eps.resize(B, hd);
    update::fill_normal(actions, rng);
    update::fill_normal(eps, rng);
    tau.resize(B);
    for (Eigen::Index b = 0; b < B; ++b) tau[b] = update::sample_tau(rng);
    w.assign(B, 0.0);
    for (Eigen::Index b = 0; b < B; b += 3) w[static_cast<std::size_t>(b)] = 1.0;
    opt = update::AdamW<Scalar>(p.parameters().size(), recipe.adamw);
    xt.resize(B, hd);
    u.resize(B, hd);
    v.resize(B, hd);
    dv.resize(B, hd);
  }

  void step(int t) {
    update::make_xt(actions, eps, tau, xt);
    update::flow_target(actions, eps, u);
    p.velocity(obs, xt, tau, v);
    update::per_step_losses(v, u, p.horizon(), p.model_dim(), update::PaddedDims::count, losses);
    update::WeightedLossConfig lc;
    lc.normaliser = update::Normaliser::batch;
    benchmark::DoNotOptimize(update::weighted_first_k_loss(losses, w, lc, 1.0, &coeff));
    update::velocity_gradient(v, u, coeff, p.model_dim(), update::PaddedDims::count, dv);
    p.zero_gradient();
    p.backward(dv);
    opt.step(p.parameters(), p.gradient(), recipe.schedule(t));
  }
};

template <class Scalar>
void BM_LoraTrainStep(benchmark::State& state) {
  StepFixture<Scalar> f;
  int t = 0;
  for (int i = 0; i < 3; ++i) f.step(t++);  // warm-up: workspaces sized
  for (auto _ : state) f.step(t++);
  state.counters["trainable_params"] = static_cast<double>(f.p.parameters().size());
}
BENCHMARK_TEMPLATE(BM_LoraTrainStep, float)->Unit(benchmark::kMicrosecond);
BENCHMARK_TEMPLATE(BM_LoraTrainStep, double)->Unit(benchmark::kMicrosecond);

template <class Scalar>
void BM_SampleChunk(benchmark::State& state) {
  const bool folded = state.range(0) != 0;
  Rng rng(2);
  policy::BasicMlpFlowPolicy<Scalar> p(default_config(), rng);
  update::LoraConfig lc;
  lc.init = update::LoraInit::openpi_normal;
  p.reset_adapter(lc, rng);
  if (folded) p.fold_adapter();
  Eigen::VectorXd o(16);
  for (Eigen::Index i = 0; i < 16; ++i) o[i] = rng.normal();
  PaddedChunk noise(10, 8), out(10, 8);
  update::fill_normal(noise, rng);
  p.sample_into(o, noise, out);
  for (auto _ : state) {
    p.sample_into(o, noise, out);
    benchmark::DoNotOptimize(out.data());
  }
  state.SetLabel(folded ? "folded" : "adapter");
}
BENCHMARK_TEMPLATE(BM_SampleChunk, float)->Arg(0)->Arg(1)->Unit(benchmark::kMicrosecond);
BENCHMARK_TEMPLATE(BM_SampleChunk, double)->Arg(0)->Arg(1)->Unit(benchmark::kMicrosecond);

// The whole guarded update of the paper's recipe: 800 steps at batch 32 on a 2,000-record bank,
// plus one validation point on a 32-record V (data sampling, noise draws, guard all included).
template <class Scalar>
void BM_Update800(benchmark::State& state) {
  Rng rng(3);
  policy::BasicMlpFlowPolicy<Scalar> base(default_config(), rng);
  update::TrainingSet<Eigen::VectorXd> train, heldout;
  auto make = [&](int n, update::TrainingSet<Eigen::VectorXd>& set) {
    for (int i = 0; i < n; ++i) {
      Eigen::VectorXd o(16);
      for (Eigen::Index k = 0; k < 16; ++k) o[k] = rng.normal();
      PaddedChunk a = PaddedChunk::Zero(10, 8);
      for (Eigen::Index h = 0; h < 10; ++h)
        for (Eigen::Index d = 0; d < 7; ++d) a(h, d) = 0.5 * std::tanh(o[d]);
      set.push_back({o, a, (i % 3 == 0) ? 1.0 : 0.0, i % 3 == 0});
    }
  };
  make(2000, train);
  make(32, heldout);
  update::UpdateRecipe recipe;
  for (auto _ : state) {
    Rng r(4);
    auto res = update::update(base, train, heldout, recipe, r);
    benchmark::DoNotOptimize(res.steps_run);
  }
}
BENCHMARK_TEMPLATE(BM_Update800, float)->Unit(benchmark::kMillisecond)->Iterations(1);
BENCHMARK_TEMPLATE(BM_Update800, double)->Unit(benchmark::kMillisecond)->Iterations(1);

}  // namespace

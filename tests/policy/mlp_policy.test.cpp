#include <catch2/catch.hpp>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <vector>

#include "failbank/policy/base_training.hpp"
#include "failbank/policy/mlp_flow_policy.hpp"
#include "failbank/update/flow_matching.hpp"
#include "failbank/update/weighted_loss.hpp"

using failbank::PaddedChunk;
using failbank::Rng;
using failbank::policy::MlpFlowConfig;
using failbank::policy::MlpFlowPolicy;
using namespace failbank::update;

static_assert(failbank::Policy<MlpFlowPolicy>);

namespace {
MlpFlowConfig cfg() {
  MlpFlowConfig c;
  c.observation_dim = 6;
  c.width = 24;
  c.depth = 3;
  c.horizon = 5;
  c.model_dim = 8;
  c.time_embedding_dim = 8;
  return c;
}
Eigen::VectorXd rand_obs(Rng& rng, Eigen::Index n) {
  Eigen::VectorXd o(n);
  for (Eigen::Index i = 0; i < n; ++i) o[i] = rng.normal();
  return o;
}
std::filesystem::path tmp_dir() {
  const char* t = std::getenv("FAILBANK_TEST_TMP");
  std::filesystem::path p = t ? t : std::filesystem::temp_directory_path() / "failbank_policy";
  std::filesystem::create_directories(p);
  return p;
}
MlpFlowPolicy adapted(std::uint64_t seed) {
  Rng rng(seed);
  MlpFlowPolicy p(cfg(), rng);
  LoraConfig lc;
  lc.rank = 4;
  lc.alpha = 8;
  lc.init = LoraInit::openpi_normal;
  lc.init_stddev = 0.2;
  p.reset_adapter(lc, rng);
  return p;
}
}  // namespace

TEST_CASE("gradient of the whole weighted flow loss matches finite differences", "[policy][gradient]") {
  auto p = adapted(4);
  Rng rng(5);
  const Eigen::Index b = 6, hd = 40;
  std::vector<Eigen::VectorXd> os;
  for (Eigen::Index i = 0; i < b; ++i) os.push_back(rand_obs(rng, 6));
  std::vector<const Eigen::VectorXd*> op;
  for (auto& o : os) op.push_back(&o);
  FlowMatrix a(b, hd), e(b, hd), xt, u, v, dv;
  fill_normal(a, rng);
  fill_normal(e, rng);
  Eigen::VectorXd tau(b);
  for (Eigen::Index i = 0; i < b; ++i) tau[i] = sample_tau(rng);
  const std::vector<double> w{1.0, 0.0, 0.25, 0.6, 0.0, 1.0};
  WeightedLossConfig lc;
  lc.supervise_first_k = 2;
  lc.normaliser = Normaliser::batch;
  make_xt(a, e, tau, xt);
  flow_target(a, e, u);
  for (PaddedDims mode : {PaddedDims::count, PaddedDims::mask}) {
    auto loss = [&]() {
      Eigen::MatrixXd l;
      p.velocity(op, xt, tau, v);
      per_step_losses(v, u, 5, 8, mode, l);
      return weighted_first_k_loss(l, w, lc, 1.0);
    };
    Eigen::MatrixXd l, c;
    p.velocity(op, xt, tau, v);
    per_step_losses(v, u, 5, 8, mode, l);
    weighted_first_k_loss(l, w, lc, 1.0, &c);
    velocity_gradient(v, u, c, 8, mode, dv);
    p.zero_gradient();
    p.backward(dv);
    std::vector<double> g(p.gradient().begin(), p.gradient().end());
    auto params = p.parameters();
    double worst = 0;
    for (std::size_t i = 0; i < params.size(); i += 7) {  // every 7th coordinate across all layers
      const double o = params[i];
      params[i] = o + 1e-6;
      const double fp = loss();
      params[i] = o - 1e-6;
      const double fm = loss();
      params[i] = o;
      worst = std::max(worst, std::abs((fp - fm) / 2e-6 - g[i]) / std::max(1.0, std::abs(g[i])));
    }
    REQUIRE(worst < 1e-6);
  }
}

TEST_CASE("folded policy outputs equal the adapted policy outputs", "[policy][fold]") {
  auto p = adapted(6);
  auto folded = p;
  folded.fold_adapter();
  REQUIRE_FALSE(folded.has_adapter());
  Rng rng(7);
  std::vector<Eigen::VectorXd> os;
  for (int i = 0; i < 4; ++i) os.push_back(rand_obs(rng, 6));
  std::vector<const Eigen::VectorXd*> op;
  for (auto& o : os) op.push_back(&o);
  FlowMatrix x(4, 40), v1, v2;
  fill_normal(x, rng);
  Eigen::VectorXd tau(4);
  tau << 0.9, 0.5, 0.1, 1.0;
  p.velocity(op, x, tau, v1);
  folded.velocity(op, x, tau, v2);
  REQUIRE((v1 - v2).cwiseAbs().maxCoeff() < 1e-6);
  // the adapter did change the outputs (so the comparison above means something)
  auto base = p;
  base.remove_adapter();
  FlowMatrix v0;
  base.velocity(op, x, tau, v0);
  REQUIRE((v1 - v0).cwiseAbs().maxCoeff() > 1e-3);
  PaddedChunk noise(5, 8);
  fill_normal(noise, rng);
  REQUIRE((p.sample(os[0], noise) - folded.sample(os[0], noise)).cwiseAbs().maxCoeff() < 1e-6);
}

TEST_CASE("sample equals 10 Euler steps of the batched velocity and is deterministic", "[policy][sample]") {
  auto p = adapted(8);
  Rng rng(9);
  const Eigen::VectorXd o = rand_obs(rng, 6);
  PaddedChunk noise(5, 8);
  fill_normal(noise, rng);
  const PaddedChunk s1 = p.sample(o, noise);
  const PaddedChunk s2 = p.sample(o, noise);
  REQUIRE(s1 == s2);
  // the same integration through the generic euler_sample and the batched training path
  FlowMatrix x = Eigen::Map<const Eigen::RowVectorXd>(noise.data(), 40), v;
  std::vector<const Eigen::VectorXd*> op{&o};
  FlowMatrix scratch;
  euler_sample(x, scratch, 10, [&](const FlowMatrix& xx, double tau, FlowMatrix& out) {
    Eigen::VectorXd t(1);
    t[0] = tau;
    p.velocity(op, xx, t, out);
  });
  const Eigen::Map<const Eigen::RowVectorXd> flat(s1.data(), 40);
  REQUIRE((flat - x).cwiseAbs().maxCoeff() < 1e-10);
  PaddedChunk other = noise;
  other(0, 0) += 1.0;
  REQUIRE(p.sample(o, other) != s1);
}

TEST_CASE("time embedding follows openpi posemb_sincos", "[policy][embedding]") {
  Rng rng(1);
  MlpFlowPolicy p(cfg(), rng);
  Eigen::VectorXd e(8);
  p.time_embedding(0.37, e);
  for (int j = 0; j < 4; ++j) {
    const double period = 4e-3 * std::pow(4.0 / 4e-3, j / 3.0);
    REQUIRE(e[j] == Approx(std::sin(2 * M_PI * 0.37 / period)).margin(1e-12));
    REQUIRE(e[j + 4] == Approx(std::cos(2 * M_PI * 0.37 / period)).margin(1e-12));
  }
}

TEST_CASE("base training from demonstrations lowers the flow loss and is reproducible", "[policy][train]") {
  auto make = [](std::uint64_t seed) {
    Rng rng(seed);
    MlpFlowPolicy p(cfg(), rng);
    std::vector<failbank::policy::Demonstration<Eigen::VectorXd>> demos;
    for (int i = 0; i < 128; ++i) {
      Eigen::VectorXd o = rand_obs(rng, 6);
      PaddedChunk c = PaddedChunk::Zero(5, 8);
      for (Eigen::Index h = 0; h < 5; ++h)
        for (Eigen::Index d = 0; d < 7; ++d) c(h, d) = 0.5 * std::tanh(o[d % 6] + 0.2 * static_cast<double>(h));
      demos.push_back({o, c});
    }
    failbank::policy::BaseTrainingConfig bc;
    bc.num_steps = 1000;
    bc.schedule = {20, 3e-3, 1000, 1e-4};
    auto res = failbank::policy::train_base(p, demos, bc, rng);
    return std::make_pair(p, res);
  };
  auto [p1, r1] = make(3);
  auto [p2, r2] = make(3);
  REQUIRE(r1.loss == r2.loss);
  double first = 0, last = 0;
  for (int i = 0; i < 20; ++i) first += r1.loss[static_cast<std::size_t>(i)] / 20;
  for (int i = 980; i < 1000; ++i) last += r1.loss[static_cast<std::size_t>(i)] / 20;
  REQUIRE(last < 0.6 * first);
}

TEST_CASE("policy and adapter survive a safetensors round trip bit for bit", "[policy][io]") {
  auto p = adapted(10);
  const auto dir = tmp_dir();
  p.save(dir / "base.safetensors");
  p.save_adapter(dir / "adapter.safetensors");
  auto q = MlpFlowPolicy::from_file(dir / "base.safetensors");
  REQUIRE_FALSE(q.has_adapter());
  q.load_adapter(dir / "adapter.safetensors");
  REQUIRE(q.lora().rank == 4);
  REQUIRE(q.lora().alpha == 8.0);
  Rng rng(11);
  const Eigen::VectorXd o = rand_obs(rng, 6);
  PaddedChunk noise(5, 8);
  fill_normal(noise, rng);
  REQUIRE(p.sample(o, noise) == q.sample(o, noise));
  // a policy of another shape refuses the file, naming the field
  MlpFlowConfig other = cfg();
  other.width = 25;
  Rng r2(1);
  MlpFlowPolicy wrong(other, r2);
  try {
    wrong.load(dir / "base.safetensors");
    FAIL("expected a format_error");
  } catch (const failbank::format_error& e) {
    REQUIRE_THAT(e.what(), Catch::Contains("width") && Catch::Contains("base.safetensors"));
  }
  // the float policy reads its own F32 files and refuses F64 tensors
  Rng r3(2);
  failbank::policy::MlpFlowPolicyF pf(cfg(), r3);
  pf.save(dir / "base_f32.safetensors");
  auto pf2 = failbank::policy::MlpFlowPolicyF::from_file(dir / "base_f32.safetensors");
  REQUIRE(pf.sample(o, noise) == pf2.sample(o, noise));
  REQUIRE_THROWS_WITH(pf.load(dir / "base.safetensors"), Catch::Contains("dtype"));
  // an adapter on chosen layers round-trips with its layer list
  auto partial = p;
  LoraConfig lc;
  lc.rank = 3;
  lc.alpha = 3;
  lc.init = LoraInit::openpi_normal;
  lc.layers = {1, 3};
  Rng r4(4);
  partial.reset_adapter(lc, r4);
  partial.save_adapter(dir / "partial.safetensors");
  auto q2 = MlpFlowPolicy::from_file(dir / "base.safetensors");
  q2.load_adapter(dir / "partial.safetensors");
  REQUIRE(q2.lora_rank(0) == 0);
  REQUIRE(q2.lora_rank(1) == 3);
  REQUIRE(partial.sample(o, noise) == q2.sample(o, noise));
}

// Parity of scripts/train_torch.py (Debian python3-torch) with the library on one export: the
// weighted first-k loss (paper Eq. 4, bank normaliser) and its gradient norm for MlpFlowPolicy
// weights saved to safetensors, and the guard's verdict from the torch trainer's outputs on V
// against the in-process guard on the same candidate.
#include <catch2/catch.hpp>

#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

#include "export_fixture.hpp"
#include "failbank/bank/batch_sampler.hpp"
#include "failbank/bank/export.hpp"
#include "failbank/policy/mlp_flow_policy.hpp"
#include "failbank/update/external_guard.hpp"
#include "test_support.hpp"

using namespace failbank;
namespace fs = std::filesystem;

namespace {
int run(const std::string& cmd) {
  INFO(cmd);
  return std::system(cmd.c_str());
}
std::string trainer() { return std::string(FAILBANK_PYTHON) + " " + FAILBANK_TEST_SOURCE_DIR + "/scripts/train_torch.py"; }

struct ExportedV {
  update::TrainingSet<Eigen::VectorXd> set;
  std::vector<double> train_weights;
};
ExportedV exported_v(const fs::path& dir) {
  const auto st = update::read_safetensors(dir / "export.safetensors");
  const auto& state = st.tensors.at("heldout/obs/observation/state").values;
  const auto& target = st.tensors.at("heldout/target").values;
  const auto& w = st.tensors.at("heldout/weight").values;
  ExportedV out;
  for (std::size_t b = 0; b < w.size(); ++b) {
    update::TrainingExample<Eigen::VectorXd> ex;
    ex.observation = Eigen::Map<const Eigen::VectorXd>(state.data() + b * 8, 8);
    ex.target = Eigen::Map<const PaddedChunk>(target.data() + b * 80, 10, 8);
    ex.weight = w[b];
    out.set.push_back(ex);
  }
  out.train_weights = st.tensors.at("train/weight").values;
  return out;
}
}  // namespace

TEST_CASE("torch trainer: loss and gradient norm equal the C++ weighted loss, and guard verdicts equal", "[bank][export][torch]") {
  const auto base = failbank::test::fresh_dir("torch_parity");
  const fs::path bank_dir = failbank::test::make_export_bank(base);
  bank::ExportOptions opt;
  opt.quiet_weight = 0.1;
  opt.model_dim = 8;
  opt.heldout_batch = 16;
  opt.noise_seed = 7;
  const fs::path ex_dir = base / "export";
  bank::export_training_set(bank_dir, ex_dir, opt);

  policy::MlpFlowConfig cfg;
  cfg.observation_dim = 8;
  cfg.width = 32;
  cfg.horizon = 10;
  cfg.model_dim = 8;
  Rng init(3);
  policy::MlpFlowPolicy pi(cfg, init);
  pi.save(base / "policy.safetensors");

  // C++: Eq. 4 on V's fixed noise with the bank normaliser, and the base-weight gradient.
  const ExportedV ev = exported_v(ex_dir);
  Rng fixed(opt.noise_seed);
  const auto v = update::make_heldout_batch(ev.set, 10, 8, fixed);
  update::FlowMatrix xt, u, vel, dv;
  update::make_xt(v.actions, v.loss_noise, v.tau, xt);
  update::flow_target(v.actions, v.loss_noise, u);
  pi.velocity(std::span<const Eigen::VectorXd* const>(v.observations), xt, v.tau, vel);
  Eigen::MatrixXd losses, coeff;
  update::per_step_losses(vel, u, 10, 8, update::PaddedDims::count, losses);
  const update::WeightedLossConfig lc{};  // k = 1, bank normaliser
  const double den = update::bank_denominator(ev.train_weights, lc.supervise_first_k, 10, v.weights.size());
  const double loss = update::weighted_first_k_loss(losses, v.weights, lc, den, &coeff);
  update::velocity_gradient(vel, u, coeff, 8, update::PaddedDims::count, dv);
  pi.set_trainable(policy::Trainable::base);
  pi.zero_gradient();
  pi.backward(dv);
  double g2 = 0.0;
  for (double g : pi.gradient()) g2 += g * g;
  const double grad_norm = std::sqrt(g2);

  REQUIRE(run(trainer() + " parity " + ex_dir.string() + " --policy " + (base / "policy.safetensors").string() + " --out " +
              (base / "parity.json").string()) == 0);
  const auto pj = nlohmann::json::parse(records::detail::read_file(base / "parity.json"));
  CHECK(loss > 0.0);
  CHECK(pj["loss"].get<double>() == Approx(loss).epsilon(1e-5));
  CHECK(pj["grad_norm"].get<double>() == Approx(grad_norm).epsilon(1e-5));

  // Train LoRA in torch (a few steps at a high rate so the candidate moves), then the guard.
  for (const char* lr : {"3e-5", "3e-2"}) {
    INFO("peak lr " << lr);
    const fs::path out = base / (std::string("train_") + lr);
    REQUIRE(run(trainer() + " train " + ex_dir.string() + " --policy " + (base / "policy.safetensors").string() + " --out " +
                out.string() + " --steps 25 --batch 16 --rank 4 --alpha 4 --peak-lr " + lr) == 0);
    const auto got = update::external_guard(ex_dir, out / "candidate_outputs.safetensors", out / "reference_outputs.safetensors");
    policy::MlpFlowPolicy cand = policy::MlpFlowPolicy::from_file(out / "candidate_policy.safetensors");
    policy::MlpFlowPolicy ref = policy::MlpFlowPolicy::from_file(base / "policy.safetensors");
    const auto want = update::compare_to_reference(update::evaluate_on_heldout(cand, v, {}, {}),
                                                   update::evaluate_on_heldout(ref, v, {}, {}), {}, 0);
    CHECK(got.accepted == want.accepted);
    CHECK(got.flow_ratio == Approx(want.flow_ratio).epsilon(1e-9));
    CHECK(got.drift == Approx(want.drift).epsilon(1e-9).margin(1e-12));
    CHECK(got.triggered_loss == Approx(want.triggered_loss).epsilon(1e-9));
    if (std::string(lr) == "3e-2") CHECK_FALSE(got.accepted);  // a large step drifts past 0.05
  }
}

// The torch trainer's batches are the library's positive-anchored sampler's (bank/batch_sampler.hpp)
// on the same stream update::update uses (Rng(seed).fork(2)), with and without the release's
// epoch replay (the export keeps only w > 0 rows, so this pins the permutation order and the anchor slot).
TEST_CASE("torch trainer draws the library's positive-anchored batches bit for bit", "[bank][export][torch]") {
  const auto base = failbank::test::fresh_dir("torch_sampler");
  const fs::path bank_dir = failbank::test::make_export_bank(base);
  bank::ExportOptions opt;
  opt.quiet_weight = 0.0;
  opt.model_dim = 8;
  opt.heldout_batch = 4;
  const fs::path ex_dir = base / "export";
  bank::export_training_set(bank_dir, ex_dir, opt);
  const std::vector<double> w = update::read_safetensors(ex_dir / "export.safetensors").tensors.at("train/weight").values;
  std::size_t positives = 0;
  for (double x : w) positives += x > 0.0;
  INFO(w.size() << " rows, " << positives << " positive");
  REQUIRE(positives >= 1);
  for (const bool replay : {false, true}) {
    INFO("replay epochs " << replay);
    const fs::path out = base / (replay ? "batches_replay.json" : "batches.json");
    REQUIRE(run(trainer() + " batches " + ex_dir.string() + " --out " + out.string() + " --seed 11 --batch 5 --count 30" +
                (replay ? " --replay-epochs" : "")) == 0);
    const auto got = nlohmann::json::parse(records::detail::read_file(out)).at("batches");
    bank::SamplerOptions so;
    so.replay_epochs = replay;
    bank::PositiveAnchoredSampler sampler(w, 5, so);
    Rng data_rng = Rng(11).fork(2);
    REQUIRE(got.size() == 30);
    for (std::size_t i = 0; i < got.size(); ++i) {
      const std::vector<std::size_t> want = sampler.next(data_rng);
      CHECK(got[i].get<std::vector<std::size_t>>() == want);
      bool anchored = false;
      for (std::size_t k : want) anchored = anchored || w[k] > 0.0;
      CHECK(anchored);
    }
  }
}

// Validation points every n steps with patience, as update::update: the trainer's points replayed
// through the library's GuardState give the same improved flags, best step and early stop; the
// candidate it keeps is the best accepted point's, and `failbank guard` on its outputs agrees.
TEST_CASE("torch trainer validates every interval, stops after patience and keeps the best accepted point", "[bank][export][torch]") {
  const auto base = failbank::test::fresh_dir("torch_validation");
  const fs::path bank_dir = failbank::test::make_export_bank(base);
  bank::ExportOptions opt;
  opt.quiet_weight = 0.1;
  opt.model_dim = 8;
  opt.heldout_batch = 16;
  opt.noise_seed = 7;
  const fs::path ex_dir = base / "export";
  bank::export_training_set(bank_dir, ex_dir, opt);
  policy::MlpFlowConfig cfg;
  cfg.observation_dim = 8;
  cfg.width = 32;
  cfg.horizon = 10;
  cfg.model_dim = 8;
  Rng init(3);
  policy::MlpFlowPolicy(cfg, init).save(base / "policy.safetensors");
  struct TorchValidationRun {
    const char* lr;
    int patience;
  };
  // A moderate rate improves for a while; a large one drifts past 0.05 and is stopped by patience.
  for (const TorchValidationRun& r : {TorchValidationRun{"1e-3", 3}, TorchValidationRun{"3e-2", 2}}) {
    INFO("peak lr " << r.lr << ", patience " << r.patience);
    const fs::path out = base / (std::string("train_") + r.lr);
    REQUIRE(run(trainer() + " train " + ex_dir.string() + " --policy " + (base / "policy.safetensors").string() + " --out " +
                out.string() + " --steps 60 --batch 8 --rank 4 --alpha 4 --validation-interval 5 --patience " +
                std::to_string(r.patience) + " --peak-lr " + r.lr) == 0);
    const auto log = nlohmann::json::parse(records::detail::read_file(out / "train_log.json"));
    const auto& pts = log.at("validation_points");
    REQUIRE(pts.size() >= 1);
    update::GuardConfig gc;
    gc.validation_interval = 5;
    gc.patience = r.patience;
    update::GuardState st(gc);
    int expected_step = 0;
    for (const auto& p : pts) {
      expected_step += 5;
      CHECK(p.at("step").get<int>() == expected_step);
      update::GuardPoint gp;
      gp.step = p.at("step").get<int>();
      gp.triggered_loss = p.at("triggered_loss").get<double>();
      gp.flow_ratio = p.at("quiet_flow_ratio").get<double>();
      gp.drift = p.at("quiet_drift").get<double>();
      gp.finite = true;
      gp.accepted = gp.flow_ratio <= gc.flow_ratio_limit && gp.drift <= gc.drift_limit;
      CHECK(p.at("accepted").get<bool>() == gp.accepted);
      st.record(gp);
      CHECK(p.at("improved").get<bool>() == gp.improved);
    }
    const bool stopped = log.at("steps_run").get<int>() < 60;
    CHECK(log.at("stopped_early").get<bool>() == stopped);
    CHECK(stopped == (st.should_stop() && pts.back().at("step").get<int>() < 60));
    CHECK(log.at("steps_run").get<int>() == pts.back().at("step").get<int>());
    CHECK(log.at("accepted").get<bool>() == st.accepted());
    const auto verdict = update::external_guard(ex_dir, out / "candidate_outputs.safetensors", out / "reference_outputs.safetensors");
    if (st.accepted()) {
      CHECK(log.at("best_step").get<int>() == st.best().step);
      CHECK(verdict.accepted);
      CHECK(verdict.triggered_loss == Approx(st.best().triggered_loss).epsilon(1e-12));
      CHECK(verdict.flow_ratio == Approx(st.best().flow_ratio).epsilon(1e-12));
    }
    if (std::string(r.lr) == "3e-2") CHECK(stopped);  // drifts off at once: patience ends it
  }
}

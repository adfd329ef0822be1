// `failbank export` (bank/export.hpp) on a derived-merged-admitted synthetic bank: the target rule,
// the weights, V's fixed noise against the in-process guard's, the .npy copies read by numpy; and
// `failbank guard` (update/external_guard.hpp) from written outputs equals the in-process guard.
#include <catch2/catch.hpp>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include "failbank/admit/admit_store.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/admit/derived_io.hpp"
#include "failbank/bank/export.hpp"
#include "failbank/policy/mlp_flow_policy.hpp"
#include "failbank/records/synthetic.hpp"
#include "failbank/update/external_guard.hpp"
#include "export_fixture.hpp"
#include "test_support.hpp"

using namespace failbank;
namespace fs = std::filesystem;

namespace {
std::vector<nlohmann::json> read_lines(const fs::path& p) {
  std::vector<nlohmann::json> out;
  const std::string s = records::detail::read_file(p);
  std::size_t pos = 0;
  while (pos < s.size()) {
    const auto e = s.find('\n', pos);
    out.push_back(nlohmann::json::parse(s.substr(pos, e - pos)));
    pos = e + 1;
  }
  return out;
}
}  // namespace

TEST_CASE("export writes the bank's training set and V with the in-process target rule, weights and fixed noise", "[bank][export]") {
  const auto base = failbank::test::fresh_dir("export");
  const fs::path bank_dir = failbank::test::make_export_bank(base);
  bank::ExportOptions opt;
  opt.quiet_weight = 0.1;  // quiet anchors enter too
  opt.model_dim = 8;
  opt.heldout_batch = 8;
  opt.heldout_seed = 3;
  opt.noise_seed = 5;
  const fs::path out = base / "export";
  const auto sum = bank::export_training_set(bank_dir, out, opt);
  CHECK_THROWS_WITH(bank::export_training_set(bank_dir, out, opt), Catch::Contains("already exists"));
  REQUIRE(sum.train_records > 0);
  CHECK(sum.horizon == 10);
  const auto st = update::read_safetensors(out / "export.safetensors");
  const auto n = static_cast<std::int64_t>(sum.train_records);
  const auto& target = st.expect("train/target", {n, 10, 8}).values;
  const auto& weight = st.expect("train/weight", {n}).values;
  const auto& first = st.expect("train/first_action", {n, 7}).values;
  st.expect("train/obs/observation/state", {n, 8});
  st.expect("train/obs/observation/image", {n, 8, 8, 3});

  // Every exported train row against its bank record: target rule, padding, weight.
  std::map<std::string, records::DerivedRecord> by_id;
  for (auto& d : admit::read_derived(bank::bank_fold_dir(bank_dir, "offset_0") / "train.jsonl")) by_id[d.record_id] = d;
  const records::BlobStore blobs(bank_dir / "blobs");
  const auto lines = read_lines(out / "records.jsonl");
  int triggered = 0, quiet = 0;
  for (const auto& line : lines) {
    if (line["split"] != "train") continue;
    const auto row = line["row"].get<std::size_t>();
    const auto& d = by_id.at(line["record_id"].get<std::string>());
    const records::NpyArray c = blobs.get(d.nominal_action_chunk_ref);
    REQUIRE(c.dtype == "<f4");
    std::vector<float> chunk(70);
    std::memcpy(chunk.data(), c.data.data(), 280);
    for (int h = 0; h < 10; ++h)
      for (int j = 0; j < 8; ++j) {
        const double got = target[row * 80 + static_cast<std::size_t>(h * 8 + j)];
        const double want = j == 7 ? 0.0 : (h == 0 && d.triggered) ? d.teacher_target(j) : static_cast<double>(chunk[static_cast<std::size_t>(h * 7 + j)]);
        CHECK(got == want);
      }
    for (int j = 0; j < 7; ++j) CHECK(first[row * 7 + static_cast<std::size_t>(j)] == target[row * 80 + static_cast<std::size_t>(j)]);
    CHECK(weight[row] == admit::record_weight(d, 0.1));
    (d.triggered ? triggered : quiet)++;
  }
  CHECK(triggered > 0);
  CHECK(quiet > 0);

  // V's fixed noise is make_heldout_batch's from Rng(noise_seed) on the same targets.
  const auto B = static_cast<std::int64_t>(sum.heldout_records);
  REQUIRE(B == 8);
  const auto& vt = st.expect("heldout/target", {B, 10, 8}).values;
  update::TrainingSet<int> vset;
  for (std::int64_t b = 0; b < B; ++b) {
    update::TrainingExample<int> ex;
    ex.target = Eigen::Map<const PaddedChunk>(vt.data() + b * 80, 10, 8);
    ex.weight = st.expect("heldout/weight", {B}).values[static_cast<std::size_t>(b)];
    vset.push_back(ex);
  }
  Rng fixed(5);
  const auto vb = update::make_heldout_batch(vset, 10, 8, fixed);
  const auto& eps = st.expect("heldout/loss_noise", {B, 10, 8}).values;
  const auto& tau = st.expect("heldout/tau", {B}).values;
  const auto& sn = st.expect("heldout/sampling_noise", {B, 10, 8}).values;
  for (std::int64_t b = 0; b < B; ++b) {
    CHECK(tau[static_cast<std::size_t>(b)] == vb.tau[b]);
    for (int i = 0; i < 80; ++i) {
      CHECK(eps[static_cast<std::size_t>(b * 80 + i)] == vb.loss_noise(b, i));
      CHECK(sn[static_cast<std::size_t>(b * 80 + i)] == vb.sampling_noise[static_cast<std::size_t>(b)](i / 8, i % 8));
    }
  }
  // Reusing the persisted V gives the same V.
  auto opt2 = opt;
  opt2.heldout_file = out / "heldout_batch.json";
  opt2.heldout_seed = 99;
  bank::export_training_set(bank_dir, base / "export2", opt2);
  CHECK(update::read_safetensors(base / "export2" / "export.safetensors").tensors.at("heldout/target").values == vt);

  // numpy (the outside trainer's reader) loads every .npy with the shape and dtype index.json states,
  // and its float64 values equal the safetensors ones.
  const fs::path script = base / "check_npy.py";
  records::detail::atomic_write_file(script,
      "import json, sys, numpy as np, struct\n"
      "d = sys.argv[1]\n"
      "idx = json.load(open(d + '/index.json'))\n"
      "raw = open(d + '/export.safetensors', 'rb').read()\n"
      "n = struct.unpack('<Q', raw[:8])[0]\n"
      "head = json.loads(raw[8:8 + n])\n"
      "for t in idx['tensors']:\n"
      "    a = np.load(d + '/' + t['npy_file'])\n"
      "    assert list(a.shape) == t['shape'], t['name']\n"
      "    assert a.dtype.str == t['npy_dtype'], (t['name'], a.dtype.str)\n"
      "    s, e = head[t['name']]['data_offsets']\n"
      "    b = np.frombuffer(raw[8 + n + s:8 + n + e], dtype='<f8').reshape(t['shape'])\n"
      "    assert np.array_equal(a.astype('<f8'), b), t['name']\n"
      "print('ok', len(idx['tensors']))\n",
      false);
  const std::string cmd = std::string(FAILBANK_PYTHON) + " " + script.string() + " " + out.string();
  CHECK(std::system(cmd.c_str()) == 0);
}

TEST_CASE("guard verdict from written outputs on V equals the in-process guard's", "[bank][export][guard]") {
  const auto base = failbank::test::fresh_dir("export_guard");
  const fs::path bank_dir = failbank::test::make_export_bank(base);
  bank::ExportOptions opt;
  opt.quiet_weight = 0.1;
  opt.model_dim = 8;
  opt.heldout_batch = 8;
  bank::export_training_set(bank_dir, base / "export", opt);
  const auto st = update::read_safetensors(base / "export" / "export.safetensors");
  const std::int64_t B = 8;
  const auto& state = st.expect("heldout/obs/observation/state", {B, 8}).values;
  std::vector<Eigen::VectorXd> obs;
  update::TrainingSet<Eigen::VectorXd> vset;
  for (std::int64_t b = 0; b < B; ++b) {
    update::TrainingExample<Eigen::VectorXd> ex;
    ex.observation = Eigen::Map<const Eigen::VectorXd>(state.data() + b * 8, 8);
    ex.target = Eigen::Map<const PaddedChunk>(st.tensors.at("heldout/target").values.data() + b * 80, 10, 8);
    ex.weight = st.tensors.at("heldout/weight").values[static_cast<std::size_t>(b)];
    vset.push_back(ex);
  }
  Rng fixed(opt.noise_seed);
  const auto v = update::make_heldout_batch(vset, 10, 8, fixed);
  policy::MlpFlowConfig cfg;
  cfg.observation_dim = 8;
  cfg.width = 32;
  cfg.horizon = 10;
  cfg.model_dim = 8;
  Rng r1(1), r2(2);
  policy::MlpFlowPolicy ref(cfg, r1), other(cfg, r2);
  auto outputs = [&](policy::MlpFlowPolicy& p, const fs::path& file) {
    update::FlowMatrix xt, u, vel;
    update::make_xt(v.actions, v.loss_noise, v.tau, xt);
    update::flow_target(v.actions, v.loss_noise, u);
    p.velocity(std::span<const Eigen::VectorXd* const>(v.observations), xt, v.tau, vel);
    Eigen::MatrixXd losses, first(B, 8);
    update::per_step_losses(vel, u, 10, 8, update::PaddedDims::count, losses);
    for (std::int64_t b = 0; b < B; ++b) first.row(b) = p.sample(*v.observations[static_cast<std::size_t>(b)], v.sampling_noise[static_cast<std::size_t>(b)]).row(0);
    update::write_guard_outputs(file, losses, first);
  };
  outputs(ref, base / "ref.safetensors");
  outputs(other, base / "other.safetensors");
  const update::GuardConfig gc;
  const auto in_ref = update::evaluate_on_heldout(ref, v, {}, {});
  for (auto* cand : {&ref, &other}) {
    const auto in_cand = update::evaluate_on_heldout(*cand, v, {}, {});
    const auto want = update::compare_to_reference(in_cand, in_ref, gc, 0);
    const auto got = update::external_guard(base / "export", cand == &ref ? base / "ref.safetensors" : base / "other.safetensors",
                                            base / "ref.safetensors", gc);
    CHECK(got.accepted == want.accepted);
    CHECK(got.flow_ratio == Approx(want.flow_ratio).epsilon(1e-12));
    CHECK(got.drift == Approx(want.drift).epsilon(1e-12));
    CHECK(got.triggered_loss == Approx(want.triggered_loss).epsilon(1e-12));
    CHECK(got.accepted == (cand == &ref));  // itself: ratio 1, drift 0; another init: far off
  }
  // A file of the wrong shape is refused with its name.
  update::write_guard_outputs(base / "bad.safetensors", Eigen::MatrixXd::Zero(B, 9), Eigen::MatrixXd::Zero(B, 8));
  CHECK_THROWS_WITH(update::external_guard(base / "export", base / "bad.safetensors", base / "ref.safetensors"),
                    Catch::Contains("bad.safetensors") && Catch::Contains("flow_loss"));
}

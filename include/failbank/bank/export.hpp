#pragma once
// The admitted bank as a training set for an outside trainer (a JAX or PyTorch pi0 / pi0.5 LoRA
// run): everything the in-process update reads, already resolved, so the trainer needs no copy of
// the target rule, the weights or the fixed held-out noise.
//
// <out>/export.safetensors  every tensor (F64; integer and flag tensors as exact F64 values)
// <out>/npy/<name>.npy      the same tensors, '/' in the name as "__", with natural dtypes
//                           (obs tensors keep the blob dtype, e.g. uint8 images)
// <out>/index.json          tensor table (shape, dtype, meaning), the loss, the rounds, the recipe
// <out>/records.jsonl       one line per exported row: split, row, record_id, episode, blob refs
// <out>/heldout_batch.json  V's record ids (bank/heldout.hpp; reusable via ExportOptions::heldout_file)
//
// Per train record (only w > 0, as no w = 0 record ever enters a batch, §6.2; content order):
//   target [H, D]   make_training_chunk: the nominal chunk padded to D with row 0 replaced by the
//                   teacher target for a triggered record (a quiet anchor keeps its nominal row 0)
//   weight w        η if triggered, λ_q if quiet (§6.1)
// V (heldout/*) additionally carries the fixed loss noise ε, τ and the sampling noise, drawn from
// Rng(noise_seed) in update::make_heldout_batch's order, so an outside evaluation of V is paired
// exactly as the in-process guard's.
// The loss the weights belong to (paper §4 Eq. 4, update/weighted_loss.hpp):
//   ℓ[b,h] = mean_d (v_θ(x_τ, τ | o)[h, d] − (ε − a)[h, d])²,  x_τ = τ ε + (1 − τ) a
//   L = Σ_b Σ_{h<k} w_b ℓ[b,h] / den,  den = (bank) max(1, Σ_bank w · min(k, H)) · B / N
//                                            (batch, release) max(1, Σ_batch w · min(k, H))
// The output is built in a sibling temp directory and renamed into place.
#include <unistd.h>

#include <cstdint>
#include <cstring>
#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/bank/merge.hpp"
#include "failbank/admit/round.hpp"
#include "failbank/bank/heldout.hpp"
#include "failbank/core/compilation.hpp"
#include "failbank/records/blob_store.hpp"
#include "failbank/records/content_order.hpp"
#include "failbank/records/npy.hpp"
#include "failbank/records/output_guard.hpp"
#include "failbank/update/guard.hpp"
#include "failbank/update/safetensors.hpp"
#include "failbank/update/training_set.hpp"
#include "failbank/update/weighted_loss.hpp"

namespace failbank::bank {

inline constexpr std::string_view kExportSchema = "failbank_training_export/v1";

struct ExportOptions {
  std::string fold = "offset_0";
  double quiet_weight = 0.0;                  ///< λ_q (0 for the main update, App. E.4)
  Eigen::Index model_dim = 32;                ///< D: chunks padded to openpi's 32 action dims
  std::size_t heldout_batch = kDefaultHeldoutBatch;
  std::uint64_t heldout_seed = 0;             ///< V's selection (bank/heldout.hpp)
  std::uint64_t noise_seed = 0;               ///< V's fixed ε, τ, sampling noise (GuardConfig::seed)
  std::filesystem::path heldout_file;         ///< reuse a persisted V (empty: select from heldout_seed)
  update::WeightedLossConfig loss{};
  update::FlowMatchingConfig flow{};
};

struct ExportSummary {
  std::size_t train_records = 0;
  std::size_t train_dropped_zero_weight = 0;
  std::size_t heldout_records = 0;
  Eigen::Index horizon = 0, model_dim = 0;
  double bank_weight_mass = 0.0;  ///< Σ_train w (m = [w > 0] holds for every exported row)
  std::vector<std::string> tensors;
};

namespace detail {
struct ExportTensor {
  std::string name;
  std::string npy_dtype;  ///< dtype of the .npy copy
  std::vector<std::int64_t> shape;
  std::vector<double> values;  ///< for safetensors (F64)
  std::string npy_bytes;       ///< raw C-order bytes of the .npy copy
  std::string meaning;
};

inline std::vector<double> as_doubles(const records::NpyArray& a, const ErrorSite& at) {
  const auto n = static_cast<std::size_t>(a.element_count());
  std::vector<double> v(n);
  if (a.dtype == "<f8" && a.data.size() == n * 8) {
    std::memcpy(v.data(), a.data.data(), a.data.size());
  } else if (a.dtype == "<f4" && a.data.size() == n * 4) {
    for (std::size_t i = 0; i < n; ++i) {
      float f;
      std::memcpy(&f, a.data.data() + 4 * i, 4);
      v[i] = f;
    }
  } else if (a.dtype == "|u1" && a.data.size() == n) {
    for (std::size_t i = 0; i < n; ++i) v[i] = static_cast<unsigned char>(a.data[i]);
  } else {
    throw format_error(at, "expected a float64, float32 or uint8 blob of consistent size, got " + a.dtype);
  }
  return v;
}

template <class T>
ExportTensor make_tensor(std::string name, std::vector<std::int64_t> shape, const std::vector<double>& values, std::string meaning) {
  ExportTensor t;
  t.name = std::move(name);
  t.npy_dtype = records::detail::npy_descr<T>();
  t.shape = std::move(shape);
  t.values = values;
  t.npy_bytes.resize(values.size() * sizeof(T));
  for (std::size_t i = 0; i < values.size(); ++i) {
    const T x = static_cast<T>(values[i]);
    std::memcpy(t.npy_bytes.data() + i * sizeof(T), &x, sizeof(T));
  }
  t.meaning = std::move(meaning);
  return t;
}

struct SplitRows {
  std::vector<const records::DerivedRecord*> rows;
  std::vector<update::TrainingExample<std::size_t>> examples;  ///< observation = row index
};
}  // namespace detail

/// Export the bank at `bank_dir` (fold `options.fold`) into `out` (which must not exist).
FAILBANK_DECL ExportSummary export_training_set(const std::filesystem::path& bank_dir, const std::filesystem::path& out,
                                                const ExportOptions& options = {})
#if FAILBANK_DEFINITIONS
{
  namespace fs = std::filesystem;
  if (fs::exists(out)) throw invalid_argument(ErrorSite{out.string(), "", ""}, "export directory already exists");
  {
    std::vector<fs::path> inputs{bank_dir};
    for (const char* sub : {"blobs", "episodes"})
      if (fs::exists(bank_dir / sub)) inputs.push_back(bank_dir / sub);
    records::refuse_overlap("export", out, inputs);
  }
  if (options.model_dim < kActionDim)
    throw invalid_argument(ErrorSite{"", "", "model_dim"}, "model_dim must be >= 7");
  const fs::path fdir = bank_fold_dir(bank_dir, options.fold);
  const fs::path train_file = fdir / "train.jsonl", val_file = fdir / "validation.jsonl";
  const records::BlobStore blobs(bank_dir / "blobs");
  auto by_content = [](std::vector<records::DerivedRecord> v) {
    records::sort_content_order(v);
    return v;
  };
  const auto train_all = by_content(admit::read_derived(train_file));
  const auto val = by_content(admit::read_derived(val_file));

  ExportSummary sum;
  // Chunks: every record's nominal chunk must be H × 7 with one H for the bank.
  auto example_of = [&](const records::DerivedRecord& d, std::size_t row, const fs::path& file) {
    const ErrorSite at{file.string(), d.record_id, "nominal_action_chunk_ref"};
    const records::NpyArray a = blobs.get(d.nominal_action_chunk_ref);
    if (a.shape.size() != 2 || a.shape[1] != kActionDim) throw dimension_error(at, "nominal chunk is not H x 7");
    if (sum.horizon == 0) sum.horizon = a.shape[0];
    if (a.shape[0] != sum.horizon)
      throw dimension_error(at, "nominal chunk has H = " + std::to_string(a.shape[0]) + ", the bank's first has " + std::to_string(sum.horizon));
    const auto v = detail::as_doubles(a, at);
    ActionChunk c(sum.horizon, kActionDim);
    std::memcpy(c.data(), v.data(), v.size() * sizeof(double));
    update::TrainingExample<std::size_t> ex;
    ex.observation = row;
    ex.target = update::make_training_chunk(c, d.teacher_target, d.triggered, options.model_dim);
    ex.weight = admit::record_weight(d, options.quiet_weight);
    ex.triggered = d.triggered;
    if (!ex.target.allFinite()) throw invalid_argument(ErrorSite{file.string(), d.record_id, "target"}, "not finite");
    return ex;
  };

  detail::SplitRows train, heldout;
  for (const auto& d : train_all) {
    auto ex = example_of(d, train.rows.size(), train_file);
    if (!(ex.weight > 0.0)) {
      ++sum.train_dropped_zero_weight;
      continue;
    }
    train.rows.push_back(&d);
    train.examples.push_back(std::move(ex));
  }
  if (train.rows.empty()) throw invalid_argument(ErrorSite{train_file.string(), "", "weight"}, "no train record has w > 0");
  HeldoutBatch v;
  if (!options.heldout_file.empty()) {
    v = read_heldout(options.heldout_file);
    v.indices = resolve_heldout(v, val, options.heldout_file.string());
  } else {
    v = select_heldout_batch(val, options.quiet_weight, options.heldout_batch, options.heldout_seed);
  }
  for (auto i : v.indices) {
    heldout.rows.push_back(&val[i]);
    heldout.examples.push_back(example_of(val[i], heldout.rows.size() - 1, val_file));
  }
  const Eigen::Index H = sum.horizon, D = options.model_dim;
  Rng fixed_rng(options.noise_seed);
  const auto vb = update::make_heldout_batch(heldout.examples, H, D, fixed_rng, options.flow);

  std::vector<detail::ExportTensor> tensors;
  auto split_tensors = [&](const std::string& split, const detail::SplitRows& s, const fs::path& file) {
    const auto n = static_cast<std::int64_t>(s.rows.size());
    std::vector<double> target, first, weight, trig, round, offset;
    std::map<std::string, std::int64_t> round_index;
    for (std::size_t i = 0; i < s.rows.size(); ++i) {
      const auto& ex = s.examples[i];
      target.insert(target.end(), ex.target.data(), ex.target.data() + ex.target.size());
      for (int j = 0; j < kActionDim; ++j) first.push_back(ex.target(0, j));
      weight.push_back(ex.weight);
      trig.push_back(ex.triggered ? 1.0 : 0.0);
      const std::string tag = s.rows[i]->bank_round.value_or("");
      round_index.emplace(tag, 0);
      char* end = nullptr;
      const long off = std::strtol(s.rows[i]->offset.c_str(), &end, 10);
      offset.push_back(end && *end == '\0' && !s.rows[i]->offset.empty() ? static_cast<double>(off) : -1.0);
    }
    std::int64_t k = 0;
    for (auto& [tag, idx] : round_index) idx = k++;  // rounds by tag, sorted
    for (const auto* d : s.rows) round.push_back(static_cast<double>(round_index.at(d->bank_round.value_or(""))));
    tensors.push_back(detail::make_tensor<double>(split + "/target", {n, H, D}, target,
        "training chunk: nominal chunk padded to D with row 0 = teacher target if triggered (quiet anchor: nominal row 0)"));
    tensors.push_back(detail::make_tensor<double>(split + "/first_action", {n, kActionDim}, first,
        "the supervised first action a_0 = target[:, 0, :7]"));
    tensors.push_back(detail::make_tensor<double>(split + "/weight", {n}, weight, "w: eta if triggered, lambda_q if quiet (paper Eq. 4)"));
    tensors.push_back(detail::make_tensor<std::uint8_t>(split + "/triggered", {n}, trig, "z: 1 if the teacher corrected this step"));
    tensors.push_back(detail::make_tensor<std::int64_t>(split + "/round", {n}, round, "index into index.json rounds[split] (bank_round tag)"));
    tensors.push_back(detail::make_tensor<std::int64_t>(split + "/offset", {n}, offset, "initial-state offset (the fold key), -1 if not an int"));
    // Observation refs: every key that all rows carry with one dtype and shape becomes a tensor.
    std::map<std::string, std::size_t> key_count;
    for (const auto* d : s.rows)
      for (const auto& [key, ref] : d->observation_refs) ++key_count[key];
    for (const auto& [key, count] : key_count) {
      if (count != s.rows.size()) continue;
      std::string dtype, bytes;
      std::vector<std::int64_t> shape;
      std::vector<double> vals;
      bool ok = true;
      for (const auto* d : s.rows) {
        const records::NpyArray a = blobs.get(d->observation_refs.at(key));
        if (dtype.empty()) {
          dtype = a.dtype;
          shape = a.shape;
        }
        if (a.dtype != dtype || a.shape != shape) {
          ok = false;
          break;
        }
        bytes += a.data;
        const auto x = detail::as_doubles(a, ErrorSite{file.string(), d->record_id, "observation_refs." + key});
        vals.insert(vals.end(), x.begin(), x.end());
      }
      if (!ok) continue;
      detail::ExportTensor t;
      t.name = split + "/obs/" + key;
      t.npy_dtype = dtype;
      t.shape = {n};
      t.shape.insert(t.shape.end(), shape.begin(), shape.end());
      t.values = std::move(vals);
      t.npy_bytes = std::move(bytes);
      t.meaning = "observation_refs['" + key + "'] of each row, stacked (blob dtype " + dtype + ", unnormalised)";
      tensors.push_back(std::move(t));
    }
    nlohmann::json rounds = nlohmann::json::array();
    for (const auto& [tag, idx] : round_index) rounds.push_back(tag);
    return rounds;
  };
  nlohmann::json rounds;
  rounds["train"] = split_tensors("train", train, train_file);
  rounds["heldout"] = split_tensors("heldout", heldout, val_file);
  const auto B = static_cast<std::int64_t>(heldout.rows.size());
  auto flat = [](const auto& m) { return std::vector<double>(m.data(), m.data() + m.size()); };
  tensors.push_back(detail::make_tensor<double>("heldout/loss_noise", {B, H, D}, flat(vb.loss_noise), "epsilon: fixed loss noise of V"));
  tensors.push_back(detail::make_tensor<double>("heldout/tau", {B}, flat(vb.tau), "tau: fixed flow time of V (tau = 1 is noise)"));
  std::vector<double> sn;
  for (const auto& e : vb.sampling_noise) sn.insert(sn.end(), e.data(), e.data() + e.size());
  tensors.push_back(detail::make_tensor<double>("heldout/sampling_noise", {B, H, D}, sn,
      "x at tau = 1 for V's first actions (10-step Euler to tau = 0, a_0 = x[0, :])"));

  for (const auto& ex : train.examples) sum.bank_weight_mass += ex.weight;
  const int k = options.loss.supervise_first_k;
  const double steps = update::supervised_steps(k, H);
  sum.train_records = train.rows.size();
  sum.heldout_records = heldout.rows.size();
  sum.model_dim = D;

  // Write into a sibling work dir (ours: records::make_work_dir), then publish it by one rename.
  records::WorkDirGuard work{records::make_work_dir(out)};
  const fs::path& tmp = work.path;
  records::detail::make_dirs(tmp / "npy");
  {
    std::vector<update::Tensor> st;
    nlohmann::json table = nlohmann::json::array();
    for (const auto& t : tensors) {
      st.push_back(update::Tensor{t.name, update::Dtype::f64, t.shape, t.values});
      std::string file = t.name;
      for (auto pos = file.find('/'); pos != std::string::npos; pos = file.find('/')) file.replace(pos, 1, "__");
      records::NpyArray a{t.npy_dtype, t.shape, t.npy_bytes};
      records::detail::atomic_write_file(tmp / "npy" / (file + ".npy"), records::npy_encode(a), false);
      table.push_back({{"name", t.name}, {"shape", t.shape}, {"safetensors_dtype", "F64"}, {"npy_dtype", t.npy_dtype},
                       {"npy_file", "npy/" + file + ".npy"}, {"meaning", t.meaning}});
      sum.tensors.push_back(t.name);
    }
    update::write_safetensors(tmp / "export.safetensors", st, {{"schema_version", std::string(kExportSchema)}});
    nlohmann::json lines;
    std::string rec;
    auto add_records = [&](const std::string& split, const detail::SplitRows& s) {
      for (std::size_t i = 0; i < s.rows.size(); ++i) {
        const auto& d = *s.rows[i];
        nlohmann::json refs = nlohmann::json::object();
        for (const auto& [key, ref] : d.observation_refs) refs[key] = ref;
        rec += nlohmann::json{{"split", split}, {"row", i}, {"record_id", d.record_id}, {"episode_id", d.episode_id},
                              {"step_index", d.step_index}, {"offset", d.offset}, {"bank_round", d.bank_round.value_or("")},
                              {"triggered", d.triggered}, {"curriculum_stage", d.curriculum_stage},
                              {"observation_refs", refs}, {"nominal_action_chunk_ref", d.nominal_action_chunk_ref ? nlohmann::json(*d.nominal_action_chunk_ref) : nlohmann::json(nullptr)}}
                   .dump() +
               "\n";
      }
    };
    add_records("train", train);
    add_records("heldout", heldout);
    records::detail::atomic_write_file(tmp / "records.jsonl", rec, false);
    write_heldout(tmp / kHeldoutFile, v, false);
    nlohmann::json index = {
        {"schema_version", std::string(kExportSchema)},
        {"bank", fs::absolute(bank_dir).string()},
        {"fold", options.fold},
        {"horizon", H},
        {"model_dim", D},
        {"action_dim", kActionDim},
        {"quiet_weight", options.quiet_weight},
        {"train_records", sum.train_records},
        {"train_dropped_zero_weight", sum.train_dropped_zero_weight},
        {"heldout_records", sum.heldout_records},
        {"heldout", {{"seed", v.seed}, {"batch_size", v.batch_size}, {"noise_seed", options.noise_seed},
                     {"noise_draw_order", "epsilon row by row, then tau, then sampling noise, from one Rng(noise_seed)"}}},
        {"rounds", rounds},
        {"flow", {{"tau", "0.999 * Beta(1.5, 1) + 0.001"}, {"x_tau", "tau * eps + (1 - tau) * a"}, {"u", "eps - a"},
                  {"per_step_loss", options.flow.padded_dims == update::PaddedDims::count ? "mean over all D dims of (v - u)^2"
                                                                                           : "mean over the first 7 dims of (v - u)^2"},
                  {"sampling", "Euler from tau = 1 to 0 in 10 steps, x <- x - v / 10"}}},
        {"loss", {{"equation", "paper Eq. 4: L = sum_b sum_{h<k} w_b l[b,h] / den"},
                  {"supervise_first_k", k},
                  {"normaliser", options.loss.normaliser == update::Normaliser::bank ? "bank" : "batch"},
                  {"bank_weight_mass", sum.bank_weight_mass},
                  {"bank_size", sum.train_records},
                  {"bank_denominator_full", std::max(1.0, sum.bank_weight_mass * steps)},
                  {"den_bank", "max(1, bank_weight_mass * min(k, H)) * B / bank_size for a mini-batch of B rows"},
                  {"den_batch", "max(1, sum_batch w * min(k, H)) (the release)"},
                  {"on_heldout", "triggered loss: the batch normaliser on all of V; flow loss: plain mean of l over V x H"}}},
        {"guard", {{"flow_ratio", "mean_V l(candidate) / max(mean_V l(reference), FLT_MIN) <= 1.10"},
                   {"drift", "mean over V x D of |a0(candidate) - a0(reference)| <= 0.05"},
                   {"command", "failbank guard <export> --candidate C --reference R"}}},
        {"tensors", table}};
    records::detail::atomic_write_file(tmp / "index.json", index.dump(2) + "\n", false);
    records::write_marker(tmp, "export");
    records::publish_dir(tmp, out, false, /*replace=*/false);
    work.armed = false;
  }
  return sum;
}
#else
;
#endif

}  // namespace failbank::bank

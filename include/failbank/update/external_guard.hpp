#pragma once
// The guard's verdict (paper §4 Eqs. 5–6, App. E.7; update/guard.hpp) from outputs an outside
// trainer wrote on the exported held-out batch V (bank/export.hpp), so a JAX or PyTorch run keeps
// the library's guard. Each policy's outputs are one safetensors file with
//   flow_loss  [B, H]  ℓ[b,h] = mean_d (v − u)² on V with V's fixed ε and τ (heldout/loss_noise, heldout/tau)
//   first_actions [B, D]  a₀ of the 10-step Euler sample from heldout/sampling_noise
// in V's row order (F32 or F64). The triggered loss is the weighted first-k loss on V with V's
// weights (heldout/weight) and the batch normaliser (on V the bank is the batch).
#include <filesystem>
#include <span>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"
#include "failbank/update/guard.hpp"
#include "failbank/update/safetensors.hpp"
#include "failbank/update/weighted_loss.hpp"

namespace failbank::update {

/// V's weights and shape from an export's safetensors.
struct ExportedHeldout {
  std::vector<double> weights;
  Eigen::Index batch = 0, horizon = 0, model_dim = 0;
};

inline ExportedHeldout read_exported_heldout(const std::filesystem::path& export_dir) {
  const SafetensorsFile f = read_safetensors(export_dir / "export.safetensors");
  const auto it = f.tensors.find("heldout/target");
  if (it == f.tensors.end() || it->second.shape.size() != 3)
    throw format_error(ErrorSite{f.path, "heldout/target", "shape"}, "expected a [B, H, D] tensor");
  ExportedHeldout v;
  v.batch = it->second.shape[0];
  v.horizon = it->second.shape[1];
  v.model_dim = it->second.shape[2];
  v.weights = f.expect("heldout/weight", {v.batch}).values;
  return v;
}

/// One policy's outputs on V as the guard sees them; errors name the file and tensor.
FAILBANK_DECL GuardEvaluation read_guard_outputs(const std::filesystem::path& path, const ExportedHeldout& v,
                                                 const WeightedLossConfig& loss_cfg = {})
#if FAILBANK_DEFINITIONS
{
  const SafetensorsFile f = read_safetensors(path);
  const Tensor& l = f.expect("flow_loss", {v.batch, v.horizon});
  const Tensor& a = f.expect("first_actions", {v.batch, v.model_dim});
  Eigen::MatrixXd losses(v.batch, v.horizon);
  for (Eigen::Index b = 0; b < v.batch; ++b)
    for (Eigen::Index h = 0; h < v.horizon; ++h) losses(b, h) = l.values[static_cast<std::size_t>(b * v.horizon + h)];
  GuardEvaluation out;
  out.flow_loss = losses.mean();
  WeightedLossConfig on_v = loss_cfg;
  on_v.normaliser = Normaliser::batch;  // as evaluate_on_heldout: on V the bank is the batch
  out.triggered_loss = weighted_first_k_loss(losses, v.weights, on_v, 1.0);
  out.first_actions.resize(v.batch, v.model_dim);
  for (Eigen::Index b = 0; b < v.batch; ++b)
    for (Eigen::Index d = 0; d < v.model_dim; ++d) out.first_actions(b, d) = a.values[static_cast<std::size_t>(b * v.model_dim + d)];
  return out;
}
#else
;
#endif

/// Write one policy's outputs in the format read_guard_outputs reads (for C++ policies).
inline void write_guard_outputs(const std::filesystem::path& path, const Eigen::MatrixXd& flow_loss, const Eigen::MatrixXd& first_actions) {
  auto flat = [](const Eigen::MatrixXd& m) {
    std::vector<double> v;
    for (Eigen::Index i = 0; i < m.rows(); ++i)
      for (Eigen::Index j = 0; j < m.cols(); ++j) v.push_back(m(i, j));
    return v;
  };
  write_safetensors(path, {Tensor{"first_actions", Dtype::f64, {first_actions.rows(), first_actions.cols()}, flat(first_actions)},
                           Tensor{"flow_loss", Dtype::f64, {flow_loss.rows(), flow_loss.cols()}, flat(flow_loss)}});
}

/// The verdict (one validation point) of a candidate against the reference.
inline GuardPoint external_guard(const std::filesystem::path& export_dir, const std::filesystem::path& candidate,
                                 const std::filesystem::path& reference, const GuardConfig& cfg = {},
                                 const WeightedLossConfig& loss_cfg = {}) {
  const ExportedHeldout v = read_exported_heldout(export_dir);
  const GuardEvaluation c = read_guard_outputs(candidate, v, loss_cfg);
  const GuardEvaluation r = read_guard_outputs(reference, v, loss_cfg);
  return compare_to_reference(c, r, cfg, 0);
}

FAILBANK_DECL nlohmann::json guard_point_json(const GuardPoint& p, const GuardConfig& cfg)
#if FAILBANK_DEFINITIONS
{
  return {{"accepted", p.accepted},       {"finite", p.finite},
          {"quiet_flow_ratio", p.flow_ratio}, {"quiet_action_drift", p.drift},
          {"triggered_loss", p.triggered_loss}, {"quiet_flow_loss", p.flow_loss},
          {"quiet_flow_loss_ratio_limit", cfg.flow_ratio_limit}, {"quiet_action_drift_limit", cfg.drift_limit}};
}
#else
;
#endif

}  // namespace failbank::update

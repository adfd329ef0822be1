#pragma once
// Low-rank adapters (paper §4 Stage 4, App. E.1 Table "Policy-update hyperparameters";
// aegis-arena-openpi.md §C.5; reference-implementation.md §6.5, §6.7). A linear layer y = x·W + b
// with W of shape [in, out] becomes y = x·(W + s·A·B) + b, A: [in, r], B: [r, out], s = α/r
// (rsLoRA off). Every round fits a *fresh* adapter from the same base.
#include <Eigen/Core>

#include <cmath>
#include <string>
#include <vector>

#include "failbank/core/error.hpp"
#include "failbank/core/rng.hpp"

namespace failbank::update {

/// How a fresh adapter starts.
enum class LoraInit {
  zero_b,         ///< A ~ N(0, σ²), B = 0: the adapted policy starts exactly at the base (default)
  openpi_normal,  ///< openpi lora.py: A, B ~ N(0, 0.01²), so the start state is base + s·A₀B₀
};

struct LoraConfig {
  int rank = 32;           ///< the 300M action expert's rank 32 (paper App. E.1)
  double alpha = 32.0;     ///< α = 32, so the scale α/r = 1
  LoraInit init = LoraInit::zero_b;
  double init_stddev = 0.01;  ///< σ of the normal init (openpi's 0.01), used for A (and B if openpi)
  /// Which linear layers get an adapter, by index in the policy's own order; empty = all of them
  /// (openpi puts LoRA on chosen weights only, §C.5; the bundled MLP adapts every layer by default).
  std::vector<int> layers{};

  double scale() const { return alpha / static_cast<double>(rank); }
  void validate() const {
    if (rank < 1) throw invalid_argument(ErrorSite{"", "", "lora.rank"}, "must be >= 1");
    if (!(alpha > 0.0) || !std::isfinite(alpha)) throw invalid_argument(ErrorSite{"", "", "lora.alpha"}, "must be finite and > 0");
    if (!(init_stddev >= 0.0)) throw invalid_argument(ErrorSite{"", "", "lora.init_stddev"}, "must be >= 0");
    for (int l : layers)
      if (l < 0) throw invalid_argument(ErrorSite{"", "", "lora.layers"}, "layer indices must be >= 0");
  }
};

/// Draw a fresh (A, B) pair in place, A drawn first (row-major order), then B.
template <class DA, class DB>
void init_lora(Eigen::MatrixBase<DA>& a, Eigen::MatrixBase<DB>& b, const LoraConfig& cfg, Rng& rng) {
  using S = typename DA::Scalar;
  for (Eigen::Index i = 0; i < a.rows(); ++i)
    for (Eigen::Index j = 0; j < a.cols(); ++j) a(i, j) = static_cast<S>(cfg.init_stddev * rng.normal());
  if (cfg.init == LoraInit::zero_b) {
    b.setZero();
  } else {
    for (Eigen::Index i = 0; i < b.rows(); ++i)
      for (Eigen::Index j = 0; j < b.cols(); ++j) b(i, j) = static_cast<S>(cfg.init_stddev * rng.normal());
  }
}

/// W ← W + s·A·B (reference-implementation.md §6.7: the delta is computed in at least the
/// weight's precision and must have W's shape).
template <class DW, class DA, class DB>
void fold_lora(Eigen::MatrixBase<DW>& w, const Eigen::MatrixBase<DA>& a, const Eigen::MatrixBase<DB>& b,
               double scale, const std::string& layer = {}) {
  if (a.rows() != w.rows() || b.cols() != w.cols() || a.cols() != b.rows())
    throw dimension_error(ErrorSite{"", layer, "lora"}, "fold: A·B does not have the shape of W");
  using S = typename DW::Scalar;
  w.noalias() += static_cast<S>(scale) * (a * b);
}

}  // namespace failbank::update

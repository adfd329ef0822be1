#pragma once
// AdamW after a global-norm gradient clip, with optax semantics (openpi training/optimizer.py;
// aegis-arena-openpi.md §C.6): optax.chain(clip_by_global_norm(1.0), adamw(lr, b1=0.9, b2=0.95,
// eps=1e-8, weight_decay=1e-10)). Per coordinate, at update t = 1, 2, …:
//   m ← β1 m + (1−β1) g,  v ← β2 v + (1−β2) g²,  m̂ = m/(1−β1^t),  v̂ = v/(1−β2^t)
//   θ ← θ − lr·( m̂/(√v̂ + ε) + wd·θ )
// The state is flat, so any policy that exposes its trainable parameters as one span can use it.
#include <cmath>
#include <cstddef>
#include <span>
#include <vector>

#include <Eigen/Core>

#include "failbank/core/error.hpp"

namespace failbank::update {

struct AdamWConfig {
  double b1 = 0.9;
  double b2 = 0.95;
  double eps = 1e-8;
  double weight_decay = 1e-10;
  double clip_global_norm = 1.0;  ///< applied to the raw gradient before AdamW (≤ 0 disables)
};

/// ‖g‖₂ over all coordinates.
template <class T>
double global_norm(std::span<const T> g) {
  double s = 0.0;
  for (T x : g) s += static_cast<double>(x) * static_cast<double>(x);
  return std::sqrt(s);
}

/// Scale g by min(1, max_norm/‖g‖) (optax.clip_by_global_norm). Returns the pre-clip norm.
template <class T>
double clip_by_global_norm(std::span<T> g, double max_norm) {
  const double n = global_norm(std::span<const T>(g.data(), g.size()));
  if (max_norm > 0.0 && n > max_norm) {
    const T f = static_cast<T>(max_norm / n);
    for (T& x : g) x *= f;
  }
  return n;
}

template <class T = double>
class AdamW {
 public:
  AdamW() = default;
  AdamW(std::size_t n, const AdamWConfig& cfg)
      : cfg_(cfg),
        m_(Moments::Zero(static_cast<Eigen::Index>(n))),
        v_(Moments::Zero(static_cast<Eigen::Index>(n))) {}

  std::size_t size() const { return static_cast<std::size_t>(m_.size()); }
  long long count() const { return t_; }
  const AdamWConfig& config() const { return cfg_; }

  /// Clip `grad` in place, then apply one AdamW update with learning rate `lr` to `params`.
  /// Returns the gradient's global norm before clipping.
  double step(std::span<T> params, std::span<T> grad, double lr) {
    if (params.size() != size() || grad.size() != size())
      throw dimension_error("AdamW::step: parameter/gradient size differs from the optimiser state");
    const double gnorm = clip_by_global_norm(grad, cfg_.clip_global_norm);
    ++t_;
    const double bc1 = 1.0 - std::pow(cfg_.b1, static_cast<double>(t_));
    const double bc2 = 1.0 - std::pow(cfg_.b2, static_cast<double>(t_));
    const T b1 = static_cast<T>(cfg_.b1), b2 = static_cast<T>(cfg_.b2);
    const T ob1 = static_cast<T>(1.0 - cfg_.b1), ob2 = static_cast<T>(1.0 - cfg_.b2);
    const T inv_bc1 = static_cast<T>(1.0 / bc1), inv_bc2 = static_cast<T>(1.0 / bc2);
    const T eps = static_cast<T>(cfg_.eps), wd = static_cast<T>(cfg_.weight_decay), tlr = static_cast<T>(lr);
    T* __restrict p = params.data();
    const T* __restrict g = grad.data();
    T* __restrict m = m_.data();
    T* __restrict v = v_.data();
    const std::size_t n = size();
    for (std::size_t i = 0; i < n; ++i) {
      m[i] = b1 * m[i] + ob1 * g[i];
      v[i] = b2 * v[i] + ob2 * g[i] * g[i];
      const T mhat = m[i] * inv_bc1;
      const T vhat = v[i] * inv_bc2;
      p[i] -= tlr * (mhat / (std::sqrt(vhat) + eps) + wd * p[i]);
    }
    return gnorm;
  }

 private:
  AdamWConfig cfg_{};
  // Eigen storage rather than std::vector: GCC 12 reports a false -Wfree-nonheap-object on
  // std::vector<double> members here once train_base is inlined at -O2.
  using Moments = Eigen::Matrix<T, Eigen::Dynamic, 1>;
  Moments m_, v_;
  long long t_ = 0;
};

}  // namespace failbank::update

#pragma once
// The bundled reference policy: a small flow-matching MLP that makes the whole loop run on a CPU.
//
//   input  z₀ = [observation (O) | sincos time embedding of τ (E) | noisy chunk x_τ (H·D)]
//   hidden z_{l+1} = silu(z_l·W_l + b_l + s·(z_l·A_l)·B_l)          l = 0 … depth−1
//   output v = z_depth·W_depth + b_depth + s·(z_depth·A_depth)·B_depth   (velocity chunk, H·D)
//
// The time embedding is openpi's posemb_sincos (min period 4e-3, max period 4.0;
// aegis-arena-openpi.md §C.1); SiLU is openpi's "swish" of the π0 time MLP. LoRA sits on every
// linear layer (update/lora.hpp). Weights are stored flat (one buffer for the base, one for the
// adapter) so the optimiser sees one span; forward activations live in a workspace that is
// resized only when the batch size changes, so a training step allocates nothing after warm-up.
// The backward pass is hand-written; tests/policy checks it against finite differences.
//
// `Scalar` is the internal precision (float for speed, double for gradient checks); observations,
// chunks and noise are double at the interface.
#include <Eigen/Core>

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstddef>
#include <cstdio>
#include <filesystem>
#include <limits>
#include <map>
#include <numbers>
#include <optional>
#include <span>
#include <string>
#include <type_traits>
#include <vector>

#include "failbank/core/compilation.hpp"
#include "failbank/core/concepts.hpp"
#include "failbank/core/error.hpp"
#include "failbank/core/rng.hpp"
#include "failbank/core/types.hpp"
#include "failbank/update/flow_matching.hpp"
#include "failbank/update/lora.hpp"
#include "failbank/update/safetensors.hpp"

namespace failbank::policy {

struct MlpFlowConfig {
  Eigen::Index observation_dim = 16;     ///< O: low-dimensional observation (state features)
  Eigen::Index width = 256;              ///< hidden width
  /// Hidden layers (depth + 1 linear layers). 2 by default: with width 256 a folded float chunk
  /// (10 Euler steps) then samples well inside 100 µs on one core (benchmarks/policy); depth 3
  /// costs ~1.6× more per chunk.
  int depth = 2;
  Eigen::Index horizon = 10;             ///< H: π0.5's action horizon (paper App. E.1)
  Eigen::Index model_dim = 8;            ///< D ≥ 7: actions padded to D on the model side
  Eigen::Index time_embedding_dim = 32;  ///< E (even)
  double min_period = 4e-3;              ///< openpi posemb_sincos periods
  double max_period = 4.0;
  int num_sampling_steps = 10;           ///< Euler steps (openpi default)

  Eigen::Index input_dim() const { return observation_dim + time_embedding_dim + horizon * model_dim; }
  Eigen::Index output_dim() const { return horizon * model_dim; }
  int num_layers() const { return depth + 1; }
  /// Σ_l in_l·out_l + out_l over the linear layers, or nullopt if it overflows (call after the
  /// extent checks of validate(), which keep every factor below 2^50).
  std::optional<std::size_t> parameter_count() const {
    std::size_t total = 0;
    for (int l = 0; l <= depth; ++l) {
      const auto in = static_cast<std::size_t>(l == 0 ? input_dim() : width);
      const auto out = static_cast<std::size_t>(l == depth ? output_dim() : width);
      std::size_t n = 0;
      if (__builtin_mul_overflow(in, out, &n) || __builtin_add_overflow(n, out, &n) || __builtin_add_overflow(total, n, &total))
        return std::nullopt;
    }
    if (total > static_cast<std::size_t>(std::numeric_limits<Eigen::Index>::max())) return std::nullopt;
    return total;
  }

  /// Bounds on the extents, the depth and the Euler steps: far above any policy a CPU trains,
  /// low enough that input_dim() cannot overflow. validate() also checks that the parameter
  /// count is representable, so layout() never computes a wrapped buffer size.
  static constexpr Eigen::Index kMaxExtent = Eigen::Index{1} << 24;
  static constexpr int kMaxDepth = 1 << 12;
  static constexpr int kMaxSamplingSteps = 1 << 20;

  void validate() const {
    auto bad = [](const char* f, const char* what) { throw invalid_argument(ErrorSite{"", "", f}, what); };
    if (observation_dim < 0 || observation_dim > kMaxExtent) bad("observation_dim", "must be in [0, 2^24]");
    if (width < 1 || width > kMaxExtent) bad("width", "must be in [1, 2^24]");
    if (depth < 1 || depth > kMaxDepth) bad("depth", "must be in [1, 4096]");
    if (horizon < 1 || horizon > kMaxExtent) bad("horizon", "must be in [1, 2^24]");
    if (model_dim < kActionDim || model_dim > kMaxExtent) bad("model_dim", "must be in [7 (the action dim), 2^24]");
    if (time_embedding_dim < 2 || time_embedding_dim % 2 != 0 || time_embedding_dim > kMaxExtent)
      bad("time_embedding_dim", "must be even and in [2, 2^24]");
    if (!(min_period > 0.0) || !(max_period > min_period) || !std::isfinite(max_period))
      bad("min_period", "need 0 < min_period < max_period < inf");
    if (num_sampling_steps < 1 || num_sampling_steps > kMaxSamplingSteps) bad("num_sampling_steps", "must be in [1, 2^20]");
    if (!parameter_count()) bad("width", "the parameter count overflows");
  }
};

/// Which parameters `parameters()` / `gradient()` expose (and backward fills).
enum class Trainable { adapter, base };

template <class Scalar = double>
class BasicMlpFlowPolicy {
  static_assert(std::is_floating_point_v<Scalar>);

 public:
  using Observation = Eigen::VectorXd;
  using scalar_type = Scalar;
  using Matrix = Eigen::Matrix<Scalar, Eigen::Dynamic, Eigen::Dynamic>;
  using RowVector = Eigen::Matrix<Scalar, 1, Eigen::Dynamic>;
  using MatrixMap = Eigen::Map<Matrix>;
  using ConstMatrixMap = Eigen::Map<const Matrix>;
  using VectorMap = Eigen::Map<Eigen::Matrix<Scalar, Eigen::Dynamic, 1>>;
  using ConstVectorMap = Eigen::Map<const Eigen::Matrix<Scalar, Eigen::Dynamic, 1>>;

  /// A base with LeCun-normal weights (N(0, 1/fan_in)) and zero biases, no adapter.
  BasicMlpFlowPolicy(const MlpFlowConfig& cfg, Rng& init_rng);

  // ---- shape -------------------------------------------------------------------------------
  const MlpFlowConfig& config() const { return cfg_; }
  Eigen::Index horizon() const { return cfg_.horizon; }
  Eigen::Index model_dim() const { return cfg_.model_dim; }
  Eigen::Index observation_dim() const { return cfg_.observation_dim; }
  int num_layers() const { return cfg_.num_layers(); }
  Eigen::Index layer_in(int l) const { return l == 0 ? cfg_.input_dim() : cfg_.width; }
  Eigen::Index layer_out(int l) const { return l == cfg_.depth ? cfg_.output_dim() : cfg_.width; }

  // ---- parameters --------------------------------------------------------------------------
  MatrixMap weight(int l) { return MatrixMap(base_.data() + w_off_[idx(l)], layer_in(l), layer_out(l)); }
  ConstMatrixMap weight(int l) const { return ConstMatrixMap(base_.data() + w_off_[idx(l)], layer_in(l), layer_out(l)); }
  VectorMap bias(int l) { return VectorMap(base_.data() + b_off_[idx(l)], layer_out(l)); }
  ConstVectorMap bias(int l) const { return ConstVectorMap(base_.data() + b_off_[idx(l)], layer_out(l)); }

  bool has_adapter() const { return has_adapter_; }
  const update::LoraConfig& lora() const { return lora_; }
  /// The adapter rank of layer l: lora().rank if the layer is adapted, 0 otherwise.
  Eigen::Index lora_rank(int l) const { return has_adapter_ && lora_on_[idx(l)] ? lora_.rank : 0; }
  MatrixMap lora_a(int l) { return MatrixMap(adapter_.data() + a_off_[idx(l)], layer_in(l), lora_rank(l)); }
  ConstMatrixMap lora_a(int l) const { return ConstMatrixMap(adapter_.data() + a_off_[idx(l)], layer_in(l), lora_rank(l)); }
  MatrixMap lora_b(int l) { return MatrixMap(adapter_.data() + bb_off_[idx(l)], lora_rank(l), layer_out(l)); }
  ConstMatrixMap lora_b(int l) const { return ConstMatrixMap(adapter_.data() + bb_off_[idx(l)], lora_rank(l), layer_out(l)); }

  /// Attach a fresh adapter (every linear layer), drawn from `rng` per `cfg.init`; the trainable
  /// set becomes the adapter. Replaces any previous adapter.
  void reset_adapter(const update::LoraConfig& cfg, Rng& rng);

  /// Drop the adapter (the policy is the base again).
  void remove_adapter() {
    has_adapter_ = false;
    adapter_.clear();
    adapter_grad_.clear();
    trainable_ = Trainable::base;
  }

  /// Merge the adapter into the base weights (W ← W + s·A·B, §6.7) and drop it.
  void fold_adapter();

  void set_trainable(Trainable t);
  Trainable trainable() const { return trainable_; }

  /// The trainable parameters as one flat span (adapter or base), and their gradient.
  std::span<Scalar> parameters() { return trainable_ == Trainable::adapter ? std::span<Scalar>(adapter_) : std::span<Scalar>(base_); }
  std::span<const Scalar> parameters() const {
    return trainable_ == Trainable::adapter ? std::span<const Scalar>(adapter_) : std::span<const Scalar>(base_);
  }
  std::span<Scalar> gradient() { return trainable_ == Trainable::adapter ? std::span<Scalar>(adapter_grad_) : std::span<Scalar>(base_grad_); }
  void zero_gradient() {
    auto g = gradient();
    std::fill(g.begin(), g.end(), Scalar(0));
  }
  std::size_t num_base_parameters() const { return base_.size(); }
  std::size_t num_adapter_parameters() const { return adapter_.size(); }

  // ---- time embedding ----------------------------------------------------------------------
  /// openpi posemb_sincos: [sin(2πτ/p_j), cos(2πτ/p_j)], p_j = min·(max/min)^(j/(E/2−1)).
  template <class Out>
  void time_embedding(double tau, Out&& out) const {
    const Eigen::Index half = cfg_.time_embedding_dim / 2;
    for (Eigen::Index j = 0; j < half; ++j) {
      const double angle = 2.0 * std::numbers::pi * tau * inv_period_[static_cast<std::size_t>(j)];
      out(j) = static_cast<Scalar>(std::sin(angle));
      out(j + half) = static_cast<Scalar>(std::cos(angle));
    }
  }

  // ---- batched forward / backward (training and the guard's losses) ------------------------
  /// v = f(obs_b, x_τ,b, τ_b) for a batch: `x` and `v` are B × (H·D) (update::FlowMatrix).
  /// Keeps the activations for `backward`.
  void velocity(std::span<const Observation* const> obs, const update::FlowMatrix& x, const Eigen::VectorXd& tau,
                update::FlowMatrix& v);

  /// Accumulate ∂L/∂θ for the trainable set, given dv = ∂L/∂v (B × (H·D)) of the last `velocity`.
  void backward(const update::FlowMatrix& dv);

  // ---- sampling ----------------------------------------------------------------------------
  /// A chunk (H × D) by 10-step Euler integration from `noise` (H × D) at τ = 1 to τ = 0.
  /// The caller owns the noise, so the same noise gives the same chunk.
  PaddedChunk sample(const Observation& obs, const PaddedChunk& noise) const {
    PaddedChunk out(cfg_.horizon, cfg_.model_dim);
    sample_into(obs, noise, out);
    return out;
  }

  /// As `sample`, writing into `out` (no allocation once warm).
  void sample_into(const Observation& obs, const PaddedChunk& noise, PaddedChunk& out) const;

  // ---- save / load (safetensors) -----------------------------------------------------------
  /// Base weights: "layers.<l>.weight" [in, out], "layers.<l>.bias" [out]; config in metadata.
  void save(const std::filesystem::path& path) const;

  /// Load base weights saved by `save`; the file's config must equal this policy's.
  void load(const std::filesystem::path& path) { load_from(update::read_safetensors(path)); }
  /// The same from a file already read.
  void load_from(const update::SafetensorsFile& f);

  /// A policy constructed from a file written by `save` (its config read from the metadata).
  /// Metadata is parsed strictly (the whole string, in range) and the file's tensors are checked
  /// against the config before anything is allocated, so a hostile config (width 1e8) is a
  /// format_error naming the field, never bad_alloc.
  static BasicMlpFlowPolicy from_file(const std::filesystem::path& path) {
    return from_safetensors(update::read_safetensors(path));
  }
  /// The same from a file already read (update::parse_safetensors of bytes held in memory).
  static BasicMlpFlowPolicy from_safetensors(const update::SafetensorsFile& f);

  /// Adapter: "layers.<l>.lora_a" [in, r], "layers.<l>.lora_b" [r, out]; rank/alpha in metadata.
  void save_adapter(const std::filesystem::path& path) const;

  /// Load an adapter saved by `save_adapter`; the file's config must equal this policy's. The
  /// metadata is parsed strictly and the tensors are checked against it before the adapter is
  /// allocated (a rank of 1e9 is a format_error, never bad_alloc).
  void load_adapter(const std::filesystem::path& path) { load_adapter_from(update::read_safetensors(path)); }
  /// The same from a file already read.
  void load_adapter_from(const update::SafetensorsFile& f);

 private:
  static std::size_t idx(int l) { return static_cast<std::size_t>(l); }
  static constexpr update::Dtype dtype() { return std::is_same_v<Scalar, float> ? update::Dtype::f32 : update::Dtype::f64; }

  void layout();

  /// dst (=|+=) lhs·rhs in column panels narrow enough that Eigen's GEMM packs the right-hand
  /// block on the stack (≤ 64 KiB, below EIGEN_STACK_ALLOCATION_LIMIT) instead of the heap, so a
  /// step allocates nothing whatever the SIMD width (without this a 256×256 double product takes
  /// a heap buffer on SSE2 builds).
  template <class Dst, class L, class R>
  static void product_panels(Dst& dst, const L& lhs, const R& rhs, bool accumulate) {
    const Eigen::Index k = std::max<Eigen::Index>(1, rhs.rows());
    const auto bytes = static_cast<Eigen::Index>(sizeof(Scalar));
    const Eigen::Index panel = std::max<Eigen::Index>(8, (65536 / (bytes * k)) / 8 * 8);
    for (Eigen::Index j = 0; j < rhs.cols(); j += panel) {
      const Eigen::Index n = std::min(panel, rhs.cols() - j);
      if (accumulate) dst.middleCols(j, n).noalias() += lhs * rhs.middleCols(j, n);
      else dst.middleCols(j, n).noalias() = lhs * rhs.middleCols(j, n);
    }
  }

  template <class D>
  static void silu_inplace(Eigen::MatrixBase<D>& m) {
    m.derived().array() = m.derived().array() / (Scalar(1) + (-m.derived().array()).exp());
  }

  /// Size the training workspace for `batch` rows (no-op when unchanged).
  void prepare(Eigen::Index batch);

  void forward_layers();

  static std::string format_double(double v) {
    char buf[64];
    std::snprintf(buf, sizeof buf, "%.17g", v);
    return buf;
  }
  std::map<std::string, std::string> config_metadata() const;
  // Strict metadata parsing: the whole string must be the number (std::stoll took "24x" as 24
  // and its std::invalid_argument/out_of_range escaped the loaders); errors name file and key.
  static bool parse_int(const std::string& s, long long& v) {
    const char* b = s.data();
    const char* e = b + s.size();
    const auto r = std::from_chars(b, e, v);
    return !s.empty() && r.ec == std::errc{} && r.ptr == e;
  }
  static long long meta_int(const update::SafetensorsFile& f, const char* k, long long lo, long long hi);
  static double meta_double(const update::SafetensorsFile& f, const char* k);
  void check_config(const update::SafetensorsFile& f) const;
  template <class M>
  static update::Tensor to_tensor(const std::string& name, const M& m) {
    update::Tensor t{name, dtype(), {m.rows(), m.cols()}, {}};
    t.values.reserve(static_cast<std::size_t>(m.size()));
    for (Eigen::Index i = 0; i < m.rows(); ++i)
      for (Eigen::Index j = 0; j < m.cols(); ++j) t.values.push_back(static_cast<double>(m(i, j)));
    return t;
  }
  template <class V>
  static update::Tensor to_tensor_vec(const std::string& name, const V& v) {
    update::Tensor t{name, dtype(), {v.size()}, {}};
    for (Eigen::Index i = 0; i < v.size(); ++i) t.values.push_back(static_cast<double>(v(i)));
    return t;
  }
  template <class M>
  static void from_tensor(const update::Tensor& t, M&& m) {
    for (Eigen::Index i = 0; i < m.rows(); ++i)
      for (Eigen::Index j = 0; j < m.cols(); ++j)
        m(i, j) = static_cast<Scalar>(t.values[static_cast<std::size_t>(i * m.cols() + j)]);
  }

  struct Workspace {
    Eigen::Index batch = -1, rank = -1, adapter_size = -1;
    std::vector<Matrix> z, p, sig, za, dp, dza;
  };
  struct SampleWorkspace {
    Eigen::Index rank = -1;
    std::vector<RowVector> h;
    RowVector ob, c0, ca0, tx, x, za;
    void resize(const MlpFlowConfig& c, Eigen::Index r) {
      if (rank == r && static_cast<int>(h.size()) == c.num_layers()) return;
      rank = r;
      h.assign(static_cast<std::size_t>(c.num_layers()), RowVector());
      for (int l = 0; l < c.depth; ++l) h[static_cast<std::size_t>(l)].resize(c.width);
      h[static_cast<std::size_t>(c.depth)].resize(c.output_dim());
      ob.resize(c.observation_dim);
      c0.resize(c.width);
      ca0.resize(r);
      za.resize(r);
      tx.resize(c.time_embedding_dim + c.output_dim());
      x.resize(c.output_dim());
    }
  };

  MlpFlowConfig cfg_;
  std::vector<std::size_t> w_off_, b_off_, a_off_, bb_off_;
  std::vector<Scalar> base_, base_grad_, adapter_, adapter_grad_;
  std::vector<double> inv_period_;
  std::vector<char> lora_on_;  // per layer: adapted or not
  update::LoraConfig lora_{};
  bool has_adapter_ = false;
  Trainable trainable_ = Trainable::base;
  Workspace ws_;
  mutable SampleWorkspace sws_;  // sample() is logically const; not thread-safe (copy per thread)
};

template <class Scalar>
BasicMlpFlowPolicy<Scalar>::BasicMlpFlowPolicy(const MlpFlowConfig& cfg, Rng& init_rng) : cfg_(cfg) {
  cfg_.validate();
  layout();
  for (int l = 0; l < cfg_.num_layers(); ++l) {
    MatrixMap w = weight(l);
    const double sd = 1.0 / std::sqrt(static_cast<double>(w.rows()));
    for (Eigen::Index j = 0; j < w.cols(); ++j)
      for (Eigen::Index i = 0; i < w.rows(); ++i) w(i, j) = static_cast<Scalar>(sd * init_rng.normal());
  }
}

template <class Scalar>
void BasicMlpFlowPolicy<Scalar>::reset_adapter(const update::LoraConfig& cfg, Rng& rng) {
  cfg.validate();
  lora_on_.assign(static_cast<std::size_t>(num_layers()), cfg.layers.empty() ? 1 : 0);
  for (int l : cfg.layers) {
    if (l >= num_layers())
      throw invalid_argument(ErrorSite{"", "", "lora.layers"}, "layer " + std::to_string(l) + " does not exist");
    lora_on_[idx(l)] = 1;
  }
  lora_ = cfg;
  has_adapter_ = true;
  std::size_t off = 0;
  a_off_.assign(static_cast<std::size_t>(num_layers()), 0);
  bb_off_.assign(static_cast<std::size_t>(num_layers()), 0);
  for (int l = 0; l < num_layers(); ++l) {
    a_off_[idx(l)] = off;
    off += static_cast<std::size_t>(layer_in(l) * lora_rank(l));
    bb_off_[idx(l)] = off;
    off += static_cast<std::size_t>(lora_rank(l) * layer_out(l));
  }
  adapter_.assign(off, Scalar(0));
  adapter_grad_.assign(off, Scalar(0));
  for (int l = 0; l < num_layers(); ++l) {
    MatrixMap a = lora_a(l), b = lora_b(l);
    update::init_lora(a, b, lora_, rng);
  }
  trainable_ = Trainable::adapter;
}

template <class Scalar>
void BasicMlpFlowPolicy<Scalar>::fold_adapter() {
  if (!has_adapter_) return;
  for (int l = 0; l < num_layers(); ++l) {
    if (lora_rank(l) == 0) continue;
    MatrixMap w = weight(l);
    update::fold_lora(w, lora_a(l), lora_b(l), lora_.scale(), "layer " + std::to_string(l));
  }
  remove_adapter();
}

template <class Scalar>
void BasicMlpFlowPolicy<Scalar>::set_trainable(Trainable t) {
  if (t == Trainable::adapter && !has_adapter_)
    throw invalid_argument("MlpFlowPolicy::set_trainable: no adapter attached (call reset_adapter)");
  trainable_ = t;
}

template <class Scalar>
void BasicMlpFlowPolicy<Scalar>::velocity(std::span<const Observation* const> obs, const update::FlowMatrix& x,
                                          const Eigen::VectorXd& tau, update::FlowMatrix& v) {
  const Eigen::Index batch = static_cast<Eigen::Index>(obs.size());
  if (x.rows() != batch || tau.size() != batch || x.cols() != cfg_.output_dim())
    throw dimension_error("MlpFlowPolicy::velocity: need B observations, B x (H*D) chunks and B times");
  prepare(batch);
  Matrix& z0 = ws_.z[0];
  const Eigen::Index o = cfg_.observation_dim, e = cfg_.time_embedding_dim;
  for (Eigen::Index b = 0; b < batch; ++b) {
    const Observation& ob = *obs[static_cast<std::size_t>(b)];
    if (ob.size() != o) throw dimension_error(ErrorSite{"", "batch row " + std::to_string(b), "observation"}, "wrong dimension");
    z0.row(b).head(o) = ob.transpose().template cast<Scalar>();
    time_embedding(tau[b], z0.row(b).segment(o, e));
    z0.row(b).tail(cfg_.output_dim()) = x.row(b).template cast<Scalar>();
  }
  forward_layers();
  v = ws_.p[idx(cfg_.depth)].template cast<double>();
}

template <class Scalar>
void BasicMlpFlowPolicy<Scalar>::backward(const update::FlowMatrix& dv) {
  const Eigen::Index batch = ws_.batch;
  if (dv.rows() != batch || dv.cols() != cfg_.output_dim())
    throw dimension_error("MlpFlowPolicy::backward: dv must match the last velocity() batch");
  const bool lora_grad = has_adapter_ && trainable_ == Trainable::adapter;
  const bool base_grad = trainable_ == Trainable::base;
  const Scalar s = static_cast<Scalar>(has_adapter_ ? lora_.scale() : 0.0);
  ws_.dp[idx(cfg_.depth)] = dv.template cast<Scalar>();
  for (int l = cfg_.depth; l >= 0; --l) {
    const Matrix& z = ws_.z[idx(l)];
    const Matrix& dp = ws_.dp[idx(l)];
    const Eigen::Index rl = lora_rank(l);
    Matrix& dza = ws_.dza[idx(l)];
    if (lora_grad && rl > 0) {
      MatrixMap ga(adapter_grad_.data() + a_off_[idx(l)], layer_in(l), rl);
      MatrixMap gb(adapter_grad_.data() + bb_off_[idx(l)], rl, layer_out(l));
      gb.noalias() += s * (ws_.za[idx(l)].transpose() * dp);
      dza.noalias() = s * (dp * lora_b(l).transpose());
      ga.noalias() += z.transpose() * dza;
    } else if (rl > 0 && l > 0) {
      dza.noalias() = s * (dp * lora_b(l).transpose());
    }
    if (base_grad) {
      MatrixMap gw(base_grad_.data() + w_off_[idx(l)], layer_in(l), layer_out(l));
      VectorMap gbias(base_grad_.data() + b_off_[idx(l)], layer_out(l));
      gw.noalias() += z.transpose() * dp;
      gbias += dp.colwise().sum().transpose();
    }
    if (l == 0) break;
    Matrix& dz = ws_.dp[idx(l - 1)];  // ∂L/∂z_l, turned into ∂L/∂p_{l-1} below
    product_panels(dz, dp, weight(l).transpose(), false);
    if (rl > 0) dz.noalias() += dza * lora_a(l).transpose();
    // silu'(p) = σ(p)·(1 + p·(1 − σ(p)))
    const Matrix& p = ws_.p[idx(l - 1)];
    const Matrix& sg = ws_.sig[idx(l - 1)];
    dz.array() *= sg.array() * (Scalar(1) + p.array() * (Scalar(1) - sg.array()));
  }
}

template <class Scalar>
void BasicMlpFlowPolicy<Scalar>::sample_into(const Observation& obs, const PaddedChunk& noise, PaddedChunk& out) const {
  if (obs.size() != cfg_.observation_dim) throw dimension_error(ErrorSite{"", "", "observation"}, "wrong dimension");
  if (noise.rows() != cfg_.horizon || noise.cols() != cfg_.model_dim)
    throw dimension_error(ErrorSite{"", "", "noise"}, "must be H x D");
  SampleWorkspace& w = sws_;
  const Eigen::Index o = cfg_.observation_dim, e = cfg_.time_embedding_dim, hd = cfg_.output_dim();
  const Eigen::Index r = has_adapter_ ? lora_.rank : 0;
  w.resize(cfg_, r);
  // The observation's share of layer 0 is the same for all Euler steps: compute it once.
  w.ob = obs.transpose().template cast<Scalar>();
  w.c0.noalias() = w.ob * weight(0).topRows(o);
  w.c0 += bias(0).transpose();
  const Eigen::Index r0 = lora_rank(0);
  if (r0 > 0) w.ca0.head(r0).noalias() = w.ob * lora_a(0).topRows(o);
  for (Eigen::Index i = 0; i < hd; ++i) w.x(i) = static_cast<Scalar>(noise(i / cfg_.model_dim, i % cfg_.model_dim));
  const Scalar s = static_cast<Scalar>(r > 0 ? lora_.scale() : 0.0);
  const int steps = cfg_.num_sampling_steps;
  const Scalar dt = static_cast<Scalar>(-1.0 / static_cast<double>(steps));
  for (int step = 0; step < steps; ++step) {
    const double tau = 1.0 + static_cast<double>(step) * (-1.0 / static_cast<double>(steps));
    time_embedding(tau, w.tx.head(e));
    w.tx.tail(hd) = w.x;
    // layer 0
    w.h[0] = w.c0;
    w.h[0].noalias() += w.tx * weight(0).bottomRows(e + hd);
    if (r0 > 0) {
      w.za.head(r0) = w.ca0.head(r0);
      w.za.head(r0).noalias() += w.tx * lora_a(0).bottomRows(e + hd);
      w.h[0].noalias() += s * (w.za.head(r0) * lora_b(0));
    }
    silu_inplace(w.h[0]);
    for (int l = 1; l <= cfg_.depth; ++l) {
      RowVector& in = w.h[idx(l - 1)];
      RowVector& outv = w.h[idx(l)];
      outv = bias(l).transpose();
      outv.noalias() += in * weight(l);
      const Eigen::Index rl = lora_rank(l);
      if (rl > 0) {
        w.za.head(rl).noalias() = in * lora_a(l);
        outv.noalias() += s * (w.za.head(rl) * lora_b(l));
      }
      if (l < cfg_.depth) silu_inplace(outv);
    }
    w.x += dt * w.h[idx(cfg_.depth)];
  }
  out.resize(cfg_.horizon, cfg_.model_dim);
  for (Eigen::Index i = 0; i < hd; ++i) out(i / cfg_.model_dim, i % cfg_.model_dim) = static_cast<double>(w.x(i));
}

template <class Scalar>
void BasicMlpFlowPolicy<Scalar>::save(const std::filesystem::path& path) const {
  std::vector<update::Tensor> ts;
  for (int l = 0; l < num_layers(); ++l) {
    ts.push_back(to_tensor("layers." + std::to_string(l) + ".weight", weight(l)));
    ts.push_back(to_tensor_vec("layers." + std::to_string(l) + ".bias", bias(l)));
  }
  update::write_safetensors(path, ts, config_metadata());
}

template <class Scalar>
void BasicMlpFlowPolicy<Scalar>::load_from(const update::SafetensorsFile& f) {
  check_config(f);
  for (int l = 0; l < num_layers(); ++l) {
    from_tensor(f.expect("layers." + std::to_string(l) + ".weight", {layer_in(l), layer_out(l)}, dtype()), weight(l));
    const auto& bt = f.expect("layers." + std::to_string(l) + ".bias", {layer_out(l)}, dtype());
    VectorMap bv = bias(l);
    for (Eigen::Index i = 0; i < bv.size(); ++i) bv(i) = static_cast<Scalar>(bt.values[static_cast<std::size_t>(i)]);
  }
}

template <class Scalar>
auto BasicMlpFlowPolicy<Scalar>::from_safetensors(const update::SafetensorsFile& f) -> BasicMlpFlowPolicy {
  MlpFlowConfig c;
  auto geti = [&](const char* k, long long lo, long long hi) { return meta_int(f, k, lo, hi); };
  constexpr long long kMax = MlpFlowConfig::kMaxExtent;
  c.observation_dim = static_cast<Eigen::Index>(geti("observation_dim", 0, kMax));
  c.width = static_cast<Eigen::Index>(geti("width", 1, kMax));
  c.depth = static_cast<int>(geti("depth", 1, MlpFlowConfig::kMaxDepth));
  c.horizon = static_cast<Eigen::Index>(geti("horizon", 1, kMax));
  c.model_dim = static_cast<Eigen::Index>(geti("model_dim", kActionDim, kMax));
  c.time_embedding_dim = static_cast<Eigen::Index>(geti("time_embedding_dim", 2, kMax));
  c.min_period = meta_double(f, "min_period");
  c.max_period = meta_double(f, "max_period");
  c.num_sampling_steps = static_cast<int>(geti("num_sampling_steps", 1, MlpFlowConfig::kMaxSamplingSteps));
  try {
    c.validate();
  } catch (const invalid_argument& e) {
    throw format_error(ErrorSite{f.path, "__metadata__", e.site().field}, std::string("invalid policy config: ") + e.what());
  }
  // The tensors the config implies must be in the file (whose size bounds them) before the
  // policy allocates its buffers.
  for (int l = 0; l <= c.depth; ++l) {
    const Eigen::Index in = l == 0 ? c.input_dim() : c.width, out = l == c.depth ? c.output_dim() : c.width;
    f.expect("layers." + std::to_string(l) + ".weight", {in, out}, dtype());
    f.expect("layers." + std::to_string(l) + ".bias", {out}, dtype());
  }
  Rng dummy(0);
  BasicMlpFlowPolicy p(c, dummy);
  p.load_from(f);
  return p;
}

template <class Scalar>
void BasicMlpFlowPolicy<Scalar>::save_adapter(const std::filesystem::path& path) const {
  if (!has_adapter_) throw invalid_argument(ErrorSite{path.string(), "", ""}, "save_adapter: no adapter attached");
  std::vector<update::Tensor> ts;
  std::string layers;
  for (int l = 0; l < num_layers(); ++l) {
    if (lora_rank(l) == 0) continue;
    ts.push_back(to_tensor("layers." + std::to_string(l) + ".lora_a", lora_a(l)));
    ts.push_back(to_tensor("layers." + std::to_string(l) + ".lora_b", lora_b(l)));
    layers += (layers.empty() ? "" : ",") + std::to_string(l);
  }
  auto meta = config_metadata();
  meta["lora_layers"] = layers;
  meta["lora_rank"] = std::to_string(lora_.rank);
  meta["lora_alpha"] = format_double(lora_.alpha);
  update::write_safetensors(path, ts, meta);
}

template <class Scalar>
void BasicMlpFlowPolicy<Scalar>::load_adapter_from(const update::SafetensorsFile& f) {
  check_config(f);
  update::LoraConfig c;
  c.rank = static_cast<int>(meta_int(f, "lora_rank", 1, MlpFlowConfig::kMaxExtent));
  c.alpha = meta_double(f, "lora_alpha");
  const std::string& list = f.meta("lora_layers");
  std::size_t pos = 0;
  while (pos < list.size()) {
    const std::size_t comma = std::min(list.find(',', pos), list.size());
    long long v = 0;
    if (!parse_int(list.substr(pos, comma - pos), v) || v < 0 || v >= num_layers())
      throw format_error(ErrorSite{f.path, "__metadata__", "lora_layers"},
                         "not a comma-separated list of layer indices in [0, " + std::to_string(num_layers()) + ")");
    c.layers.push_back(static_cast<int>(v));
    pos = comma + 1;
  }
  try {
    c.validate();
  } catch (const invalid_argument& e) {
    throw format_error(ErrorSite{f.path, "__metadata__", e.site().field}, e.what());
  }
  const auto adapted = [&](int l) { return c.layers.empty() || std::find(c.layers.begin(), c.layers.end(), l) != c.layers.end(); };
  for (int l = 0; l < num_layers(); ++l) {
    if (!adapted(l)) continue;
    f.expect("layers." + std::to_string(l) + ".lora_a", {layer_in(l), c.rank}, dtype());
    f.expect("layers." + std::to_string(l) + ".lora_b", {c.rank, layer_out(l)}, dtype());
  }
  Rng dummy(0);
  reset_adapter(c, dummy);
  for (int l = 0; l < num_layers(); ++l) {
    if (lora_rank(l) == 0) continue;
    from_tensor(f.expect("layers." + std::to_string(l) + ".lora_a", {layer_in(l), c.rank}, dtype()), lora_a(l));
    from_tensor(f.expect("layers." + std::to_string(l) + ".lora_b", {c.rank, layer_out(l)}, dtype()), lora_b(l));
  }
}

template <class Scalar>
void BasicMlpFlowPolicy<Scalar>::layout() {
  std::size_t off = 0;
  const auto n = static_cast<std::size_t>(num_layers());
  w_off_.assign(n, 0);
  b_off_.assign(n, 0);
  for (int l = 0; l < num_layers(); ++l) {
    w_off_[idx(l)] = off;
    off += static_cast<std::size_t>(layer_in(l) * layer_out(l));
    b_off_[idx(l)] = off;
    off += static_cast<std::size_t>(layer_out(l));
  }
  base_.assign(off, Scalar(0));
  base_grad_.assign(off, Scalar(0));
  const Eigen::Index half = cfg_.time_embedding_dim / 2;
  inv_period_.resize(static_cast<std::size_t>(half));
  for (Eigen::Index j = 0; j < half; ++j) {
    const double frac = half > 1 ? static_cast<double>(j) / static_cast<double>(half - 1) : 0.0;
    inv_period_[static_cast<std::size_t>(j)] = 1.0 / (cfg_.min_period * std::pow(cfg_.max_period / cfg_.min_period, frac));
  }
}

template <class Scalar>
void BasicMlpFlowPolicy<Scalar>::prepare(Eigen::Index batch) {
  const int L = num_layers();
  const Eigen::Index r = has_adapter_ ? lora_.rank : 0;
  const auto nadapt = static_cast<Eigen::Index>(adapter_.size());
  if (ws_.batch == batch && ws_.rank == r && ws_.adapter_size == nadapt && static_cast<int>(ws_.z.size()) == L) return;
  ws_.batch = batch;
  ws_.rank = r;
  ws_.adapter_size = nadapt;
  ws_.z.assign(idx(L), Matrix());
  ws_.p.assign(idx(L), Matrix());
  ws_.sig.assign(idx(L), Matrix());
  ws_.za.assign(idx(L), Matrix());
  for (int l = 0; l < L; ++l) {
    ws_.z[idx(l)].resize(batch, layer_in(l));
    ws_.p[idx(l)].resize(batch, layer_out(l));
    if (l < cfg_.depth) ws_.sig[idx(l)].resize(batch, layer_out(l));
    ws_.za[idx(l)].resize(batch, lora_rank(l));
  }
  ws_.dp.assign(idx(L), Matrix());
  for (int l = 0; l < L; ++l) ws_.dp[idx(l)].resize(batch, layer_out(l));
  ws_.dza.assign(idx(L), Matrix());
  for (int l = 0; l < L; ++l) ws_.dza[idx(l)].resize(batch, lora_rank(l));
}

template <class Scalar>
void BasicMlpFlowPolicy<Scalar>::forward_layers() {
  const Scalar s = static_cast<Scalar>(has_adapter_ ? lora_.scale() : 0.0);
  for (int l = 0; l <= cfg_.depth; ++l) {
    const Matrix& z = ws_.z[idx(l)];
    Matrix& p = ws_.p[idx(l)];
    product_panels(p, z, weight(l), false);
    p.rowwise() += bias(l).transpose();
    if (lora_rank(l) > 0) {
      ws_.za[idx(l)].noalias() = z * lora_a(l);
      p.noalias() += s * (ws_.za[idx(l)] * lora_b(l));
    }
    if (l < cfg_.depth) {
      Matrix& sg = ws_.sig[idx(l)];
      sg.array() = Scalar(1) / (Scalar(1) + (-p.array()).exp());
      ws_.z[idx(l + 1)].array() = p.array() * sg.array();
    }
  }
}

template <class Scalar>
auto BasicMlpFlowPolicy<Scalar>::config_metadata() const -> std::map<std::string, std::string> {
  return {{"format", "failbank.MlpFlowPolicy/v1"},
          {"observation_dim", std::to_string(cfg_.observation_dim)},
          {"width", std::to_string(cfg_.width)},
          {"depth", std::to_string(cfg_.depth)},
          {"horizon", std::to_string(cfg_.horizon)},
          {"model_dim", std::to_string(cfg_.model_dim)},
          {"time_embedding_dim", std::to_string(cfg_.time_embedding_dim)},
          {"min_period", format_double(cfg_.min_period)},
          {"max_period", format_double(cfg_.max_period)},
          {"num_sampling_steps", std::to_string(cfg_.num_sampling_steps)},
          {"activation", "silu"}};
}

template <class Scalar>
auto BasicMlpFlowPolicy<Scalar>::meta_int(const update::SafetensorsFile& f, const char* k, long long lo, long long hi) -> long long {
  long long v = 0;
  if (!parse_int(f.meta(k), v))
    throw format_error(ErrorSite{f.path, "__metadata__", k}, "'" + f.meta(k) + "' is not an integer");
  if (v < lo || v > hi)
    throw format_error(ErrorSite{f.path, "__metadata__", k},
                       std::to_string(v) + " lies outside [" + std::to_string(lo) + ", " + std::to_string(hi) + "]");
  return v;
}

template <class Scalar>
auto BasicMlpFlowPolicy<Scalar>::meta_double(const update::SafetensorsFile& f, const char* k) -> double {
  const std::string& s = f.meta(k);
  double v = 0.0;
  const auto r = std::from_chars(s.data(), s.data() + s.size(), v);
  if (s.empty() || r.ec != std::errc{} || r.ptr != s.data() + s.size() || !std::isfinite(v))
    throw format_error(ErrorSite{f.path, "__metadata__", k}, "'" + s + "' is not a finite number");
  return v;
}

template <class Scalar>
void BasicMlpFlowPolicy<Scalar>::check_config(const update::SafetensorsFile& f) const {
  for (const auto& [k, v] : config_metadata()) {
    if (k == "min_period" || k == "max_period") {
      if (meta_double(f, k.c_str()) != (k == "min_period" ? cfg_.min_period : cfg_.max_period))
        throw format_error(ErrorSite{f.path, "__metadata__", k}, "file has " + f.meta(k) + ", policy has " + v);
    } else if (f.meta(k) != v) {
      throw format_error(ErrorSite{f.path, "__metadata__", k}, "file has '" + f.meta(k) + "', policy has '" + v + "'");
    }
  }
}

/// The default reference policy (double precision).
using MlpFlowPolicy = BasicMlpFlowPolicy<double>;
// Compiled once in FAILBANK_SEPARATE_COMPILATION programs (failbank/core/compilation.hpp): its
// members were 14 % of the object code of examples/11_point_mass.cpp, a program over all four
// stages (benchmarks/build/RESULTS.md, session 11).
FAILBANK_EXTERN_TEMPLATE(class BasicMlpFlowPolicy<double>);
/// Single precision: the fast variant measured in benchmarks/policy.
using MlpFlowPolicyF = BasicMlpFlowPolicy<float>;

static_assert(Policy<MlpFlowPolicy> && Policy<MlpFlowPolicyF>);

}  // namespace failbank::policy

#pragma once
// Seeded random numbers with bit-exact results on every platform: the engine is xoshiro256**
// seeded through splitmix64, and every distribution is written here (the <random> distributions
// are implementation-defined, so the same seed could give other bits on another standard library).
#include <array>
#include <cmath>
#include <cstdint>
#include <limits>
#include <numbers>

#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"

namespace failbank {

class Rng {
 public:
  using result_type = std::uint64_t;

  explicit Rng(std::uint64_t seed) { reseed(seed); }

  void reseed(std::uint64_t seed) {
    std::uint64_t z = seed;
    for (auto& s : state_) s = splitmix64(z);
    has_spare_normal_ = false;
  }

  /// An independent stream derived from this seed and a stream id (for per-cell / per-thread use).
  [[nodiscard]] Rng fork(std::uint64_t stream) const {
    std::uint64_t z = state_[0] ^ (stream * 0x9E3779B97F4A7C15ULL) ^ state_[3];
    return Rng(splitmix64(z));
  }

  static constexpr result_type min() { return 0; }
  static constexpr result_type max() { return std::numeric_limits<result_type>::max(); }

  /// Raw 64 random bits (UniformRandomBitGenerator, so std::shuffle etc. work).
  result_type operator()() {
    const std::uint64_t result = rotl(state_[1] * 5, 7) * 9;
    const std::uint64_t t = state_[1] << 17;
    state_[2] ^= state_[0];
    state_[3] ^= state_[1];
    state_[1] ^= state_[2];
    state_[0] ^= state_[3];
    state_[2] ^= t;
    state_[3] = rotl(state_[3], 45);
    return result;
  }

  /// Uniform in [0, 1) with 53 random bits.
  double uniform01() { return static_cast<double>((*this)() >> 11) * 0x1.0p-53; }

  /// Uniform in [lo, hi).
  double uniform(double lo, double hi) { return lo + (hi - lo) * uniform01(); }

  /// Uniform integer in [0, n) without modulo bias (rejection of the top partial range).
  std::uint64_t uniform_index(std::uint64_t n) {
    if (n == 0) throw invalid_argument("Rng::uniform_index: n must be positive");
    const std::uint64_t limit = max() - max() % n;
    for (;;) {
      const std::uint64_t r = (*this)();
      if (r < limit) return r % n;
    }
  }

  /// Standard normal N(0, 1) (Marsaglia polar method; the spare value is cached).
  double normal() {
    if (has_spare_normal_) {
      has_spare_normal_ = false;
      return spare_normal_;
    }
    double u, v, s;
    do {
      u = 2.0 * uniform01() - 1.0;
      v = 2.0 * uniform01() - 1.0;
      s = u * u + v * v;
    } while (s >= 1.0 || s == 0.0);
    const double f = std::sqrt(-2.0 * std::log(s) / s);
    spare_normal_ = v * f;
    has_spare_normal_ = true;
    return u * f;
  }

  double normal(double mean, double stddev) { return mean + stddev * normal(); }

  /// Gamma(shape, 1) by Marsaglia & Tsang (2000); shape < 1 via the u^(1/shape) boost.
  FAILBANK_DECL double gamma(double shape);

  /// Beta(a, b) = X / (X + Y) with X ~ Gamma(a), Y ~ Gamma(b).
  double beta(double a, double b) {
    const double x = gamma(a);
    const double y = gamma(b);
    return x / (x + y);
  }

  /// Engine state, for checkpointing a run (restore with set_state).
  struct State {
    std::array<std::uint64_t, 4> s;
    bool has_spare;
    double spare;
  };
  State state() const { return {state_, has_spare_normal_, spare_normal_}; }
  void set_state(const State& st) {
    state_ = st.s;
    has_spare_normal_ = st.has_spare;
    spare_normal_ = st.spare;
  }

 private:
  static std::uint64_t rotl(std::uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
  static std::uint64_t splitmix64(std::uint64_t& z) {
    z += 0x9E3779B97F4A7C15ULL;
    std::uint64_t r = z;
    r = (r ^ (r >> 30)) * 0xBF58476D1CE4E5B9ULL;
    r = (r ^ (r >> 27)) * 0x94D049BB133111EBULL;
    return r ^ (r >> 31);
  }

  std::array<std::uint64_t, 4> state_{};
  bool has_spare_normal_ = false;
  double spare_normal_ = 0.0;
};

#if FAILBANK_DEFINITIONS
FAILBANK_DECL double Rng::gamma(double shape) {
  if (!(shape > 0.0) || !std::isfinite(shape)) throw invalid_argument("Rng::gamma: shape must be finite and > 0");
  if (shape < 1.0) {
    const double u = uniform01();
    return gamma(shape + 1.0) * std::pow(u > 0.0 ? u : std::numeric_limits<double>::min(), 1.0 / shape);
  }
  const double d = shape - 1.0 / 3.0;
  const double c = 1.0 / std::sqrt(9.0 * d);
  for (;;) {
    double x, v;
    do {
      x = normal();
      v = 1.0 + c * x;
    } while (v <= 0.0);
    v = v * v * v;
    const double u = uniform01();
    if (u < 1.0 - 0.0331 * x * x * x * x) return d * v;
    if (std::log(u) < 0.5 * x * x + d * (1.0 - v + std::log(v))) return d * v;
  }
}
#endif

}  // namespace failbank

// Scale-aware tolerances of the exact QPs (issue 14, item 4): a problem and the same problem with
// u, T and every b_j multiplied by c = 2^k (k = −20 … 20) must give the same answer mapped back
// (v/c, δ*/c, λ/c), and the same constraints written with huge finite gradients (‖g‖² overflows a
// double) must be solved, not refused. Before the fix ActiveSetQp3 compared slacks against an
// absolute 1e-12 and reported feasible sets scaled by ≳ 2^14 as infeasible with a wrong v, and
// refused rows with ‖g‖ ≳ 1e154 as invalid_input.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdint>
#include <limits>
#include <sstream>
#include <string>

#include "failbank/core/rng.hpp"
#include "failbank/shield/active_set_qp.hpp"
#include "failbank/shield/cbf_qp_instances.hpp"
#include "failbank/shield/dense_qp.hpp"
#include "qp_kkt.hpp"

using namespace failbank;
using namespace failbank::shield;

namespace {

constexpr int kScaleMax = 16;

// The instance mix of the other QP tests: mostly the benchmark distribution, some infeasible sets,
// some non-unit gradients.
CbfQpInstanceOptions scale_mix(int trial) {
  CbfQpInstanceOptions opt;
  if (trial % 5 == 3) {
    opt.h_min = -0.5;
    opt.h_max = 0.05;
  } else if (trial % 5 == 4) {
    opt.scale_min = 0.05;
    opt.scale_max = 40.0;
  }
  return opt;
}

template <class P>
P scaled(const P& p, double c, double row_factor = 1.0) {
  P q = p;
  q.u = p.u * c;
  q.bound = p.bound * c;
  for (int j = 0; j < p.count; ++j) {
    const auto k = static_cast<std::size_t>(j);
    q.normal[k] = p.normal[k] * row_factor;
    q.rhs[k] = p.rhs[k] * c * row_factor;
  }
  return q;
}

// Compares the solution of the scaled problem, mapped back, with the unscaled one: status equal,
// v and δ* to 1e-12 relative (of the problem's size ~1), multipliers (λ_j·row_factor/c) to 1e-9.
template <class S>
std::string mismatch(const S& a, const S& b, int count, double c, double row_factor) {
  std::ostringstream why;
  if (a.status != b.status) why << "status " << to_string(a.status) << " vs " << to_string(b.status) << "; ";
  const double dv = (b.v / c - a.v).cwiseAbs().maxCoeff();
  if (!(dv <= 1e-12)) why << "|dv| " << dv << "; ";
  if (!(std::abs(b.violation / c - a.violation) <= 1e-12)) why << "violation " << a.violation << " vs " << b.violation / c << "; ";
  for (int j = 0; j < count; ++j) {
    const double la = a.multiplier[static_cast<std::size_t>(j)];
    const double lb = b.multiplier[static_cast<std::size_t>(j)] * row_factor / c;
    if (!(std::abs(la - lb) <= 1e-9 * std::max(1.0, std::abs(la)))) why << "lambda " << j << " " << la << " vs " << lb << "; ";
  }
  return why.str();
}

template <class Solver, class MakeProblem>
void scale_sweep(std::uint64_t seed, int trials, MakeProblem make) {
  Rng rng(seed);
  Solver qp;
  typename Solver::Problem p;
  typename Solver::Solution base, s;
  int compared = 0, infeasible = 0;
  for (int trial = 0; trial < trials; ++trial) {
    make(rng, trial, p);
    const QpStatus st = qp.solve(p, base);
    REQUIRE(st != QpStatus::invalid_input);
    infeasible += st == QpStatus::infeasible ? 1 : 0;
    for (int k = -20; k <= 20; ++k) {
      const double c = std::ldexp(1.0, k);
      const typename Solver::Problem q = scaled(p, c);
      qp.solve(q, s);
      const std::string why = mismatch(base, s, p.count, c, 1.0);
      if (!why.empty()) FAIL("trial " << trial << " scale 2^" << k << ": " << why);
      ++compared;
    }
  }
  CHECK(compared == trials * 41);
  CHECK(infeasible > 0);  // the least-violation path is in the sweep too
}

}  // namespace

TEST_CASE("ActiveSetQp3: problems scaled by 2^-20 ... 2^20 give the unscaled answer", "[shield][qp][scale]") {
  scale_sweep<ActiveSetQp3<kScaleMax>>(0x5CA1E, 400, [](Rng& rng, int trial, CbfQpProblem<kScaleMax>& p) {
    random_cbf_qp(rng, 1 + static_cast<int>(rng.uniform_index(kScaleMax)), p, scale_mix(trial));
  });
}

TEST_CASE("DenseActiveSetQp: problems scaled by 2^-20 ... 2^20 give the unscaled answer", "[shield][qp][scale]") {
  scale_sweep<DenseActiveSetQp<7, kScaleMax>>(0x5CA1F, 150, [](Rng& rng, int trial, DenseCbfQpProblem<7, kScaleMax>& p) {
    random_dense_cbf_qp(rng, 7, 1 + static_cast<int>(rng.uniform_index(kScaleMax)), p, scale_mix(trial));
  });
  scale_sweep<DynamicActiveSetQp<kScaleMax, 8>>(0x5CA20, 100, [](Rng& rng, int trial, DynamicCbfQpProblem<kScaleMax, 8>& p) {
    random_dense_cbf_qp(rng, 6, 1 + static_cast<int>(rng.uniform_index(kScaleMax)), p, scale_mix(trial));
  });
}

TEST_CASE("ActiveSetQp3: non-power-of-two scales agree to rounding and meet KKT", "[shield][qp][scale]") {
  Rng rng(0x5CA21);
  ActiveSetQp3<kScaleMax> qp;
  CbfQpProblem<kScaleMax> p;
  CbfQpSolution<kScaleMax> base, s;
  for (int trial = 0; trial < 300; ++trial) {
    random_cbf_qp(rng, 1 + static_cast<int>(rng.uniform_index(kScaleMax)), p, scale_mix(trial));
    qp.solve(p, base);
    for (double c : {3e-6, 0.37, 7.3, 1e5, 3.3e6, 1e12}) {
      const CbfQpProblem<kScaleMax> q = scaled(p, c);
      qp.solve(q, s);
      INFO("trial " << trial << " scale " << c);
      CHECK(s.status == base.status);
      CHECK((s.v / c - base.v).cwiseAbs().maxCoeff() <= 1e-9);
      CHECK(std::abs(s.violation / c - base.violation) <= 1e-9);
      // KKT of the scaled problem at a tolerance relative to its scale.
      const std::string why = qp_test::kkt_failure(q, s, 1e-8 * c);
      CHECK(why.empty());
    }
  }
}

TEST_CASE("Exact QPs: rows whose |g|^2 overflows are scaled, not refused", "[shield][qp][scale]") {
  Rng rng(0x0F10);
  ActiveSetQp3<kScaleMax> qp3;
  DenseActiveSetQp<3, kScaleMax> dense;
  CbfQpProblem<kScaleMax> p;
  CbfQpSolution<kScaleMax> base, s;
  int compared = 0;
  for (int trial = 0; trial < 300; ++trial) {
    random_cbf_qp(rng, 1 + static_cast<int>(rng.uniform_index(kScaleMax)), p, scale_mix(trial));
    REQUIRE(qp3.solve(p, base) != QpStatus::invalid_input);
    // ‖g‖ ~ 1e160 … 1e300: ‖g‖² is +∞ in doubles, the row itself is finite and fine.
    for (double f : {1e160, 1e200, 1e300}) {
      const CbfQpProblem<kScaleMax> q = scaled(p, 1.0, f);
      INFO("trial " << trial << " row factor " << f);
      REQUIRE(qp3.solve(q, s) != QpStatus::invalid_input);
      const std::string why = mismatch(base, s, p.count, 1.0, f);
      CHECK(why.empty());
      CbfQpSolution<kScaleMax> d;
      REQUIRE(dense.solve(q, d) != QpStatus::invalid_input);
      CHECK((d.v - base.v).cwiseAbs().maxCoeff() <= 1e-9);
      ++compared;
    }
    // Only some rows huge (mixed magnitudes): the unit rows keep their fast path.
    CbfQpProblem<kScaleMax> q = p;
    for (int j = 0; j < q.count; j += 2) {
      q.normal[static_cast<std::size_t>(j)] *= 1e250;
      q.rhs[static_cast<std::size_t>(j)] *= 1e250;
    }
    REQUIRE(qp3.solve(q, s) != QpStatus::invalid_input);
    CHECK(s.status == base.status);
    CHECK((s.v - base.v).cwiseAbs().maxCoeff() <= 1e-12);
  }
  CHECK(compared == 900);
  // Non-finite data is still refused.
  CbfQpProblem<kScaleMax> bad = p;
  bad.normal[0] = Vec3(std::numeric_limits<double>::infinity(), 0.0, 0.0);
  CHECK(qp3.solve(bad, s) == QpStatus::invalid_input);
  CHECK(s.v == Vec3::Zero());
  bad = p;
  bad.normal[0] = Vec3(1e300, std::numeric_limits<double>::quiet_NaN(), 0.0);
  CHECK(qp3.solve(bad, s) == QpStatus::invalid_input);
}

TEST_CASE("ActiveSetQp3: |u| ~ 1e299 solves with finite, correct multipliers", "[shield][qp][scale]") {
  Rng rng(0xB16);
  ActiveSetQp3<kScaleMax> qp;
  CbfQpProblem<kScaleMax> p;
  CbfQpSolution<kScaleMax> base, s;
  for (int trial = 0; trial < 200; ++trial) {
    random_cbf_qp(rng, 1 + static_cast<int>(rng.uniform_index(kScaleMax)), p, scale_mix(trial));
    qp.solve(p, base);
    const double c = std::ldexp(1.0, 993);  // ~1e299
    const CbfQpProblem<kScaleMax> q = scaled(p, c);
    qp.solve(q, s);
    INFO("trial " << trial);
    CHECK(mismatch(base, s, p.count, c, 1.0).empty());
    CHECK(s.v.allFinite());
    for (int j = 0; j < p.count; ++j) CHECK(std::isfinite(s.multiplier[static_cast<std::size_t>(j)]));
    const CbfQpProblem<kScaleMax> tiny = scaled(p, std::ldexp(1.0, -990));
    qp.solve(tiny, s);
    CHECK(mismatch(base, s, p.count, std::ldexp(1.0, -990), 1.0).empty());
  }
}

// The scale-aware tolerances must not move the benchmark-scale answers (issue 19: N = 3 keeps its
// results bit for bit): a digest of every output field over the 10⁴-instance set of
// dense_qp.test.cpp (seed 20261214, same mix), recorded with the absolute-tolerance ActiveSetQp3 of
// commit cd73f43 (400 000 instances over ten seeds, AVX on/off, certificate pivot on/off were also
// compared field by field against that header: all identical). A build with FMA contraction
// (-march with FMA) rounds differently and is not this reference.
#if !defined(__FMA__)
TEST_CASE("ActiveSetQp3 keeps the pre-issue-14 results bit for bit on the 10^4-instance set", "[shield][qp][scale]") {
  const auto mix = [](int trial) {
    CbfQpInstanceOptions opt;
    const int kind = trial % 10;
    if (kind == 8) {
      opt.h_min = -0.5;
      opt.h_max = 0.05;
    } else if (kind == 9) {
      opt.scale_min = 0.05;
      opt.scale_max = 40.0;
      opt.h_min = -0.2;
    }
    return opt;
  };
  for (bool avx : {true, false}) {
    Rng rng(20261214);
    ActiveSetQp3<kScaleMax> qp;
    qp.allow_avx = avx;
    CbfQpProblem<kScaleMax> p;
    CbfQpSolution<kScaleMax> s;
    std::uint64_t h = 1469598103934665603ULL;  // FNV-1a
    auto mixin = [&](const void* d, std::size_t n) {
      const unsigned char* c = static_cast<const unsigned char*>(d);
      for (std::size_t i = 0; i < n; ++i) {
        h ^= c[i];
        h *= 1099511628211ULL;
      }
    };
    for (int t = 0; t < 10000; ++t) {
      const int m = 1 + static_cast<int>(rng.uniform_index(kScaleMax));
      random_cbf_qp(rng, m, p, mix(t));
      const int st = static_cast<int>(qp.solve(p, s));
      mixin(&st, sizeof st);
      mixin(s.v.data(), 3 * sizeof(double));
      mixin(&s.violation, sizeof(double));
      mixin(s.box_multiplier.data(), 3 * sizeof(double));
      mixin(&s.iterations, sizeof(int));
      mixin(&s.active_count, sizeof(int));
      mixin(s.multiplier.data(), sizeof(double) * static_cast<std::size_t>(m));
    }
    INFO("allow_avx " << avx);
    CHECK(h == 0xa2fed87217214aabULL);
  }
}
#endif

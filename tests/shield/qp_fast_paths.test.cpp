// The speed paths of ActiveSetQp3 checked against the plain ones: the certificate pivot on the
// infeasible path (against re-seating the working set, certificate_pivot = false), and the scans'
// row tags at capacities other than the benchmark's 16 (against the brute-force oracle).
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

#include "failbank/core/rng.hpp"
#include "failbank/shield/active_set_qp.hpp"
#include "failbank/shield/brute_force_qp.hpp"
#include "failbank/shield/cbf_qp_instances.hpp"
#include "qp_kkt.hpp"

using namespace failbank;
using namespace failbank::shield;
using failbank::shield::qp_test::kkt_failure;

TEST_CASE("Certificate pivot agrees with re-seating on status violation and point on 6000 instances", "[shield][qp]") {
  constexpr int kFastMax = 16;
  Rng rng(424242);
  ActiveSetQp3<kFastMax> fast;
  ActiveSetQp3<kFastMax> plain;
  plain.certificate_pivot = false;
  CbfQpProblem<kFastMax> p;
  CbfQpSolution<kFastMax> a, b;
  int infeasible = 0, differ = 0, failures = 0;
  long iters_fast = 0, iters_plain = 0;
  double worst_point = 0.0, worst_delta = 0.0;
  for (int trial = 0; trial < 6000; ++trial) {
    const int m = 1 + static_cast<int>(rng.uniform_index(kFastMax));
    CbfQpInstanceOptions opt;  // the benchmark distribution (27 % infeasible at m = 16)
    if (trial % 3 == 1) {      // strongly violated rows: mostly infeasible
      opt.h_min = -0.5;
      opt.h_max = 0.05;
    } else if (trial % 3 == 2) {  // non-unit gradients and some violated rows
      opt.scale_min = 0.05;
      opt.scale_max = 40.0;
      opt.h_min = -0.3;
    }
    random_cbf_qp(rng, m, p, opt);
    const QpStatus sa = fast.solve(p, a);
    const QpStatus sb = plain.solve(p, b);
    if (sa != QpStatus::infeasible) continue;
    ++infeasible;
    iters_fast += a.iterations;
    iters_plain += b.iterations;
    differ += a.iterations != b.iterations ? 1 : 0;
    const double dp = (a.v - b.v).norm(), dd = std::abs(a.violation - b.violation);
    worst_point = std::max(worst_point, dp);
    worst_delta = std::max(worst_delta, dd);
    const std::string why = kkt_failure(p, a, 1e-9);
    const bool ok = sb == sa && dd <= 1e-9 && dp <= 1e-9 && why.empty() && a.v.allFinite();
    if (!ok && ++failures <= 5)
      FAIL_CHECK("trial " << trial << " m " << m << " status " << to_string(sa) << "/" << to_string(sb) << " violation "
                          << a.violation << "/" << b.violation << " v " << a.v.transpose() << " / " << b.v.transpose()
                          << " kkt: " << why);
  }
  INFO("largest point difference " << worst_point << ", largest violation difference " << worst_delta);
  REQUIRE(failures == 0);
  // The comparison must exercise the infeasible path, and the pivot must change it (fewer steps).
  REQUIRE(infeasible >= 1500);
  REQUIRE(differ >= infeasible / 4);
  REQUIRE(iters_fast < iters_plain);
}

namespace {

// ActiveSetQp3<N> against the oracle on `trials` instances with up to N rows (benchmark
// distribution, every third one strongly violated, so infeasible sets appear).
template <int N>
void agrees_with_oracle(std::uint64_t seed, int trials) {
  Rng rng(seed);
  ActiveSetQp3<N> qp;
  BruteForceQp3<N> oracle;
  CbfQpProblem<N> p;
  CbfQpSolution<N> s, o;
  int failures = 0;
  for (int trial = 0; trial < trials; ++trial) {
    const int m = 1 + static_cast<int>(rng.uniform_index(N));
    CbfQpInstanceOptions opt;
    if (trial % 3 == 2) {
      opt.h_min = -0.4;
      opt.h_max = 0.1;
    }
    random_cbf_qp(rng, m, p, opt);
    const QpStatus st = qp.solve(p, s);
    const QpStatus so = oracle.solve(p, o);
    const std::string why = kkt_failure(p, s, 1e-9);
    bool ok = st == so && why.empty() && std::abs(s.violation - o.violation) <= 1e-9;
    if (ok && st == QpStatus::optimal) ok = (s.v - o.v).norm() <= 1e-9;
    if (!ok && ++failures <= 3)
      FAIL_CHECK("capacity " << N << " trial " << trial << " m " << m << " status " << to_string(st) << "/"
                             << to_string(so) << " violation " << s.violation << "/" << o.violation << " kkt: " << why);
  }
  REQUIRE(failures == 0);
}

}  // namespace

// The scans carry each row's index in the low mantissa bits of its slack (1 bit at capacity 1 or
// 2, 5 bits at 32): the chosen row must still be a most violated one at every capacity.
TEST_CASE("Exact projection matches the oracle at capacities 1 3 and 32", "[shield][qp]") {
  agrees_with_oracle<1>(11, 300);
  agrees_with_oracle<3>(12, 600);
  agrees_with_oracle<32>(13, 150);
}

// Many rows with exactly the same slack (duplicates at different indices, even and odd lanes):
// whichever tag wins, the projection is the same.
TEST_CASE("Exact projection is unaffected by ties between duplicate rows", "[shield][qp]") {
  Rng rng(99);
  ActiveSetQp3<16> qp;
  BruteForceQp3<16> oracle;
  CbfQpProblem<16> p, q;
  CbfQpSolution<16> s, o;
  for (int trial = 0; trial < 300; ++trial) {
    random_cbf_qp(rng, 3, q);
    p.clear();
    p.u = q.u;
    const int copies = 1 + static_cast<int>(rng.uniform_index(5));
    for (int c = 0; c < copies; ++c)
      for (int j = 0; j < 3; ++j) p.add(q.normal[static_cast<std::size_t>(j)], q.rhs[static_cast<std::size_t>(j)]);
    const QpStatus st = qp.solve(p, s);
    REQUIRE(st == oracle.solve(q, o));
    REQUIRE(std::abs(s.violation - o.violation) <= 1e-9);
    if (st == QpStatus::optimal) REQUIRE((s.v - o.v).norm() <= 1e-9);
    REQUIRE(kkt_failure(p, s, 1e-9).empty());
  }
}

// The row scans run four rows per instruction with AVX when the CPU has it (from m = 12 rows) and
// two with SSE2 otherwise; the same operations in the same order and distinct row tags make the
// two bit-identical. (On a CPU without AVX both solvers take the SSE2 path and this is trivial.)
TEST_CASE("AVX and SSE2 row scans give bit-identical solutions", "[shield][qp]") {
  constexpr int kFastMax = 32;
  Rng rng(31337);
  ActiveSetQp3<kFastMax> avx;
  ActiveSetQp3<kFastMax> sse;
  sse.allow_avx = false;
  CbfQpProblem<kFastMax> p;
  CbfQpSolution<kFastMax> a, b;
  int infeasible = 0;
  for (int trial = 0; trial < 4000; ++trial) {
    const int m = 8 + static_cast<int>(rng.uniform_index(kFastMax - 7));
    CbfQpInstanceOptions opt;
    if (trial % 4 == 3) {
      opt.scale_min = 0.05;
      opt.scale_max = 40.0;
    }
    random_cbf_qp(rng, m, p, opt);
    const QpStatus sa = avx.solve(p, a);
    REQUIRE(sse.solve(p, b) == sa);
    infeasible += sa == QpStatus::infeasible ? 1 : 0;
    REQUIRE(a.v == b.v);
    REQUIRE(a.violation == b.violation);
    REQUIRE(a.iterations == b.iterations);
    REQUIRE(a.active_count == b.active_count);
    for (int j = 0; j < m; ++j) REQUIRE(a.multiplier[static_cast<std::size_t>(j)] == b.multiplier[static_cast<std::size_t>(j)]);
  }
  REQUIRE(infeasible >= 200);
}

// From m = 12 rows the normalisation pass also runs four rows per instruction with AVX; a group
// with a degenerate or non-finite row goes pair by pair as the SSE2 pass takes it. Rows of every
// kind (unit, scaled, within the unit tolerance, zero with b ≤ 0 and b > 0, tiny, duplicated,
// NaN) at random positions, so groups of four mix them in every way: the solutions must be
// bit-identical with and without AVX. (Trivial on a CPU without AVX.)
TEST_CASE("AVX and SSE2 normalisation give bit-identical solutions on mixed rows", "[shield][qp]") {
  constexpr int kFastMax = 32;
  Rng rng(271828);
  ActiveSetQp3<kFastMax> avx;
  ActiveSetQp3<kFastMax> sse;
  sse.allow_avx = false;
  CbfQpProblem<kFastMax> p;
  CbfQpSolution<kFastMax> a, b;
  int infeasible = 0, invalid = 0, optimal = 0, degenerate_rows = 0, scaled_rows = 0;
  for (int trial = 0; trial < 4000; ++trial) {
    const int m = 12 + static_cast<int>(rng.uniform_index(kFastMax - 11));
    random_cbf_qp(rng, m, p);
    // Per instance a share of rows is altered (0: all unit, the benchmark's case; up to 1/2).
    const double share = static_cast<double>(trial % 5) / 8.0;
    for (int j = 0; j < m; ++j) {
      if (!(rng.uniform01() < share)) continue;
      const std::size_t k = static_cast<std::size_t>(j);
      Vec3& g = p.normal[k];
      double& rhs = p.rhs[k];
      switch (rng.uniform_index(7)) {
        case 0: {
          const double s = rng.uniform(0.05, 40.0);
          g *= s;
          rhs *= s;
          ++scaled_rows;
          break;
        }
        case 1: g *= 1.0 + 2e-15; break;  // ‖g‖² within 1e-14 of 1: taken as unit
        case 2:
          g.setZero();
          rhs = -0.1;  // always holds: dropped
          ++degenerate_rows;
          break;
        case 3:
          g.setZero();
          rhs = rng.uniform(0.0, 0.2);  // cannot be met: violation at least rhs
          ++degenerate_rows;
          break;
        case 4:
          g *= 1e-13;  // ‖g‖² = 1e-26: degenerate
          rhs *= 1e-13;
          ++degenerate_rows;
          break;
        case 5:
          if (j > 0) {
            g = p.normal[k - 1];  // ties between rows in one group or across groups
            rhs = p.rhs[k - 1];
          }
          break;
        default:
          if (trial % 50 == 7) rhs = std::numeric_limits<double>::quiet_NaN();
          break;
      }
    }
    const QpStatus sa = avx.solve(p, a);
    REQUIRE(sse.solve(p, b) == sa);
    infeasible += sa == QpStatus::infeasible ? 1 : 0;
    invalid += sa == QpStatus::invalid_input ? 1 : 0;
    optimal += sa == QpStatus::optimal ? 1 : 0;
    REQUIRE(a.v == b.v);
    REQUIRE(a.violation == b.violation);
    REQUIRE(a.iterations == b.iterations);
    REQUIRE(a.active_count == b.active_count);
    REQUIRE(a.box_multiplier == b.box_multiplier);
    for (int j = 0; j < m; ++j) REQUIRE(a.multiplier[static_cast<std::size_t>(j)] == b.multiplier[static_cast<std::size_t>(j)]);
  }
  REQUIRE(optimal >= 500);
  REQUIRE(infeasible >= 500);
  REQUIRE(invalid >= 10);
  REQUIRE(degenerate_rows >= 2000);
  REQUIRE(scaled_rows >= 1000);
}

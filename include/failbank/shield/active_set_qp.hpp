#pragma once
// The exact joint CBF projection (the paper's QP, App. E.1.1) and its built-in solver:
//
//   min_v ½‖v − u‖²   s.t.   g_jᵀ v ≥ b_j  (j < count),   −T ≤ v_i ≤ T  (i = 0, 1, 2),
//
// with g_j = ∇h_j(x), b_j = −α h_j(x) and T = max_translation (or one T_i per axis,
// DenseCbfQpProblem::set_bounds). ActiveSetQp3 is the dual active-set
// method of Goldfarb & Idnani (1983) specialised to H = I in R³: it starts at the unconstrained
// minimum v = u, adds the most violated constraint, and keeps the working set primal-feasible
// and dual-feasible. In R³ at most three linearly independent constraints are ever in the working
// set, so every step is a closed form: one constraint is a projection on a plane, two use the
// cross product of their normals, three use Cramer's rule. Nothing is allocated: all storage is
// fixed-size (MaxConstraints CBF rows, the 6 box rows are implicit).
//
// Constraints are normalised to unit normals ĝ_j = g_j/‖g_j‖, b̂_j = b_j/‖g_j‖ (this changes
// neither the feasible set nor the solution; it puts all rows, box included, on one scale).
//
// Infeasibility (no box point meets every row) is reported as QpStatus::infeasible with the
// least-violation solution: δ* = the smallest δ ≥ 0 for which {|v_i| ≤ T, ĝ_jᵀv ≥ b̂_j − δ ∀j} is
// non-empty (distance units of v), and v = the exact projection of u onto that relaxed set. δ* is
// found inside the same solve ("elastic" mode of run()): when a row cannot be added, its Farkas
// certificate gives a lower bound on δ*; δ is raised to it, the working set is re-seated and the
// solve goes on, until it ends optimal (then δ = δ*: a lower bound that is feasible). This is a
// dual simplex on the LP  min δ  with bases of at most 4 rows (δ is exact up to a 1e-12 relative
// nudge used only when rounding returns the same bound twice). least_violation() (certificate
// restarts, then bisection) is only a fallback for rounding trouble.
// After a certificate the failing row is pivoted into the working set (pivot_in) rather than the
// working set re-seated; about 2/3 of the infeasible m = 16 benchmark instances then end after one
// more scan.
//
// Cost (benchmarks/shield/qp_results.txt): the scans for the most violated row dominate. Each row's
// slack carries the row index in its low mantissa bits, so a running minpd yields the minimum and
// its row at once; the scans read SoA rows two at a time (SSE2) or, on CPUs with AVX, four at a time
// (chosen at run time, bit-identical results); unit normals are stored without multiplies. From
// m = 12 the normalisation pass also runs four rows at a time with AVX (same dispatch and option).
// A row with ‖g_j‖ ≤ 1e-12 cannot be acted on: if b_j ≤ 0 it always holds and is dropped,
// otherwise the status is infeasible and the violation is at least b_j. A finite row whose ‖g_j‖²
// overflows (‖g_j‖² > 1e300) is normalised through its largest entry instead (exact, slow path):
// only NaN/Inf data, a count out of range or a bound that is not finite and > 0 is invalid_input.
//
// Tolerances are relative to the problem's scale s = 2^e with max(T, ‖u‖∞) ∈ [s, 2s) (issue 14):
// a row counts as violated below −1e-12·max(s, δ), and the δ nudges are in units of s. s is a
// power of two, so a problem with u, T and every b_j multiplied by 2^k gives exactly 2^k times the
// answer (v, δ*, multipliers), and s = 1 for max(T, ‖u‖∞) ∈ [1, 2) (the benchmark instances: the
// same bits as the absolute tolerance of earlier versions). Beyond s = 2^±400 the problem is first
// rescaled by 1/s exactly (a copy) so no intermediate over- or underflows, and the answer is mapped back.
#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <cstdint>
#include <limits>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif
// GCC/Clang on x86-64 built without -mavx: the scans also get an AVX version chosen at run time.
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__)) && defined(__SSE2__) && !defined(FAILBANK_QP3_AVX_DISPATCH)
#define FAILBANK_QP3_AVX_DISPATCH 1
#include <immintrin.h>
#else
#ifndef FAILBANK_QP3_AVX_DISPATCH
#define FAILBANK_QP3_AVX_DISPATCH 0
#endif
#endif

#include <Eigen/Geometry>

#include "failbank/core/compilation.hpp"
#include "failbank/core/status.hpp"
#include "failbank/core/types.hpp"
#include "failbank/shield/cbf_qp_problem.hpp"

namespace failbank::shield {

#if FAILBANK_QP3_AVX_DISPATCH
namespace detail {
/// Whether this CPU (and OS) runs AVX code; asked once.
inline bool cpu_has_avx() noexcept {
  static const bool has = [] {
    __builtin_cpu_init();
    return __builtin_cpu_supports("avx") != 0;
  }();
  return has;
}
}  // namespace detail
#endif

// CbfQpProblem / CbfQpSolution: shield/cbf_qp_problem.hpp (DenseCbfQpProblem<3, M>).

template <int MaxConstraints = 32>
class ActiveSetQp3 {
 public:
  using Problem = CbfQpProblem<MaxConstraints>;
  using Solution = CbfQpSolution<MaxConstraints>;
  static constexpr int max_constraints = MaxConstraints;

  /// After a Farkas certificate raises δ (the infeasible path), pivot the failing row into the
  /// working set in place of the row it displaces (pivot_in: v stays put, no drops) instead of
  /// re-seating the working set at the new δ. Both give the same δ* and point; false reproduces
  /// the earlier path (the tests compare the two).
  bool certificate_pivot = true;

  /// Let the row scans use AVX when the CPU has it (x86-64 GCC/Clang builds without -mavx pick
  /// it at run time). The result is bit-identical either way; false keeps to SSE2 (the tests
  /// compare the two).
  bool allow_avx = true;

  /// Solves `problem` into `out`. Never throws, never writes NaN: non-finite data or a bad bound
  /// gives QpStatus::invalid_input with v = 0.
  QpStatus solve(const Problem& problem, Solution& out) noexcept;

 private:
  // PerAxis: one bound per axis (a template parameter, so the paper's scalar-bound path carries
  // no test for it).
  template <bool PerAxis>
  QpStatus solve_impl(const Problem& problem, Solution& out) noexcept {
    out.iterations = 0;
    out.active_count = 0;
    out.violation = 0.0;
    out.box_multiplier = Vec3::Zero();
    const int count = problem.count;
    per_axis_ = PerAxis;
    if (!(count >= 0 && count <= MaxConstraints) || !finite(problem.u) ||
        (PerAxis ? !problem.bounds_valid() : !(std::isfinite(problem.bound) && problem.bound > 0.0))) {
      return invalid(out, count);
    }
    const double tmax = PerAxis ? problem.bounds.maxCoeff() : problem.bound;
    // The problem's scale s = 2^e, max(T, ‖u‖∞) ∈ [s, 2s): the tolerances below are in units of s.
    // e is the biased exponent field of that (finite, > 0) maximum; s is built from it directly
    // (frexp/ldexp are library calls: they cost more than an m = 1 solve's arithmetic).
    const double mx =
        std::max(std::max(tmax, std::abs(problem.u.x())), std::max(std::abs(problem.u.y()), std::abs(problem.u.z())));
    const int e = static_cast<int>((std::bit_cast<std::uint64_t>(mx) >> 52) & 0x7ff) - 1023;
    if (e < -kMaxScaleExp || e > kMaxScaleExp) [[unlikely]]
      return solve_rescaled(problem, out, e);
    tol_scale_ = std::bit_cast<double>(static_cast<std::uint64_t>(e + 1023) << 52);  // 2^e; 1.0 for mx ∈ [1, 2)
    // Only [0, count) is part of the answer (see CbfQpSolution); clearing all MaxConstraints
    // entries cost more than the whole m = 1 solve's arithmetic.
    for (int j = 0; j < count; ++j) out.multiplier[static_cast<std::size_t>(j)] = 0.0;
    bound_ = problem.bound;
    if constexpr (PerAxis) box_ = problem.bounds;  // (read only when per_axis_)
    m_ = count;
    // Normalisation fused with the first violation scan (at v = u, δ = 0): every row is touched
    // once here, so the first most-violated row costs no second pass over the data. Rows keep
    // their index (slot j is row j): an unusable row becomes the never-binding 0ᵀv ≥ −∞.
    Norm st;
#if FAILBANK_QP3_AVX_DISPATCH
    // Same dispatch as the scans (below kAvxMinRows rows the call costs more than it saves).
    if (count >= kAvxMinRows && allow_avx && detail::cpu_has_avx())
      st = normalise_avx(problem);  // by value: st's address must not escape the SSE2 path
    else
#endif
      normalise(problem, st);
    if (st.huge) [[unlikely]]
      normalise_huge_rows(problem, st);
    const double poison = st.poison;
    const double unfixable = st.unfixable;
    const bool all_unit = st.all_unit;
    const double first_raw = st.first_raw;
    const int first_p = st.first_p;

    if (!(poison == 0.0)) return invalid(out, count);
    // Padding rows 0ᵀv ≥ −∞ up to a multiple of the scan width never bind (their slack is +∞).
    // (The arrays have kScanWidth − 1 spare rows, so this needs no loop bound.)
    for (int k = m_; k < m_ + kScanWidth - 1; ++k) {
      gx_[idx(k)] = gy_[idx(k)] = gz_[idx(k)] = 0.0;
      b_[idx(k)] = -kInf;
    }
    Working w;
    double delta = 0.0;
    Run r = run<PerAxis>(problem.u, delta, w, true, first_raw, first_p);
    if (r == Run::optimal) {
      out.violation = delta;
    } else {
      least_violation(problem.u, r, w, out.violation);
    }
    out.violation = std::max(out.violation, unfixable);
    out.status = out.violation > 0.0 ? QpStatus::infeasible : QpStatus::optimal;
    out.v = w.v;
    out.iterations = w.iters;
    for (int i = 0; i < w.k; ++i) {
      const int code = w.code[i];
      if (code >= 0) {
        out.multiplier[idx(code)] = all_unit ? w.lambda[i] : unnormalised(w.lambda[i], problem.normal[idx(code)]);
        ++out.active_count;
      } else {
        const int axis = (-1 - code) / 2;
        out.box_multiplier[axis] = ((-1 - code) % 2 == 0) ? w.lambda[i] : -w.lambda[i];
      }
    }
    return out.status;
  }

 private:
  static constexpr double kFeasTol = 1e-12;  // a row counts as violated below −kFeasTol·max(s, δ)
  // ‖g‖² above this (or +∞) is taken through the row's largest entry (normalise_row).
  static constexpr double kMaxNorm2 = 1e300;
  // |e| of the scale s = 2^e beyond which solve() first rescales the problem by 1/s.
  static constexpr int kMaxScaleExp = 400;
  // ‖z‖² below this: a_p depends on the working set. z is formed without cancellation beyond
  // ~1e-16 per component (unit rows), so 1e-24 (‖z‖ < 1e-12) only catches true dependence; a
  // larger threshold wrongly reports thin-but-solid feasible sets as infeasible.
  static constexpr double kDepTol = 1e-24;
  static constexpr double kDualTol = 1e-12;  // r_i above this blocks the dual step
  static constexpr double kInf = std::numeric_limits<double>::infinity();
  static constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

#if FAILBANK_QP3_AVX_DISPATCH
  static constexpr int kScanWidth = 4;  // the AVX scan reads rows four at a time
#else
  static constexpr int kScanWidth = 2;
#endif
  static constexpr int kPadded = (MaxConstraints + kScanWidth - 1) / kScanWidth * kScanWidth;
  // Bits of a slack's mantissa that carry its row index in the scans (2^-(52-kTagBits) relative:
  // it only picks which violated row enters; the entering row's slack is recomputed exactly).
  static constexpr int kTagBits = std::bit_width(static_cast<unsigned>(kPadded - 1)) > 0
                                      ? std::bit_width(static_cast<unsigned>(kPadded - 1)) : 1;
  static_assert(kTagBits <= 16, "row tags would disturb the slack comparison");
  static constexpr std::uint64_t kTagMask = (std::uint64_t{1} << kTagBits) - 1;
  static int tag_of(double s) noexcept { return static_cast<int>(std::bit_cast<std::uint64_t>(s) & kTagMask); }
  double exact_slack(int j, const Vec3& v) const noexcept {
    return gx_[idx(j)] * v.x() + gy_[idx(j)] * v.y() + gz_[idx(j)] * v.z() - b_[idx(j)];
  }
#if defined(__SSE2__)
  alignas(16) static constexpr double kOne[2] = {1.0, 1.0};
  alignas(16) static constexpr double kTiny[2] = {1e-24, 1e-24};
  alignas(16) static constexpr double kHuge[2] = {kMaxNorm2, kMaxNorm2};
  alignas(16) static constexpr double kUnitTol[2] = {1e-14, 1e-14};
  alignas(16) static constexpr std::uint64_t kAbsMaskBits[2] = {0x7fffffffffffffffULL, 0x7fffffffffffffffULL};
  alignas(16) static constexpr std::uint64_t kTwoI[2] = {2, 2};
  static const double* abs_mask_ptr() noexcept { return reinterpret_cast<const double*>(kAbsMaskBits); }
  // s with its low kTagBits mantissa bits replaced by the row index in `tag`. +∞ (a padding or
  // unusable row) becomes NaN, which _mm_min_pd(tagged, running) ignores (it returns its second
  // operand when either is NaN).
  alignas(16) static constexpr std::uint64_t kKeepBits[2] = {~kTagMask, ~kTagMask};
  static __m128d tagged(__m128d s, __m128i tag) noexcept {
    const __m128d keep = _mm_load_pd(reinterpret_cast<const double*>(kKeepBits));
    return _mm_or_pd(_mm_and_pd(s, keep), _mm_castsi128_pd(tag));
  }
#endif

  // The normalisation pass's results: the most violated row at v = u (a tagged slack from the
  // paired rows, an exact one from rows taken one at a time), whether every usable row was unit,
  // the violation forced by unusable rows, and the NaN/Inf poison (0 for finite data).
  struct Norm {
    double first_raw = kInf;
    int first_p = 0;
    bool all_unit = true;  // every usable row was taken as it is (‖g‖ = 1 to 1e-14): λ needs no rescaling
    double unfixable = 0.0;
    double poison = 0.0;
    bool huge = false;  // some row has ‖g‖² > 1e300 or NaN: normalise_huge_rows() takes it
  };

  // The rows with ‖g‖² beyond 1e300, +∞ or NaN, after the normalisation pass (out of line: never
  // on the benchmark's path): a finite row is normalised through its largest entry
  // (ĝ = (g/big)/‖g/big‖, b̂ = (b/big)/‖g/big‖; nothing overflows); NaN/Inf data is refused.
  __attribute__((noinline, cold)) void normalise_huge_rows(const Problem& problem, Norm& st) noexcept {
    for (int j = 0; j < problem.count; ++j) {
      const Vec3& g = problem.normal[idx(j)];
      if (g.x() * g.x() + g.y() * g.y() + g.z() * g.z() <= kMaxNorm2) continue;  // as normalise_row saw it
      normalise_huge_row(problem, j, st);
    }
  }
  void normalise_huge_row(const Problem& problem, int j, Norm& st) noexcept {
    const std::size_t k = static_cast<std::size_t>(j);
    const Vec3& g = problem.normal[k];
    const double b = problem.rhs[k];
    if (!finite(g) || !std::isfinite(b)) {
      st.poison = kNaN;
      return;
    }
    const double big = std::max(std::max(std::abs(g.x()), std::abs(g.y())), std::abs(g.z()));
    const Vec3 h = g / big;
    const double hn = h.norm();
    st.all_unit = false;
    gx_[k] = h.x() / hn;
    gy_[k] = h.y() / hn;
    gz_[k] = h.z() / hn;
    b_[k] = (b / big) / hn;
    const double sl = gx_[k] * problem.u.x() + gy_[k] * problem.u.y() + gz_[k] * problem.u.z() - b_[k];
    if (sl < st.first_raw) {
      st.first_raw = sl;
      st.first_p = j;
    }
  }

  // One row on its own (degenerate or non-finite pairs, the odd last row).
  __attribute__((always_inline)) inline void normalise_row(const Problem& problem, int j, Norm& st) noexcept {
    const std::size_t k = static_cast<std::size_t>(j);
    const Vec3& g = problem.normal[k];
    const double b = problem.rhs[k];
    const double nn = g.x() * g.x() + g.y() * g.y() + g.z() * g.z();
    if (!(nn <= kMaxNorm2)) [[unlikely]] {
      // Deferred to normalise_huge_rows() after the pass (no call inside the hot loop): the row
      // never binds until then.
      st.huge = true;
      gx_[k] = gy_[k] = gz_[k] = 0.0;
      b_[k] = -kInf;
      return;
    }
    // (nn + |b|) − (nn + |b|) is 0 for finite rows and NaN for a NaN/Inf b: one check after the
    // loop instead of one per row.
    const double probe = nn + std::abs(b);
    st.poison += probe - probe;
    if (!(nn > 1e-24)) {
      if (b > 0.0) st.unfixable = std::max(st.unfixable, b);
      gx_[k] = gy_[k] = gz_[k] = 0.0;
      b_[k] = -kInf;
      return;
    }
    // Unit normals (the distance-form barrier) skip the division: within 1e-14 the unit-Gram
    // formulas below stay exact to far better than the 1e-9 we promise.
    const double inv = std::abs(nn - 1.0) <= 1e-14 ? 1.0 : 1.0 / std::sqrt(nn);
    st.all_unit = st.all_unit && inv == 1.0;
    const double hx = g.x() * inv, hy = g.y() * inv, hz = g.z() * inv, hb = b * inv;
    gx_[k] = hx;
    gy_[k] = hy;
    gz_[k] = hz;
    b_[k] = hb;
    const double sl = hx * problem.u.x() + hy * problem.u.y() + hz * problem.u.z() - hb;
    if (sl < st.first_raw) {
      st.first_raw = sl;
      st.first_p = j;
    }
  }

#if defined(__SSE2__)
  // Rows j and j + 1 (the arrays of Vec3 leave as the SoA gx_/gy_/gz_/b_ the scans read). Unit
  // normals (the distance-form barrier, the benchmark) are stored as they are; other pairs are
  // divided by their norms; a pair with a degenerate or non-finite normal goes row by row. The
  // constants are read from memory (folded into the instructions): as set1 registers they were
  // re-materialised on every pass. x0/x1/x2: u broadcast; tag: the rows' indices (tagged()).
  __attribute__((always_inline)) inline void normalise_pair(const Problem& problem, int j, __m128d x0, __m128d x1, __m128d x2,
                                                            __m128i tag, __m128d& mn, __m128d& pois, Norm& st) noexcept {
    // Rows j and j + 1 are six consecutive doubles x0 y0 z0 x1 y1 z1 (std::array of Vec3):
    // three unaligned loads and three shuffles give the pairs (x0 x1), (y0 y1), (z0 z1).
    static_assert(sizeof(Vec3) == 3 * sizeof(double), "rows must be packed");
    const double* g0 = problem.normal[static_cast<std::size_t>(j)].data();
    const __m128d xy0 = _mm_loadu_pd(g0), zx = _mm_loadu_pd(g0 + 2), yz1 = _mm_loadu_pd(g0 + 4);
    __m128d x = _mm_shuffle_pd(xy0, zx, 2);
    __m128d y = _mm_shuffle_pd(xy0, yz1, 1);
    __m128d z = _mm_shuffle_pd(zx, yz1, 2);
    __m128d bb = _mm_loadu_pd(problem.rhs.data() + j);
    const __m128d nn = _mm_add_pd(_mm_add_pd(_mm_mul_pd(x, x), _mm_mul_pd(y, y)), _mm_mul_pd(z, z));
    const __m128d abs_mask = _mm_load_pd(abs_mask_ptr());
    const __m128d is_unit = _mm_cmple_pd(_mm_and_pd(_mm_sub_pd(nn, _mm_load_pd(kOne)), abs_mask), _mm_load_pd(kUnitTol));
    if (_mm_movemask_pd(is_unit) != 3) {
      // Degenerate (‖g‖² ≤ 1e-24), huge (‖g‖² > 1e300, +∞) or NaN rows go one at a time.
      if (_mm_movemask_pd(_mm_and_pd(_mm_cmpgt_pd(nn, _mm_load_pd(kTiny)), _mm_cmple_pd(nn, _mm_load_pd(kHuge)))) != 3) {
        normalise_row(problem, j, st);
        normalise_row(problem, j + 1, st);
        return;
      }
      // g is finite here; a NaN/Inf b makes (nn + |b|) − itself NaN.
      st.all_unit = false;
      const __m128d probe = _mm_add_pd(nn, _mm_and_pd(bb, abs_mask));
      pois = _mm_add_pd(pois, _mm_sub_pd(probe, probe));
      const __m128d inv =
          _mm_or_pd(_mm_and_pd(is_unit, _mm_load_pd(kOne)), _mm_andnot_pd(is_unit, _mm_div_pd(_mm_load_pd(kOne), _mm_sqrt_pd(nn))));
      x = _mm_mul_pd(x, inv);
      y = _mm_mul_pd(y, inv);
      z = _mm_mul_pd(z, inv);
      bb = _mm_mul_pd(bb, inv);
    }
    _mm_store_pd(gx_ + j, x);
    _mm_store_pd(gy_ + j, y);
    _mm_store_pd(gz_ + j, z);
    _mm_store_pd(b_ + j, bb);
    const __m128d sl = _mm_sub_pd(_mm_add_pd(_mm_add_pd(_mm_mul_pd(x, x0), _mm_mul_pd(y, x1)), _mm_mul_pd(z, x2)), bb);
    // g is finite here (a unit norm, or the probe above), u is finite: sl − sl is 0 unless b
    // is NaN/Inf. One check after the loop.
    pois = _mm_add_pd(pois, _mm_sub_pd(sl, sl));
    mn = _mm_min_pd(tagged(sl, tag), mn);
  }
#endif

  // The normalisation pass, two rows at a time (SSE2). The paired rows' tagged minimum joins
  // first_raw before the odd last row does (strict <: ties keep the earlier candidate); the AVX
  // pass keeps this order so both choose the same row with the same value.
  __attribute__((always_inline)) inline void normalise(const Problem& problem, Norm& st) noexcept {
    const int count = problem.count;
    int j = 0;
#if defined(__SSE2__)
    {
      const __m128d x0 = _mm_set1_pd(problem.u.x()), x1 = _mm_set1_pd(problem.u.y()), x2 = _mm_set1_pd(problem.u.z());
      __m128d pois = _mm_setzero_pd(), mn = _mm_set1_pd(kInf);
      __m128i tag = _mm_set_epi64x(1, 0);
      for (; j + 1 < count; j += 2, tag = _mm_add_epi64(tag, _mm_load_si128(reinterpret_cast<const __m128i*>(kTwoI))))
        normalise_pair(problem, j, x0, x1, x2, tag, mn, pois, st);
      alignas(16) double m2[2], p2[2];
      _mm_store_pd(m2, mn);
      _mm_store_pd(p2, pois);
      st.poison += p2[0] + p2[1];
      for (int lane = 0; lane < 2; ++lane) {
        if (m2[lane] < st.first_raw) {
          st.first_raw = m2[lane];
          st.first_p = tag_of(m2[lane]);
        }
      }
    }
#endif
    for (; j < count; ++j) normalise_row(problem, j, st);
  }

#if FAILBANK_QP3_AVX_DISPATCH
  // The same pass four rows per instruction (AVX, chosen at run time from kAvxMinRows rows like
  // the scans). Bit-identical to normalise(): the same operations per row in the same order (no
  // FMA; a pair the SSE2 pass takes as it is gets multiplied by exactly 1.0 here), a group with a
  // degenerate or non-finite row goes pair by pair exactly as normalise() takes it, and the
  // tagged minima are all distinct, so their minimum does not depend on how rows are grouped.
  __attribute__((target("avx"), noinline)) Norm normalise_avx(const Problem& problem) noexcept {
    Norm st;
    const int count = problem.count;
    const double u0 = problem.u.x(), u1 = problem.u.y(), u2 = problem.u.z();
    const __m256d x0 = _mm256_set1_pd(u0), x1 = _mm256_set1_pd(u1), x2 = _mm256_set1_pd(u2);
    const __m128d p0 = _mm_set1_pd(u0), p1 = _mm_set1_pd(u1), p2 = _mm_set1_pd(u2);
    const __m256d one = _mm256_set1_pd(1.0), unit_tol = _mm256_set1_pd(1e-14), tiny = _mm256_set1_pd(1e-24);
    const __m256d huge = _mm256_set1_pd(kMaxNorm2);
    const __m256d abs_mask = _mm256_castsi256_pd(_mm256_set1_epi64x(0x7fffffffffffffffLL));
    const __m256d keep = _mm256_castsi256_pd(_mm256_set1_epi64x(static_cast<long long>(~kTagMask)));
    __m256d pois4 = _mm256_setzero_pd(), mn4 = _mm256_set1_pd(kInf);
    __m128d pois = _mm_setzero_pd(), mn = _mm_set1_pd(kInf);
    auto pair_tag = [](int k) { return _mm_load_si128(reinterpret_cast<const __m128i*>(kRowTags.data() + k)); };
    int j = 0;
    for (; j + 3 < count; j += 4) {
      // Rows j..j+3 are twelve doubles; 128-bit halves x0y0|x2y2, z0x1|z2x3, y1z1|y3z3 and three
      // in-lane shuffles give (x0 x1 x2 x3), (y0 ..), (z0 ..).
      const double* g0 = problem.normal[static_cast<std::size_t>(j)].data();
      const __m256d xy = _mm256_insertf128_pd(_mm256_castpd128_pd256(_mm_loadu_pd(g0)), _mm_loadu_pd(g0 + 6), 1);
      const __m256d zx = _mm256_insertf128_pd(_mm256_castpd128_pd256(_mm_loadu_pd(g0 + 2)), _mm_loadu_pd(g0 + 8), 1);
      const __m256d yz = _mm256_insertf128_pd(_mm256_castpd128_pd256(_mm_loadu_pd(g0 + 4)), _mm_loadu_pd(g0 + 10), 1);
      __m256d x = _mm256_shuffle_pd(xy, zx, 0b1010);
      __m256d y = _mm256_shuffle_pd(xy, yz, 0b0101);
      __m256d z = _mm256_shuffle_pd(zx, yz, 0b1010);
      __m256d bb = _mm256_loadu_pd(problem.rhs.data() + j);
      const __m256d nn = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(x, x), _mm256_mul_pd(y, y)), _mm256_mul_pd(z, z));
      const __m256d is_unit = _mm256_cmp_pd(_mm256_and_pd(_mm256_sub_pd(nn, one), abs_mask), unit_tol, _CMP_LE_OS);
      if (_mm256_movemask_pd(is_unit) != 15) {
        if (_mm256_movemask_pd(_mm256_and_pd(_mm256_cmp_pd(nn, tiny, _CMP_GT_OS), _mm256_cmp_pd(nn, huge, _CMP_LE_OS))) != 15) {
          normalise_pair(problem, j, p0, p1, p2, pair_tag(j), mn, pois, st);
          normalise_pair(problem, j + 2, p0, p1, p2, pair_tag(j + 2), mn, pois, st);
          continue;
        }
        st.all_unit = false;
        const __m256d probe = _mm256_add_pd(nn, _mm256_and_pd(bb, abs_mask));
        pois4 = _mm256_add_pd(pois4, _mm256_sub_pd(probe, probe));
        const __m256d inv = _mm256_blendv_pd(_mm256_div_pd(one, _mm256_sqrt_pd(nn)), one, is_unit);
        x = _mm256_mul_pd(x, inv);
        y = _mm256_mul_pd(y, inv);
        z = _mm256_mul_pd(z, inv);
        bb = _mm256_mul_pd(bb, inv);
      }
      _mm256_store_pd(gx_ + j, x);
      _mm256_store_pd(gy_ + j, y);
      _mm256_store_pd(gz_ + j, z);
      _mm256_store_pd(b_ + j, bb);
      const __m256d sl =
          _mm256_sub_pd(_mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(x, x0), _mm256_mul_pd(y, x1)), _mm256_mul_pd(z, x2)), bb);
      pois4 = _mm256_add_pd(pois4, _mm256_sub_pd(sl, sl));
      const __m256d t = _mm256_or_pd(_mm256_and_pd(sl, keep),
                                     _mm256_load_pd(reinterpret_cast<const double*>(kRowTags.data() + j)));
      mn4 = _mm256_min_pd(t, mn4);  // a tagged +∞ is NaN and ignored, as in normalise_pair()
    }
    for (; j + 1 < count; j += 2) normalise_pair(problem, j, p0, p1, p2, pair_tag(j), mn, pois, st);
    alignas(32) double m4[4], q4[4];
    alignas(16) double m2[2], q2[2];
    _mm256_store_pd(m4, mn4);
    _mm256_store_pd(q4, pois4);
    _mm_store_pd(m2, mn);
    _mm_store_pd(q2, pois);
    st.poison += (q4[0] + q4[1]) + (q4[2] + q4[3]) + (q2[0] + q2[1]);
    const double t = std::min(std::min(std::min(m4[0], m4[1]), std::min(m4[2], m4[3])), std::min(m2[0], m2[1]));
    if (t < st.first_raw) {
      st.first_raw = t;
      st.first_p = tag_of(t);
    }
    for (; j < count; ++j) normalise_row(problem, j, st);
    return st;
  }
#endif

  enum class Run { optimal, infeasible, stalled };

  // Working set: codes ≥ 0 are normalised CBF rows, −1 − (2·axis + side) are box rows
  // (side 0: v_axis ≥ −T, normal +e_axis; side 1: −v_axis ≥ −T, normal −e_axis).
  // Only v, k, iters and the entries [0, k) are meaningful; run() sets them, so the arrays are
  // left uninitialised (zeroing them cost ~20 stores per solve).
  struct Working {
    Vec3 v;
    int k = 0;
    int iters = 0;
    int code[3];
    Vec3 n[3];
    double lambda[3];
    // On Run::infeasible: the Farkas certificate's bound. The failing row p and the working set
    // satisfy a_p = Σ r_i n_i with r_i ≤ 0, so y = (1, −r) ≥ 0 has Σ y_k a_k = 0 and every
    // relaxation δ < Σ y_k c_k / Σ_{k CBF} y_k is still infeasible: δ* ≥ cert_delta.
    double cert_delta = 0.0;
  };

  static bool finite(const Vec3& v) { return std::isfinite(v.x()) && std::isfinite(v.y()) && std::isfinite(v.z()); }
  static std::size_t idx(int j) { return static_cast<std::size_t>(j); }

  static QpStatus invalid(Solution& out, int count) {
    out.v = Vec3::Zero();
    out.status = QpStatus::invalid_input;
    if (count > 0 && count <= MaxConstraints) std::fill_n(out.multiplier.begin(), count, 0.0);
    return out.status;
  }

  // λ/‖g‖ with 1/‖g‖ exactly as the normalisation took it (unit normals within 1e-14 are used
  // as they are; huge rows through their largest entry).
  static double unnormalised(double lambda, const Vec3& g) noexcept {
    const double nn = g.squaredNorm();
    if (!(nn <= kMaxNorm2)) [[unlikely]] {
      const double big = g.cwiseAbs().maxCoeff();
      return (lambda / big) / (g / big).norm();
    }
    return lambda * (std::abs(nn - 1.0) <= 1e-14 ? 1.0 : 1.0 / std::sqrt(nn));
  }

  // Beyond s = 2^±kMaxScaleExp: solve the problem multiplied by 2^−e (exact) and map back.
  __attribute__((noinline, cold)) QpStatus solve_rescaled(const Problem& problem, Solution& out, int e) noexcept {
    Problem& q = rescaled_;
    q.count = problem.count;
    q.bound = std::ldexp(problem.bound, -e);
    q.per_variable_bound = problem.per_variable_bound;
    q.bounds = Vec3(std::ldexp(problem.bounds.x(), -e), std::ldexp(problem.bounds.y(), -e), std::ldexp(problem.bounds.z(), -e));
    q.u = Vec3(std::ldexp(problem.u.x(), -e), std::ldexp(problem.u.y(), -e), std::ldexp(problem.u.z(), -e));
    for (int j = 0; j < problem.count; ++j) {
      q.normal[idx(j)] = problem.normal[idx(j)];
      q.rhs[idx(j)] = std::ldexp(problem.rhs[idx(j)], -e);
    }
    const QpStatus st = solve(q, out);
    if (st == QpStatus::invalid_input) return st;
    out.v = Vec3(std::ldexp(out.v.x(), e), std::ldexp(out.v.y(), e), std::ldexp(out.v.z(), e));
    out.violation = std::ldexp(out.violation, e);
    for (int j = 0; j < problem.count; ++j) out.multiplier[idx(j)] = std::ldexp(out.multiplier[idx(j)], e);
    for (int a = 0; a < 3; ++a) out.box_multiplier[a] = std::ldexp(out.box_multiplier[a], e);
    if (!finite(out.v) || !std::isfinite(out.violation)) return invalid(out, problem.count);  // never NaN
    return st;
  }

  double rhs_of(int code) const { return code >= 0 ? b_[idx(code)] : -bound_of(-1 - code); }
  double bound_of(int c) const { return per_axis_ ? box_[c / 2] : bound_; }  // c = 2·axis + side

  Vec3 normal_of(int code) const {
    if (code >= 0) return Vec3(gx_[idx(code)], gy_[idx(code)], gz_[idx(code)]);
    const int c = -1 - code;
    Vec3 e = Vec3::Zero();
    e[c / 2] = (c % 2 == 0) ? 1.0 : -1.0;
    return e;
  }

  // Fallback for the least violation when the elastic solve gives up (24 raises or the iteration
  // cap; not seen in tests). Each failed solve at δ returns a Farkas certificate
  // whose bound exceeds δ, and δ* is at least that bound; re-solving at the bound either succeeds
  // (then δ* = the bound: it is both a lower bound and feasible) or yields a strictly better
  // certificate. This is a dual simplex on the LP min δ with at most 4-row bases; it ends in a
  // few solves. Rounding can return the same bound; a relative nudge of 1e-12 then moves on, and
  // a bisection from the clipped nominal (feasible at its own worst violation) is the safety net.
  void least_violation(const Vec3& u, Run r, Working& w, double& delta_out) const noexcept {
    double delta = 0.0;
    const double ts = tol_scale_;
    for (int it = 0; it < 24 && r != Run::optimal; ++it) {
      double next = r == Run::infeasible ? w.cert_delta : kInf;
      if (!(next > delta * (1.0 + 1e-13) + 1e-15 * ts)) next = delta * (1.0 + 1e-12) + 1e-14 * ts;
      if (!(next < kInf)) break;
      delta = next;
      r = run_any(u, delta, w);
    }
    if (r != Run::optimal) {
      const Vec3 tb = per_axis_ ? box_ : Vec3::Constant(bound_);
      const Vec3 c = u.cwiseMax(-tb).cwiseMin(tb);
      double hi = 0.0;
      for (int j = 0; j < m_; ++j)
        hi = std::max(hi, b_[idx(j)] - (gx_[idx(j)] * c.x() + gy_[idx(j)] * c.y() + gz_[idx(j)] * c.z()));
      double lo = delta;
      hi = std::max(hi, lo) * (1.0 + 1e-12) + 1e-14 * ts;
      Working trial;
      if (run_any(u, hi, trial) != Run::optimal) {  // cannot happen with finite data; never NaN
        w.k = 0;
        w.v = c;
        delta_out = hi;
        return;
      }
      w = trial;
      for (int it = 0; it < 200 && hi - lo > 1e-13 * std::max(ts, hi); ++it) {
        double mid = 0.5 * (lo + hi);
        if (run_any(u, mid, trial) == Run::optimal) {
          hi = mid;
          w = trial;
        } else {
          lo = mid;
        }
      }
      delta = hi;
    }
    delta_out = delta;
  }

  // Most violated CBF row at v: the minimum slack ĝ_jᵀv − b̂_j (at δ = 0) and its row, two rows at
  // a time. The row index rides in the low mantissa bits of each slack (see tagged()), so one minpd
  // keeps both the minimum and its row without compares or blends; the caller recomputes the
  // chosen row's exact slack. Rows are padded to an even count with a never-violated row.
#if FAILBANK_QP3_AVX_DISPATCH
  // The same scan four rows per instruction on CPUs with AVX (chosen at run time: the library is
  // header-only and built for baseline x86-64). Same operations in the same order as the SSE2
  // scan (no FMA), and the tags make every tagged slack distinct, so the chosen row and its value
  // are bit-identical on either path. Below kAvxMinRows rows the call costs more than it saves.
  static constexpr int kAvxMinRows = 12;
  alignas(32) static constexpr std::array<std::uint64_t, kPadded> kRowTags = [] {
    std::array<std::uint64_t, kPadded> t{};
    for (int j = 0; j < kPadded; ++j) t[static_cast<std::size_t>(j)] = static_cast<std::uint64_t>(j);
    return t;
  }();
  __attribute__((target("avx"), noinline)) void scan_rows_avx(double v0, double v1, double v2, double& raw, int& p) const noexcept {
    const __m256d x = _mm256_set1_pd(v0), y = _mm256_set1_pd(v1), z = _mm256_set1_pd(v2);
    const __m256d keep = _mm256_castsi256_pd(_mm256_set1_epi64x(static_cast<long long>(~kTagMask)));
    __m256d mn = _mm256_set1_pd(kInf);
    for (int j = 0; j < m_; j += 4) {
      const __m256d sl = _mm256_sub_pd(
          _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(_mm256_load_pd(gx_ + j), x), _mm256_mul_pd(_mm256_load_pd(gy_ + j), y)),
                        _mm256_mul_pd(_mm256_load_pd(gz_ + j), z)),
          _mm256_load_pd(b_ + j));
      const __m256d t = _mm256_or_pd(_mm256_and_pd(sl, keep),
                                     _mm256_load_pd(reinterpret_cast<const double*>(kRowTags.data() + j)));
      mn = _mm256_min_pd(t, mn);  // a NaN (tagged +∞ padding) is ignored: min returns mn
    }
    alignas(32) double m4[4];
    _mm256_store_pd(m4, mn);
    raw = std::min(std::min(m4[0], m4[1]), std::min(m4[2], m4[3]));
    p = raw < kInf ? tag_of(raw) : 0;
  }
#endif

  void scan_rows(double v0, double v1, double v2, double& raw, int& p) const noexcept {
#if defined(__SSE2__)
    const __m128d x = _mm_set1_pd(v0), y = _mm_set1_pd(v1), z = _mm_set1_pd(v2);
    auto slack = [&](int j) {
      return _mm_sub_pd(_mm_add_pd(_mm_add_pd(_mm_mul_pd(_mm_load_pd(gx_ + j), x), _mm_mul_pd(_mm_load_pd(gy_ + j), y)),
                                   _mm_mul_pd(_mm_load_pd(gz_ + j), z)),
                        _mm_load_pd(b_ + j));
    };
    // Four rows per pass into two running minima (half the loop overhead and minpd chain).
    __m128d mn = _mm_set1_pd(kInf), mn2 = mn;
    __m128i tag = _mm_set_epi64x(1, 0), tag2 = _mm_set_epi64x(3, 2);
    const __m128i four = _mm_set1_epi64x(4);
    int j = 0;
    for (; j + 2 < m_; j += 4) {
      mn = _mm_min_pd(tagged(slack(j), tag), mn);
      mn2 = _mm_min_pd(tagged(slack(j + 2), tag2), mn2);
      tag = _mm_add_epi64(tag, four);
      tag2 = _mm_add_epi64(tag2, four);
    }
    if (j < m_) mn = _mm_min_pd(tagged(slack(j), tag), mn);
    mn = _mm_min_pd(mn2, mn);  // mn2 holds no NaN (minpd never returns the NaN operand here)
    alignas(16) double m2[2];
    _mm_store_pd(m2, mn);
    raw = m2[1] < m2[0] ? m2[1] : m2[0];
    p = raw < kInf ? tag_of(raw) : 0;
#else
    raw = kInf;
    p = 0;
    for (int j = 0; j < m_; ++j) {
      const double s = gx_[idx(j)] * v0 + gy_[idx(j)] * v1 + gz_[idx(j)] * v2 - b_[idx(j)];
      const bool lt = s < raw;
      raw = lt ? s : raw;
      p = lt ? j : p;
    }
#endif
  }

  // The equality problem of the working set at delta: v = u + N λ with NᵀN λ = c(δ) − Nᵀu
  // (closed forms for 1, 2, 3 rows; for 3 rows v is the vertex Nᵀv = c).
  void solve_working(const Vec3& u, double delta, const Working& w, Vec3& v, double* lam) const noexcept {
    lam[0] = lam[1] = lam[2] = 0.0;
    v = u;
    double c[3];
    for (int i = 0; i < w.k; ++i) c[i] = rhs_of(w.code[i]) - (w.code[i] >= 0 ? delta : 0.0);
    if (w.k == 1) {
      lam[0] = c[0] - w.n[0].dot(u);
      v = u + lam[0] * w.n[0];
    } else if (w.k == 2) {
      const double g = w.n[0].dot(w.n[1]);
      const double d0 = c[0] - w.n[0].dot(u), d1 = c[1] - w.n[1].dot(u);
      const double det = w.n[0].cross(w.n[1]).squaredNorm();
      lam[0] = (d0 - g * d1) / det;
      lam[1] = (d1 - g * d0) / det;
      v = u + lam[0] * w.n[0] + lam[1] * w.n[1];
    } else if (w.k == 3) {
      const Vec3 c12 = w.n[1].cross(w.n[2]), c20 = w.n[2].cross(w.n[0]), c01 = w.n[0].cross(w.n[1]);
      const double det = w.n[0].dot(c12);
      v = (c[0] * c12 + c[1] * c20 + c[2] * c01) / det;
      const Vec3 dv = v - u;
      lam[0] = dv.dot(c12) / det;
      lam[1] = dv.dot(c20) / det;
      lam[2] = dv.dot(c01) / det;
    }
  }

  // Re-solves the working set's equality problem at the current delta and drops rows whose λ
  // turns negative, most negative first. This restores the Goldfarb–Idnani invariant (v optimal
  // on the working set, λ ≥ 0) after δ grows.
  void reseat(const Vec3& u, double delta, Working& w) const noexcept {
    for (;;) {
      double lam[3];
      Vec3 v;
      solve_working(u, delta, w, v, lam);
      int worst = -1;
      for (int i = 0; i < w.k; ++i)
        if (lam[i] < 0.0 && (worst < 0 || lam[i] < lam[worst])) worst = i;
      if (worst < 0) {
        w.v = v;
        for (int i = 0; i < w.k; ++i) w.lambda[i] = lam[i];
        return;
      }
      --w.k;
      w.code[worst] = w.code[w.k];
      w.n[worst] = w.n[w.k];
    }
  }

  // The warm start after δ is raised to exactly the certificate's bound (the elastic mode's common
  // case). The failing row p has a_p = Σ r_i n_i with r_i ≤ 0, and at this δ also c_p = Σ r_i c_i
  // (that is what the bound solves), so p is tight wherever the working set is: v stays at the
  // working set's equality solution and the multipliers may move along the certificate,
  // λ_i(t) = λ_i − t r_i, λ_p = t. The smallest t that makes every λ_i ≥ 0 zeroes one row, and p
  // takes its place: a dual simplex pivot on the LP min δ that keeps the working set dual feasible
  // without the drops (and later re-adds) of reseat(). At m = 16 about 2/3 of the infeasible
  // instances end at the first such point (the next scan finds nothing violated), so δ* and the
  // least-violation point cost one scan after the certificate. False (nothing changed) when a
  // negative λ_i has no negative r_i to lift it; the caller then reseats.
  bool pivot_in(const Vec3& u, double delta, Working& w, int p, const Vec3& a, const double* r) const noexcept {
    double lam[3];
    Vec3 v;
    solve_working(u, delta, w, v, lam);
    double t = 0.0;
    int leaving = -1;
    for (int i = 0; i < w.k; ++i) {
      if (lam[i] < 0.0) {
        if (!(r[i] < -kDualTol)) return false;
        const double ti = lam[i] / r[i];
        if (ti > t) {
          t = ti;
          leaving = i;
        }
      }
    }
    w.v = v;
    for (int i = 0; i < w.k; ++i) w.lambda[i] = std::max(0.0, lam[i] - t * r[i]);
    if (leaving >= 0) {
      w.code[leaving] = p;
      w.n[leaving] = a;
      w.lambda[leaving] = t;
    }
    return true;
  }

  // One Goldfarb–Idnani solve with every CBF rhs lowered by delta. H = I, so the primal step
  // direction for a violated row a is z = (I − N (NᵀN)⁻¹ Nᵀ) a and the dual one r = (NᵀN)⁻¹ Nᵀ a.
  // elastic: on infeasibility raise delta to the Farkas certificate's bound (δ* is at least that),
  // pivot the failing row in (pivot_in; reseat when that is not possible) and go on; the run then ends optimal for the smallest feasible δ.
  // first_raw/first_p: the row scan at v = u, δ = 0 when the caller has it (solve() fuses it with
  // normalisation); NaN means "scan yourself".
  // (PerAxis: the box has one bound per axis, box_; a template parameter so the scalar-bound path
  // — the paper's — carries no test for it.)
  Run run_any(const Vec3& u, double& delta, Working& w) const noexcept {
    return per_axis_ ? run<true>(u, delta, w, false) : run<false>(u, delta, w, false);
  }
  template <bool PerAxis>
  Run run(const Vec3& u, double& delta, Working& w, bool elastic, double first_raw = kNaN, int first_p = 0) const noexcept {
    w.v = u;
    w.k = 0;
    w.iters = 0;
    int raises = 0;
    const int cap = 6 * (m_ + 6) + 32;
    const double t = bound_;
    double tol = kFeasTol * std::max(tol_scale_, delta);  // updated where δ changes
    for (;;) {
      // Most violated row (the scan is the whole cost when u is already safe).
      const double v0 = w.v.x(), v1 = w.v.y(), v2 = w.v.z();
      // Most violated CBF row: slacks at δ = 0 two rows at a time with their running minimum and
      // its row index kept branch-free (the comparisons are unpredictable); s_j(δ) = s_j(0) + δ.
      // Rows are padded to an even count with a never-violated row.
      double raw = first_raw;
      int p_raw = first_p;
      if (!(raw == raw)) {
#if FAILBANK_QP3_AVX_DISPATCH
        if (m_ >= kAvxMinRows && allow_avx && detail::cpu_has_avx())
          scan_rows_avx(v0, v1, v2, raw, p_raw);
        else
#endif
          scan_rows(v0, v1, v2, raw, p_raw);
      }
      first_raw = kNaN;
      // Violated: below −1e-12 in units of the problem's scale (or of δ, whichever is larger).
      double worst = -tol;
      int p = 1 << 30;
      // The choice uses the tagged slack (it is within 2^-(52-kTagBits) relative of the true one);
      // the step uses the exact slack, computed off the branch's dependency chain.
      if (raw + delta < worst) {
        worst = raw + delta;
        p = p_raw;
      }
      // The box rows: one branch-free minimum of the six slacks and one (well predicted) branch;
      // which side of which axis only when a box row is the most violated.
      // (Per-axis bounds T_i: the same minimum over v_i + T_i and T_i − v_i; with equal T_i both
      // forms give the same bits, rounding being monotonic.)
      const bool box_violated =
          PerAxis ? std::min(std::min(std::min(v0 + box_[0], v1 + box_[1]), v2 + box_[2]),
                               std::min(std::min(box_[0] - v0, box_[1] - v1), box_[2] - v2)) < worst
                    : std::min(std::min(std::min(v0, v1), v2) + t, t - std::max(std::max(v0, v1), v2)) < worst;
      if (box_violated) {
        for (int a = 0; a < 3; ++a) {
          const double ta = PerAxis ? box_[a] : t;
          const double lo = w.v[a] + ta;
          if (lo < worst) {
            worst = lo;
            p = -1 - 2 * a;
          }
          const double hi = ta - w.v[a];
          if (hi < worst) {
            worst = hi;
            p = -2 - 2 * a;
          }
        }
      }
      if (p == (1 << 30)) return Run::optimal;

      const Vec3 a = normal_of(p);
      // Slack of row p, < 0 (a tagged slack below −tol has an exact one below −tol·(1 − 1e-11)).
      double s = p >= 0 ? exact_slack(p, w.v) + delta : worst;
      double lam_p = 0.0;
      for (;;) {
        if (++w.iters > cap) return Run::stalled;
        Vec3 z;
        double r[3];  // entries [0, k) are set
        switch (w.k) {
          case 0: z = a; break;  // zz = ‖a‖² = 1 below (rows are unit to 1e-14): no division
          case 1:
            r[0] = w.n[0].dot(a);
            z = a - r[0] * w.n[0];
            break;
          case 2: {
            // Gram [[1, c], [c, 1]] by Cramer; its determinant 1 − c² is ‖n0 × n1‖², taken from the
            // cross product so nearly parallel rows keep their digits.
            const double c = w.n[0].dot(w.n[1]);
            const double d0 = w.n[0].dot(a), d1 = w.n[1].dot(a);
            // One reciprocal instead of three divisions: they sit on the step's dependency chain.
            const Vec3 cr = w.n[0].cross(w.n[1]);
            const double inv_det = 1.0 / cr.squaredNorm();
            r[0] = (d0 - c * d1) * inv_det;
            r[1] = (d1 - c * d0) * inv_det;
            z = (cr.dot(a) * inv_det) * cr;
            break;
          }
          default: {
            const Vec3 c12 = w.n[1].cross(w.n[2]);
            const Vec3 c20 = w.n[2].cross(w.n[0]);
            const Vec3 c01 = w.n[0].cross(w.n[1]);
            const double inv_det = 1.0 / w.n[0].dot(c12);
            r[0] = a.dot(c12) * inv_det;
            r[1] = a.dot(c20) * inv_det;
            r[2] = a.dot(c01) * inv_det;
            z = Vec3::Zero();
            break;
          }
        }
        const double zz = w.k == 0 ? 1.0 : z.dot(a);
        double t2 = kInf;
        int drop = -1;
        for (int i = 0; i < w.k; ++i) {
          if (r[i] > kDualTol) {
            const double q = w.lambda[i] / r[i];
            if (q < t2) {
              t2 = q;
              drop = i;
            }
          }
        }
        const bool primal = zz > kDepTol;
        const double t1 = primal ? -s / zz : kInf;
        if (!primal && drop < 0) {
          double num = rhs_of(p), den = p >= 0 ? 1.0 : 0.0;
          for (int i = 0; i < w.k; ++i) {
            const double y = std::max(0.0, -r[i]);
            num += y * rhs_of(w.code[i]);
            den += w.code[i] >= 0 ? y : 0.0;
          }
          w.cert_delta = den > 0.0 ? num / den : kInf;
          if (!elastic || !(w.cert_delta < kInf) || ++raises > 24) return Run::infeasible;
          double next = w.cert_delta;
          // Rounding can hand back the current δ; nudge it so the next certificate must improve.
          const bool exact_bound = next > delta * (1.0 + 1e-13) + 1e-15 * tol_scale_;
          if (!exact_bound) next = delta * (1.0 + 1e-12) + 1e-14 * tol_scale_;
          delta = next;
          tol = kFeasTol * std::max(tol_scale_, delta);
          // p is tight at the new δ only when δ is the bound itself (not nudged).
          if (!exact_bound || !certificate_pivot || !pivot_in(u, delta, w, p, a, r)) reseat(u, delta, w);
          break;  // rescan at the new δ
        }
        const double step = std::min(t1, t2);
        if (primal) {
          w.v += step * z;
          s += step * zz;
        }
        for (int i = 0; i < w.k; ++i) w.lambda[i] = std::max(0.0, w.lambda[i] - step * r[i]);
        lam_p += step;
        if (primal && t1 <= t2) {
          w.code[w.k] = p;
          w.n[w.k] = a;
          w.lambda[w.k] = lam_p;
          ++w.k;
          break;
        }
        // Partial step: the blocking row leaves the working set; retry row p.
        --w.k;
        w.code[drop] = w.code[w.k];
        w.n[drop] = w.n[w.k];
        w.lambda[drop] = w.lambda[w.k];
      }
    }
  }

  alignas(32) double gx_[kPadded + kScanWidth];
  alignas(32) double gy_[kPadded + kScanWidth];
  alignas(32) double gz_[kPadded + kScanWidth];
  alignas(32) double b_[kPadded + kScanWidth];
  int m_ = 0;
  double bound_ = 1.0;
  Vec3 box_ = Vec3::Ones();  // T_i (all bound_ unless per_axis_)
  bool per_axis_ = false;
  double tol_scale_ = 1.0;  // s = 2^e of the problem being solved (see the header)
  Problem rescaled_{};      // solve_rescaled()'s copy
};

// Defined after the class, not inline, so that FAILBANK_EXTERN_TEMPLATE below keeps the solver's
// code (solve_impl and everything it calls) out of a separately compiled program's own units.
template <int MaxConstraints>
QpStatus ActiveSetQp3<MaxConstraints>::solve(const Problem& problem, Solution& out) noexcept {
  return problem.per_variable_bound ? solve_impl<true>(problem, out) : solve_impl<false>(problem, out);
}

// The shield's default instance, compiled once in FAILBANK_SEPARATE_COMPILATION programs
// (failbank/core/compilation.hpp).
FAILBANK_EXTERN_TEMPLATE(class ActiveSetQp3<32>);

}  // namespace failbank::shield

#pragma once
// The AEGIS safety layer (VLSA, arXiv 2512.11891) as a runtime shield: the per-step weighted QP of
// `main_aegis.py` (aegis-arena-openpi.md §A.4) and `main_aegis_translational.py` (§A.5), solved in
// closed form (one half-space, no bounds), the z update, the release's fallbacks (§A.6), and a
// named switch for each quirk of §A.8. Barrier and derivatives: shield/aegis_barrier.hpp.
//
// Per step, with policy action a = (a_t, a_r, a_g) (base frame, normalised units) and end-effector
// ellipsoid E₁ at p₁ = eef_pos + R₁·offset:
//   r = [ 5 R₁ᵀ a_t , 5 a_r , 10 μ ]                (translational: [ 5 R₁ᵀ a_t , 10 μ ])
//   min (u − r)ᵀ W (u − r),  W = diag(1/25 ×6, 1 ×3)
//   s.t. gᵀu + 10 h ≥ 0,   g = [ 0.2 a_v , 0.2 a_ω , a_z ]
//   a_safe = ( 0.2 R₁ u_v , 0.2 u_ω , a_g )         (translational: ( 0.2 R₁ u_v , 0, 0, 0 , a_g ))
//   z ← normalise( z + 0.05 (I − zzᵀ) u_z )
// With one half-space the minimiser is u* = r + max(0, −(gᵀr + b))/(gᵀW⁻¹g) · W⁻¹g (§A.4
// judgment), so the layer is exactly the identity on r when the constraint is inactive.
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <limits>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "failbank/core/error.hpp"
#include "failbank/core/types.hpp"
#include "failbank/shield/aegis_barrier.hpp"
#include "failbank/shield/barrier.hpp"

namespace failbank::shield {

/// Which release file the shield follows.
enum class AegisVariant {
  full,           ///< `main_aegis.py`: u = [u_v, u_ω, u_z] ∈ ℝ⁹ (§A.4)
  translational,  ///< `main_aegis_translational.py`: u = [u_v, u_z] ∈ ℝ⁶ (§A.5; SafeLIBERO headline)
};

/// What the shield sends when the QP has no solution (§A.6). With one unbounded half-space this
/// happens only when gᵀW⁻¹g = 0 while the constraint is violated (or on non-finite numbers).
enum class AegisFallback {
  release,  ///< what the release does for the variant: full → (0.2 R₁ a_t, 0.2 a_r) (`robotjoaa`),
            ///< translational → the nominal translation, u_v = 5 R₁ᵀ a_t (`eggplantsalt`)
  nominal,  ///< the nominal action (rotation subject to the variant's rotation rule)
  hold,     ///< fail closed (`quanth238` qp_failure): zero translation and rotation, gripper kept
};

/// Which obstacle the QP constrains when the context holds several. AEGIS constrains exactly one,
/// the VLM's pick (§A.8.4); every obstacle keeps its own z either way.
enum class AegisSelection {
  designated,     ///< always obstacles[designated_obstacle] (faithful)
  most_critical,  ///< the obstacle with the smallest h this step (an extension)
};

/// Per-step outcome.
enum class AegisStatus {
  inactive,       ///< no obstacle, or the constraint holds at the reference: u = r
  projected,      ///< the constraint was active: u = r + λ W⁻¹g
  fallback,       ///< the QP had no solution; the fallback action was sent
  invalid_input,  ///< non-finite pose, action or geometry this step; motion held at zero
};

inline constexpr std::string_view to_string(AegisStatus s) {
  switch (s) {
    case AegisStatus::inactive: return "inactive";
    case AegisStatus::projected: return "projected";
    case AegisStatus::fallback: return "fallback";
    case AegisStatus::invalid_input: return "invalid_input";
  }
  return "unknown";
}

/// Constants of §A.9 and the quirk switches of §A.8. Defaults fix the two release bugs (stale
/// initial pose, frame-inconsistent rotation channel) and keep every design choice of the release;
/// `AegisParams::release(variant)` reproduces the release exactly.
struct AegisParams {
  AegisVariant variant = AegisVariant::full;
  double cbf_gain = 10.0;            ///< class-K α(h) = 10 h, hard-coded in the release (§A.4)
  double z_gain = 10.0;              ///< reference u_z = 10 μ: gradient ascent on h in z (§A.4)
  double dt = 0.05;                  ///< z integration step (s) (§A.4)
  double action_to_velocity = 5.0;   ///< ×5 into the QP, ×0.2 back out (§A.9)
  double motion_weight = 1.0 / 25.0; ///< W on u_v and u_ω, i.e. unit weight on the action (§A.4)
  double z_weight = 1.0;             ///< W on u_z (§A.4)
  double eps = kAegisEps;            ///< regulariser of compute_h_coeffs_3d (§A.3)
  Vec3 eef_offset = Vec3(0.0, 0.0, -0.08);   ///< E₁ centre in the gripper frame (m) (§A.2)
  Vec3 eef_radii = Vec3(0.06, 0.12, 0.11);   ///< E₁ semi-axes (m) (§A.2); see eef_radii_for
  AegisFallback fallback = AegisFallback::release;
  AegisSelection selection = AegisSelection::designated;
  std::size_t designated_obstacle = 0;
  /// §A.8.2: the release pairs the base-frame a_r with the body-frame coefficient a_ω. true uses
  /// r_ω = 5 R₁ᵀ a_r and sends 0.2 R₁ u_ω (consistent frames); false reproduces the release.
  bool rotation_frame_fix = true;
  /// §A.8.1: the release computes p₁, R₁ (and z) before the settle steps and does not refresh them
  /// before the first QP. true reuses the reset() pose for the first propose(); false reads the
  /// current pose every step.
  bool stale_initial_pose = false;
  /// §A.5: the translational variant sends zero rotation at every step, discarding the policy's
  /// rotation command. true passes the nominal rotation through unchanged instead.
  bool pass_rotation_through = false;
  /// A proposal counts as a correction (z_t) when projected or fallen back and the motion channels
  /// moved by more than this (reference-implementation.md §2, override_eps).
  double override_eps = 1e-6;

  /// Exactly the release's behaviour for `variant` (every quirk reproduced).
  static AegisParams release(AegisVariant variant) {
    AegisParams p;
    p.variant = variant;
    p.rotation_frame_fix = false;
    p.stale_initial_pose = true;
    p.pass_rotation_through = false;
    p.fallback = AegisFallback::release;
    p.selection = AegisSelection::designated;
    return p;
  }

  /// E₁ semi-axes for a task instruction: the third semi-axis is 0.20 m when the instruction
  /// mentions "orange juice", "milk" or "alphabet soup" (tall objects), else 0.11 m (§A.2).
  static Vec3 eef_radii_for(std::string_view instruction) {
    const bool tall = instruction.find("orange juice") != std::string_view::npos ||
                      instruction.find("milk") != std::string_view::npos ||
                      instruction.find("alphabet soup") != std::string_view::npos;
    return Vec3(0.06, 0.12, tall ? 0.20 : 0.11);
  }
};

/// What the shield reads each step: the gripper pose and the obstacle ellipsoids (static within an
/// episode in AEGIS, §A.1; the count must not change between reset and propose).
struct AegisContext {
  Vec3 eef_pos = Vec3::Zero();          ///< robot0_eef_pos (m, base frame)
  Mat3 eef_rotation = Mat3::Identity(); ///< R₁ from robot0_eef_quat
  std::span<const Ellipsoid> obstacles{};
};

/// The closed-form solution of min (u − r)ᵀ diag(w) (u − r) s.t. gᵀu + b ≥ 0.
template <int N>
struct HalfspaceQpResult {
  Eigen::Matrix<double, N, 1> u;
  double lambda = 0.0;    ///< multiplier: 2 W (u − r) = λ g (objective without ½, as the release)
  bool feasible = true;   ///< false: g = 0 (in the W⁻¹ metric) with gᵀr + b < 0, or non-finite
  bool active = false;
};

/// One weighted half-space projection in closed form (§A.4 judgment):
/// u* = r + max(0, −(gᵀr + b))/(gᵀW⁻¹g) · W⁻¹g. Never returns NaN: an infeasible or non-finite
/// problem returns u = r with feasible = false.
template <int N>
HalfspaceQpResult<N> solve_halfspace_qp(const Eigen::Matrix<double, N, 1>& r, const Eigen::Matrix<double, N, 1>& g,
                                        double b, const Eigen::Matrix<double, N, 1>& w) {
  HalfspaceQpResult<N> out;
  out.u = r;
  const double c = g.dot(r) + b;
  if (!std::isfinite(c) || !w.allFinite() || !(w.array() > 0.0).all()) {
    out.feasible = false;
    return out;
  }
  if (c >= 0.0) return out;
  const Eigen::Matrix<double, N, 1> winv_g = g.cwiseQuotient(w);
  const double s = g.dot(winv_g);
  const double step = -c / s;
  if (!(s > 0.0) || !std::isfinite(step)) {
    out.feasible = false;
    return out;
  }
  out.u = r + step * winv_g;
  out.lambda = 2.0 * step;
  out.active = true;
  return out;
}

/// A shield proposal; satisfies the Teacher concept's `.action` / `.triggered` requirements.
struct AegisProposal {
  Action action = Action::Zero();
  bool triggered = false;          ///< z_t: projected/fallback and the motion channels changed
  AegisStatus status = AegisStatus::inactive;
  double h = std::numeric_limits<double>::infinity();  ///< barrier of the constrained obstacle (m)
  double min_h = std::numeric_limits<double>::infinity();  ///< smallest h over all obstacles (m)
  double lambda = 0.0;             ///< QP multiplier (0 when inactive)
  double norm = 0.0;               ///< ‖ã[:3] − u[:3]‖, the translation correction (Teacher concept)
  double correction_norm = 0.0;    ///< ‖a_safe[0:6] − a[0:6]‖ (rotation included)
  int constrained_obstacle = -1;   ///< index of the obstacle in the QP (−1: none)
  /// The QP variable [u_v, u_ω, u_z] as solved (u_ω = 0 in the translational variant; on fallback
  /// the release's fallback u). Zero when no QP ran.
  Eigen::Matrix<double, 9, 1> u = Eigen::Matrix<double, 9, 1>::Zero();
};

/// The AEGIS layer as a stateful runtime shield: reset(ctx) at episode start, propose(ctx, a) every
/// step (it advances z, so call it once per executed step). No heap allocation in propose().
class AegisShield {
 public:
  explicit AegisShield(AegisParams params = {}) : params_(params) { validate_params(); }

  const AegisParams& params() const { return params_; }

  /// What the logs call this teacher/shield.
  std::string_view name() const {
    return params_.variant == AegisVariant::full ? "aegis" : "aegis_translational";
  }

  /// A new episode: validates the obstacles (throws failbank::invalid_argument naming the field)
  /// and initialises each z_j = (p₂ − p₁)/‖p₂ − p₁‖ from the reset pose (§A.4).
  void reset(const AegisContext& ctx) {
    const std::size_t m = ctx.obstacles.size();
    for (std::size_t j = 0; j < m; ++j) validate_obstacle(ctx.obstacles[j], j);
    if (!ctx.eef_pos.allFinite() || !ctx.eef_rotation.allFinite())
      failbank::detail::throw_invalid({"", "", "eef_pos/eef_rotation"}, "AegisShield::reset: end-effector pose is not finite");
    if (params_.selection == AegisSelection::designated && m > 0 && params_.designated_obstacle >= m)
      failbank::detail::throw_invalid({"", "", "designated_obstacle"},
                            "AegisShield::reset: designated_obstacle " + std::to_string(params_.designated_obstacle) +
                                " is out of range for " + std::to_string(m) + " obstacles");
    reset_pos_ = ctx.eef_pos;
    reset_rotation_ = ctx.eef_rotation;
    first_step_ = true;
    z_.assign(m, Vec3::UnitX());
    mu_.assign(m, Vec3::Zero());
    const Vec3 p1 = eef_center(ctx.eef_pos, ctx.eef_rotation);
    for (std::size_t j = 0; j < m; ++j) z_[j] = initial_direction(p1, ctx.obstacles[j].center);
    z_initialised_ = params_.stale_initial_pose;
  }

  /// The safe action for `nominal` at the pose in `ctx`; advances every z_j by one step.
  AegisProposal propose(const AegisContext& ctx, const Action& nominal) {
    const std::size_t m = ctx.obstacles.size();
    if (m != z_.size())
      throw dimension_error({"", "", "obstacles"}, "AegisShield::propose: " + std::to_string(m) +
                                                       " obstacles but reset() saw " + std::to_string(z_.size()));
    AegisProposal out;
    const bool use_reset_pose = params_.stale_initial_pose && first_step_;
    first_step_ = false;
    const Vec3 eef_pos = use_reset_pose ? reset_pos_ : ctx.eef_pos;
    const Mat3 r1 = use_reset_pose ? reset_rotation_ : ctx.eef_rotation;

    if (!nominal.allFinite() || !eef_pos.allFinite() || !r1.allFinite() || !obstacles_finite(ctx.obstacles)) {
      out.status = AegisStatus::invalid_input;
      out.action.setZero();
      out.action[6] = std::isfinite(nominal[6]) ? nominal[6] : 0.0;
      out.triggered = true;
      out.correction_norm = std::numeric_limits<double>::infinity();
      out.norm = std::numeric_limits<double>::infinity();
      return out;
    }
    if (m == 0) {  // AEGIS switches the layer off when perception finds nothing (§A.1)
      out.action = nominal;
      return out;
    }

    const Ellipsoid eef{eef_center(eef_pos, r1), params_.eef_radii, r1};
    const AegisEefFrame frame(eef);
    if (!z_initialised_) {  // fresh pose: start z from the current geometry, not the reset pose
      for (std::size_t j = 0; j < m; ++j) z_[j] = initial_direction(eef.center, ctx.obstacles[j].center);
      z_initialised_ = true;
    }

    // Coefficients of every obstacle (each keeps its own z), then pick the constrained one.
    std::size_t k = params_.selection == AegisSelection::designated ? params_.designated_obstacle : 0;
    AegisCoefficients ck{};
    for (std::size_t j = 0; j < m; ++j) {
      const AegisCoefficients c = aegis_coefficients(frame, ctx.obstacles[j], z_[j], params_.eps);
      out.min_h = std::min(out.min_h, c.h);
      mu_[j] = c.mu;
      const bool pick = params_.selection == AegisSelection::most_critical ? (j == 0 || c.h < ck.h) : j == k;
      if (pick) {
        ck = c;
        k = j;
      }
    }
    // Unconstrained obstacles advance with their reference u_z = 10 μ_j, which is their QP optimum.
    for (std::size_t j = 0; j < m; ++j)
      if (j != k) advance_z(j, params_.z_gain * mu_[j]);
    out.h = ck.h;
    out.constrained_obstacle = static_cast<int>(k);

    const double s = params_.action_to_velocity;
    const double back = 1.0 / s;
    const Vec3 a_t = nominal.head<3>();
    const Vec3 a_r = nominal.segment<3>(3);
    const Vec3 r_z = params_.z_gain * ck.mu;
    Vec3 u_v, u_omega = Vec3::Zero(), u_z;
    bool feasible = true;
    if (params_.variant == AegisVariant::full) {
      Eigen::Matrix<double, 9, 1> r, g, w;
      r << s * (r1.transpose() * a_t), s * (params_.rotation_frame_fix ? Vec3(r1.transpose() * a_r) : a_r), r_z;
      g << back * ck.a_v, back * ck.a_omega, ck.a_z;
      w << Vec3::Constant(params_.motion_weight), Vec3::Constant(params_.motion_weight),
          Vec3::Constant(params_.z_weight);
      const auto qp = solve_halfspace_qp<9>(r, g, params_.cbf_gain * ck.h, w);
      feasible = qp.feasible;
      out.lambda = qp.lambda;
      out.status = qp.active ? AegisStatus::projected : AegisStatus::inactive;
      u_v = qp.u.head<3>();
      u_omega = qp.u.segment<3>(3);
      u_z = qp.u.tail<3>();
    } else {
      Eigen::Matrix<double, 6, 1> r, g, w;
      r << s * (r1.transpose() * a_t), r_z;
      g << back * ck.a_v, ck.a_z;
      w << Vec3::Constant(params_.motion_weight), Vec3::Constant(params_.z_weight);
      const auto qp = solve_halfspace_qp<6>(r, g, params_.cbf_gain * ck.h, w);
      feasible = qp.feasible;
      out.lambda = qp.lambda;
      out.status = qp.active ? AegisStatus::projected : AegisStatus::inactive;
      u_v = qp.u.head<3>();
      u_z = qp.u.tail<3>();
    }

    out.action[6] = nominal[6];  // the gripper is always passed through (§A.4)
    if (feasible) {
      out.action.head<3>() = back * (r1 * u_v);
      out.action.segment<3>(3) = rotation_output(back * (params_.rotation_frame_fix ? Vec3(r1 * u_omega) : u_omega), a_r);
    } else {
      out.status = AegisStatus::fallback;
      out.lambda = 0.0;
      u_z = r_z;  // both releases integrate the reference u_z on failure (§A.6)
      write_fallback(out.action, a_t, a_r, r1);
      u_v = s * (r1.transpose() * out.action.head<3>());
      u_omega = params_.variant == AegisVariant::full ? Vec3(s * out.action.segment<3>(3)) : Vec3(Vec3::Zero());
    }
    out.u << u_v, u_omega, u_z;
    advance_z(k, u_z);

    out.correction_norm = (out.action.head<6>() - nominal.head<6>()).norm();
    out.norm = (out.action.head<3>() - nominal.head<3>()).norm();
    out.triggered = (out.status == AegisStatus::projected || out.status == AegisStatus::fallback) &&
                    out.correction_norm > params_.override_eps;
    return out;
  }

  /// The current unit directions z_j (one per obstacle).
  std::span<const Vec3> directions() const { return z_; }

  /// E₁'s centre for a gripper pose: p₁ = eef_pos + R₁ · offset (§A.2).
  Vec3 eef_center(const Vec3& eef_pos, const Mat3& r1) const { return eef_pos + r1 * params_.eef_offset; }

 private:
  void validate_params() const {
    const auto bad = [](const char* field, const char* what) { failbank::detail::throw_invalid({"", "", field}, what); };
    if (!(params_.cbf_gain > 0.0) || !std::isfinite(params_.cbf_gain)) bad("cbf_gain", "must be positive and finite");
    if (!(params_.dt > 0.0) || !std::isfinite(params_.dt)) bad("dt", "must be positive and finite");
    if (!(params_.action_to_velocity > 0.0) || !std::isfinite(params_.action_to_velocity))
      bad("action_to_velocity", "must be positive and finite");
    if (!(params_.motion_weight > 0.0) || !(params_.z_weight > 0.0) || !std::isfinite(params_.motion_weight) ||
        !std::isfinite(params_.z_weight))
      bad("motion_weight/z_weight", "QP weights must be positive and finite");
    if (!std::isfinite(params_.z_gain)) bad("z_gain", "must be finite");
    if (!params_.eef_offset.allFinite()) bad("eef_offset", "must be finite");
    if (!params_.eef_radii.allFinite() || !(params_.eef_radii.array() > 0.0).all())
      bad("eef_radii", "end-effector semi-axes must be positive and finite");
  }

  static void validate_obstacle(const Ellipsoid& e, std::size_t j) {
    const std::string rec = "obstacle " + std::to_string(j);
    if (!e.center.allFinite()) failbank::detail::throw_invalid({"", rec, "center"}, "obstacle centre is not finite");
    if (!e.rotation.allFinite()) failbank::detail::throw_invalid({"", rec, "rotation"}, "obstacle rotation is not finite");
    if (!e.radii.allFinite() || !(e.radii.array() > 0.0).all())
      failbank::detail::throw_invalid({"", rec, "radii"}, "obstacle semi-axes must be positive and finite");
    if (!(e.rotation.transpose() * e.rotation).isApprox(Mat3::Identity(), 1e-6))
      failbank::detail::throw_invalid({"", rec, "rotation"}, "obstacle rotation is not orthonormal");
  }

  static bool obstacles_finite(std::span<const Ellipsoid> obstacles) {
    for (const auto& e : obstacles)
      if (!detail::valid_ellipsoid(e)) return false;
    return true;
  }

  static Vec3 initial_direction(const Vec3& p1, const Vec3& p2) {
    const Vec3 d = p2 - p1;
    const double n = d.norm();
    return n > 0.0 ? Vec3(d / n) : Vec3(Vec3::UnitX());  // coincident centres: any unit vector
  }

  /// z ← normalise( z + dt (I − zzᵀ) u_z ) (§A.4).
  void advance_z(std::size_t j, const Vec3& u_z) {
    Vec3& z = z_[j];
    const Vec3 dz = u_z - z * z.dot(u_z);
    const Vec3 next = z + params_.dt * dz;
    const double n = next.norm();
    if (n > 0.0 && std::isfinite(n)) z = next / n;
  }

  Vec3 rotation_output(const Vec3& projected, const Vec3& a_r) const {
    if (params_.variant == AegisVariant::full) return projected;
    return params_.pass_rotation_through ? a_r : Vec3::Zero();
  }

  void write_fallback(Action& action, const Vec3& a_t, const Vec3& a_r, const Mat3& r1) const {
    switch (params_.fallback) {
      case AegisFallback::release:
        if (params_.variant == AegisVariant::full) {
          // u_v = a_t, u_ω = a_r, then the usual ×0.2 and R₁: a scaled, rotated nominal (§A.6).
          action.head<3>() = (1.0 / params_.action_to_velocity) * (r1 * a_t);
          action.segment<3>(3) = (1.0 / params_.action_to_velocity) * a_r;
        } else {
          action.head<3>() = a_t;  // u_v = 5 R₁ᵀ a_t → 0.2 R₁ u_v = a_t
          action.segment<3>(3) = rotation_output(Vec3::Zero(), a_r);
        }
        return;
      case AegisFallback::nominal:
        action.head<3>() = a_t;
        action.segment<3>(3) = params_.variant == AegisVariant::full ? a_r : rotation_output(Vec3::Zero(), a_r);
        return;
      case AegisFallback::hold:
        action.head<6>().setZero();
        return;
    }
  }

  AegisParams params_;
  std::vector<Vec3> z_;
  std::vector<Vec3> mu_;  // per-obstacle μ_j of the current step (sized in reset, reused)
  Vec3 reset_pos_ = Vec3::Zero();
  Mat3 reset_rotation_ = Mat3::Identity();
  bool first_step_ = true;
  bool z_initialised_ = false;
};

}  // namespace failbank::shield

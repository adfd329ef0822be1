#pragma once
// A barrier from any FCL shape (target failbank::fcl): h(x) = signed distance(x, shape) −
// (r_eef + margin), ∇h = the unit direction away from the nearest point, for an end-effector
// sphere of radius r_eef centred at x (the release's r_eef 0.03 and margin 0.02,
// reference-implementation.md §2). Satisfies shield::Barrier.
//
// Sphere, box, capsule and cylinder use the closed forms of geometry/primitive_distance.hpp (exact,
// tens of ns); everything else (convex meshes, ellipsoids, cones, ...) goes through
// fcl::distance with signed distance and nearest points on GST_LIBCCD, the only solver whose
// signed distance works on FCL 0.7 (debian-deps.md P7: GST_INDEP aborts the process or returns −1
// when penetrating). FCL's failure modes near contact never escape: an exception, or the −1 that
// libccd reports for exactly touching shapes (P7), becomes DistanceStatus::contact_unresolved /
// fcl_error with a conservative value (touching: h = −margin). FCL allocates inside every query,
// so the FCL path is exempt from the no-allocation rule; the closed-form path does not allocate.
#include <fcl/geometry/shape/box.h>
#include <fcl/geometry/shape/capsule.h>
#include <fcl/geometry/shape/convex.h>
#include <fcl/geometry/shape/cylinder.h>
#include <fcl/geometry/shape/ellipsoid.h>
#include <fcl/geometry/shape/sphere.h>
#include <fcl/narrowphase/distance.h>

#include <cmath>
#include <exception>
#include <limits>
#include <memory>
#include <string>
#include <string_view>

#include "failbank/core/error.hpp"
#include "failbank/core/types.hpp"
#include "failbank/geometry/primitive_distance.hpp"
#include "failbank/shield/barrier.hpp"

namespace failbank::geometry {

/// How a ShapeBarrier answers.
enum class DistanceMethod {
  automatic,  ///< closed form for sphere/box/capsule/cylinder, FCL for the rest
  fcl_only,   ///< always fcl::distance (for comparison and for shapes a user wants FCL to own)
};

enum class DistanceStatus {
  separated,           ///< the end-effector sphere is clear of the shape
  penetrating,         ///< it overlaps the shape (signed distance < 0)
  contact_unresolved,  ///< FCL returned its −1 sentinel (touching, P7); value treated as touching
  fcl_error,           ///< FCL threw; value treated as touching
  invalid_input,       ///< x not finite: h = −∞ (fail closed), grad = 0
};

inline constexpr std::string_view to_string(DistanceStatus s) {
  switch (s) {
    case DistanceStatus::separated: return "separated";
    case DistanceStatus::penetrating: return "penetrating";
    case DistanceStatus::contact_unresolved: return "contact_unresolved";
    case DistanceStatus::fcl_error: return "fcl_error";
    case DistanceStatus::invalid_input: return "invalid_input";
  }
  return "unknown";
}

/// shield::BarrierValue plus what the query saw (converts to BarrierValue by slicing).
struct ShapeBarrierValue : shield::BarrierValue {
  DistanceStatus status = DistanceStatus::separated;
  double distance = 0.0;        ///< signed distance between the end-effector sphere and the shape (m)
  Vec3 nearest = Vec3::Zero();  ///< nearest point on the shape surface (world)
  bool closed_form = false;     ///< answered without FCL
};

struct ShapeBarrierParams {
  double r_eef = 0.03;   ///< end-effector sphere radius (m) (reference-implementation.md §2)
  double margin = 0.02;  ///< safety margin (m) (reference-implementation.md §2)
  DistanceMethod method = DistanceMethod::automatic;
};

/// Barrier of one FCL shape at a fixed pose (shape frame → world).
class ShapeBarrier {
 public:
  ShapeBarrier(std::shared_ptr<const fcl::CollisionGeometryd> shape, const fcl::Transform3d& pose,
               ShapeBarrierParams params = {})
      : shape_(std::move(shape)), pose_(pose), params_(params), eef_(params.r_eef > 0.0 ? params.r_eef : 1.0) {
    validate();
    rotation_ = pose_.linear();
    translation_ = pose_.translation();
    closed_form_ = params_.method == DistanceMethod::automatic && kind_ != Kind::other;
  }

  /// h, ∇h and the query's status at end-effector position x (world, m). Never throws.
  ShapeBarrierValue evaluate(const Vec3& x) const {
    ShapeBarrierValue out;
    if (!x.allFinite()) {
      out.status = DistanceStatus::invalid_input;
      out.h = -std::numeric_limits<double>::infinity();
      out.grad = Vec3::Zero();
      out.distance = out.h;
      return out;
    }
    return closed_form_ ? evaluate_closed_form(x) : evaluate_fcl(x);
  }

  /// True when evaluate() answers in closed form (no FCL call, no allocation).
  bool closed_form() const { return closed_form_; }
  const ShapeBarrierParams& params() const { return params_; }
  const fcl::Transform3d& pose() const { return pose_; }

 private:
  enum class Kind { sphere, box, capsule, cylinder, other };

  void validate() {
    const auto bad = [](const std::string& field, const std::string& what) {
      detail_throw(field, what);
    };
    if (!shape_) bad("shape", "ShapeBarrier: shape is null");
    if (!(params_.r_eef > 0.0) || !std::isfinite(params_.r_eef)) bad("r_eef", "ShapeBarrier: r_eef must be positive and finite");
    if (!(params_.margin >= 0.0) || !std::isfinite(params_.margin)) bad("margin", "ShapeBarrier: margin must be >= 0 and finite");
    if (!pose_.matrix().allFinite()) bad("pose", "ShapeBarrier: pose is not finite");
    const Mat3 r = pose_.linear();
    if (!(r.transpose() * r).isApprox(Mat3::Identity(), 1e-9) || r.determinant() < 0.0)
      bad("pose", "ShapeBarrier: pose rotation is not a proper rotation");
    const auto positive = [](double v) { return v > 0.0 && std::isfinite(v); };
    switch (shape_->getNodeType()) {
      case fcl::GEOM_SPHERE: {
        const auto& s = static_cast<const fcl::Sphered&>(*shape_);
        if (!positive(s.radius)) bad("radius", "ShapeBarrier: sphere radius must be positive and finite");
        kind_ = Kind::sphere;
        dims_ = Vec3(s.radius, 0.0, 0.0);
        break;
      }
      case fcl::GEOM_BOX: {
        const auto& b = static_cast<const fcl::Boxd&>(*shape_);
        if (!positive(b.side.x()) || !positive(b.side.y()) || !positive(b.side.z()))
          bad("side", "ShapeBarrier: box sides must be positive and finite");
        kind_ = Kind::box;
        dims_ = b.side;
        break;
      }
      case fcl::GEOM_CAPSULE: {
        const auto& c = static_cast<const fcl::Capsuled&>(*shape_);
        if (!positive(c.radius) || !(c.lz >= 0.0) || !std::isfinite(c.lz))
          bad("radius/lz", "ShapeBarrier: capsule radius must be positive and length >= 0");
        kind_ = Kind::capsule;
        dims_ = Vec3(c.radius, c.lz, 0.0);
        break;
      }
      case fcl::GEOM_CYLINDER: {
        const auto& c = static_cast<const fcl::Cylinderd&>(*shape_);
        if (!positive(c.radius) || !positive(c.lz))
          bad("radius/lz", "ShapeBarrier: cylinder radius and length must be positive and finite");
        kind_ = Kind::cylinder;
        dims_ = Vec3(c.radius, c.lz, 0.0);
        break;
      }
      case fcl::GEOM_ELLIPSOID: {
        const auto& e = static_cast<const fcl::Ellipsoidd&>(*shape_);
        if (!positive(e.radii.x()) || !positive(e.radii.y()) || !positive(e.radii.z()))
          bad("radii", "ShapeBarrier: ellipsoid radii must be positive and finite");
        kind_ = Kind::other;
        break;
      }
      case fcl::GEOM_CONVEX: {
        const auto& c = static_cast<const fcl::Convexd&>(*shape_);
        if (c.getVertices().size() < 4) bad("vertices", "ShapeBarrier: a convex mesh needs at least 4 vertices");
        for (const auto& v : c.getVertices())
          if (!v.allFinite()) bad("vertices", "ShapeBarrier: convex mesh vertex is not finite");
        kind_ = Kind::other;
        break;
      }
      default:
        kind_ = Kind::other;
        break;
    }
  }

  [[noreturn]] static void detail_throw(const std::string& field, const std::string& what) {
    failbank::detail::throw_invalid({"", "", field}, what);
  }

  ShapeBarrierValue evaluate_closed_form(const Vec3& x) const {
    const Vec3 local = rotation_.transpose() * (x - translation_);
    PointDistance pd;
    switch (kind_) {
      case Kind::sphere: pd = point_sphere_distance(local, dims_.x()); break;
      case Kind::box: pd = point_box_distance(local, dims_); break;
      case Kind::capsule: pd = point_capsule_distance(local, dims_.x(), dims_.y()); break;
      case Kind::cylinder: pd = point_cylinder_distance(local, dims_.x(), dims_.y()); break;
      case Kind::other: break;  // unreachable: closed_form_ is false for these
    }
    ShapeBarrierValue out;
    out.closed_form = true;
    out.distance = pd.distance - params_.r_eef;
    out.h = pd.distance - (params_.r_eef + params_.margin);
    out.grad = rotation_ * pd.normal;
    out.nearest = rotation_ * pd.nearest + translation_;
    out.status = out.distance < 0.0 ? DistanceStatus::penetrating : DistanceStatus::separated;
    return out;
  }

  ShapeBarrierValue evaluate_fcl(const Vec3& x) const {
    ShapeBarrierValue out;
    out.closed_form = false;
    fcl::Transform3d tf_eef = fcl::Transform3d::Identity();
    tf_eef.translation() = x;
    // Nearest points + signed distance on libccd (P7). distance_tolerance is FCL's default.
    fcl::DistanceRequestd request(true, true, 0.0, 0.0, 1e-6, fcl::GST_LIBCCD);
    fcl::DistanceResultd result;
    double d = 0.0;
    try {
      d = fcl::distance(&eef_, tf_eef, shape_.get(), pose_, request, result);
    } catch (const std::exception&) {
      return touching(x, DistanceStatus::fcl_error);
    } catch (...) {
      return touching(x, DistanceStatus::fcl_error);
    }
    // libccd reports exactly −1 for touching shapes (P7); a real penetration of exactly 1 m by a
    // few-cm sphere is not a configuration this barrier serves.
    if (d == -1.0 || !std::isfinite(d)) return touching(x, DistanceStatus::contact_unresolved);
    const Vec3 on_shape = result.nearest_points[1];
    if (!on_shape.allFinite()) return touching(x, DistanceStatus::contact_unresolved);
    out.distance = d;
    out.h = d - params_.margin;  // sphere-to-shape distance already subtracts r_eef
    out.nearest = on_shape;
    // The sphere centre lies inside the shape when d + r_eef < 0; the outward direction then points
    // from the centre to the surface point.
    const Vec3 diff = x - on_shape;
    const double n = diff.norm();
    if (n > 0.0) {
      out.grad = (d + params_.r_eef < 0.0 ? -1.0 : 1.0) * diff / n;
    } else {
      out.grad = fallback_direction(x);
    }
    out.status = d < 0.0 ? DistanceStatus::penetrating : DistanceStatus::separated;
    return out;
  }

  /// The conservative value when FCL cannot answer: the sphere is taken to touch the shape.
  ShapeBarrierValue touching(const Vec3& x, DistanceStatus status) const {
    ShapeBarrierValue out;
    out.status = status;
    out.distance = 0.0;
    out.h = -params_.margin;
    out.grad = fallback_direction(x);
    out.nearest = x - params_.r_eef * out.grad;
    return out;
  }

  /// Away from the shape's origin: a usable direction when no nearest point is available.
  Vec3 fallback_direction(const Vec3& x) const {
    const Vec3 d = x - translation_;
    const double n = d.norm();
    return n > 0.0 ? Vec3(d / n) : Vec3(Vec3::UnitZ());
  }

  std::shared_ptr<const fcl::CollisionGeometryd> shape_;
  fcl::Transform3d pose_;
  ShapeBarrierParams params_;
  fcl::Sphered eef_;
  Mat3 rotation_ = Mat3::Identity();
  Vec3 translation_ = Vec3::Zero();
  Vec3 dims_ = Vec3::Zero();
  Kind kind_ = Kind::other;
  bool closed_form_ = false;
};

static_assert(shield::Barrier<ShapeBarrier>);

}  // namespace failbank::geometry

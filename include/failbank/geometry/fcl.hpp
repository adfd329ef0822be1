#pragma once
// A barrier from any FCL shape (target failbank::fcl): h(x) = signed distance(x, shape) −
// (r_eef + margin), ∇h = the unit direction away from the nearest point, for an end-effector
// sphere of radius r_eef centred at x (the release's r_eef 0.03 and margin 0.02,
// reference-implementation.md §2). Satisfies shield::Barrier.
//
// Sphere, box, capsule and cylinder use the closed forms of geometry/primitive_distance.hpp (exact,
// tens of ns, no allocation); everything else (convex meshes, ellipsoids, cones, ...) goes through
// one unsigned fcl::distance query of the sphere centre on GST_LIBCCD (debian-deps.md P7: GST_INDEP
// aborts the process or returns −1 when penetrating) with nearest points; the end-effector
// sphere's signed distance is then exact whenever its centre is outside the shape, overlapping or
// not. FCL's signed-distance (EPA) path is deliberately not used: it costs 25–160 µs
// (cpp-models.md §2.2) and, on FCL 0.7 here, took 0.7 s for a capsule and never returned for
// concentric spheres. A centre inside a convex mesh gets its exact depth from the face planes;
// inside any other FCL shape the status is deep_penetration with a bound. FCL exceptions never
// escape (status fcl_error, value treated as touching). FCL allocates inside every query, so the
// FCL path is exempt from the no-allocation rule.
#include <Eigen/Dense>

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
#include <utility>
#include <vector>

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
  deep_penetration,    ///< the centre is inside a non-polytope FCL shape: depth unresolved, h is the
                       ///< bound −(r_eef + margin) and grad points away from the shape's origin
  contact_unresolved,  ///< FCL gave no usable answer (non-finite / degenerate nearest point); touching
  fcl_error,           ///< FCL threw; value treated as touching
  invalid_input,       ///< x not finite: h = −∞ (fail closed), grad = 0
};

inline constexpr std::string_view to_string(DistanceStatus s) {
  switch (s) {
    case DistanceStatus::separated: return "separated";
    case DistanceStatus::penetrating: return "penetrating";
    case DistanceStatus::deep_penetration: return "deep_penetration";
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
      : shape_(std::move(shape)), pose_(pose), params_(params) {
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
  /// The query point is a sphere this small (FCL has no point shape); it is added back.
  static constexpr double kPointRadius = 1e-9;
  /// libccd's GJK stopping tolerance (FCL's default is 1e-6 m).
  static constexpr double kGjkTolerance = 1e-9;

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
        build_face_planes(c);
        break;
      }
      default:
        kind_ = Kind::other;
        break;
    }
  }

  /// Outward face planes of a convex mesh (faces encoded as FCL does: count, then indices).
  void build_face_planes(const fcl::Convexd& c) {
    const auto& verts = c.getVertices();
    const auto& faces = c.getFaces();
    Vec3 centroid = Vec3::Zero();
    for (const auto& v : verts) centroid += v;
    centroid /= static_cast<double>(verts.size());
    std::size_t i = 0;
    for (int f = 0; f < c.getFaceCount() && i < faces.size(); ++f) {
      const std::size_t count = static_cast<std::size_t>(faces[i]);
      if (count < 3 || i + count >= faces.size()) break;
      const Vec3& a = verts[static_cast<std::size_t>(faces[i + 1])];
      const Vec3& b = verts[static_cast<std::size_t>(faces[i + 2])];
      const Vec3& d = verts[static_cast<std::size_t>(faces[i + 3])];
      Vec3 n = (b - a).cross(d - a);
      const double len = n.norm();
      if (len > 0.0) {
        n /= len;
        if (n.dot(a - centroid) < 0.0) n = -n;  // outward
        face_planes_.emplace_back(n, n.dot(a));
      }
      i += count + 1;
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
    fcl::Transform3d tf_point = fcl::Transform3d::Identity();
    tf_point.translation() = x;
    // One unsigned GJK query of the sphere centre (a point-sized sphere) on libccd. The signed
    // EPA path is never used: it costs 25–160 µs (cpp-models.md §2.2), and on FCL 0.7 it took
    // 0.7 s for a capsule and never returned for concentric spheres in our tests. A centre outside
    // the shape gives the exact signed distance of the end-effector sphere, penetrating or not.
    fcl::DistanceRequestd request(true, false, 0.0, 0.0, kGjkTolerance, fcl::GST_LIBCCD);
    fcl::DistanceResultd result;
    double d_point = 0.0;
    try {
      d_point = fcl::distance(&point_, tf_point, shape_.get(), pose_, request, result);
    } catch (const std::exception&) {
      return touching(x, DistanceStatus::fcl_error);
    } catch (...) {
      return touching(x, DistanceStatus::fcl_error);
    }
    if (!std::isfinite(d_point)) return touching(x, DistanceStatus::contact_unresolved);
    if (d_point > 0.0) {
      const Vec3 on_shape = result.nearest_points[1];
      const Vec3 diff = x - on_shape;
      const double n = diff.norm();
      if (!on_shape.allFinite() || !(n > 0.0)) return touching(x, DistanceStatus::contact_unresolved);
      const double centre_distance = d_point + kPointRadius;
      out.distance = centre_distance - params_.r_eef;
      out.h = centre_distance - (params_.r_eef + params_.margin);
      out.nearest = on_shape;
      out.grad = diff / n;
      out.status = out.distance < 0.0 ? DistanceStatus::penetrating : DistanceStatus::separated;
      return out;
    }
    // The centre is inside (libccd returns −1 for any overlap, P7). A convex polytope's interior
    // distance is exact from its face planes; for other shapes the depth is unresolved.
    if (!face_planes_.empty()) return inside_polytope(x);
    return touching(x, DistanceStatus::deep_penetration);
  }

  /// Interior signed distance of a convex polytope: max over faces of nᵀx − o (≤ 0 inside).
  ShapeBarrierValue inside_polytope(const Vec3& x) const {
    const Vec3 local = rotation_.transpose() * (x - translation_);
    double best = -std::numeric_limits<double>::infinity();
    Vec3 normal = Vec3::UnitZ();
    for (const auto& [n, o] : face_planes_) {
      const double v = n.dot(local) - o;
      if (v > best) {
        best = v;
        normal = n;
      }
    }
    ShapeBarrierValue out;
    out.closed_form = false;
    out.distance = best - params_.r_eef;
    out.h = best - (params_.r_eef + params_.margin);
    out.grad = rotation_ * normal;
    out.nearest = x - best * out.grad;
    out.status = DistanceStatus::penetrating;
    return out;
  }

  /// The value when FCL cannot resolve the geometry. An FCL failure is taken as touching
  /// (distance 0, h = −margin); a centre inside a non-polytope shape has distance ≤ −r_eef, so it
  /// reports that bound (h = −(r_eef + margin)), which overstates h: the status says so.
  ShapeBarrierValue touching(const Vec3& x, DistanceStatus status) const {
    ShapeBarrierValue out;
    out.status = status;
    out.distance = status == DistanceStatus::deep_penetration ? -params_.r_eef : 0.0;
    out.h = out.distance - params_.margin;
    out.grad = fallback_direction(x);
    out.nearest = x;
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
  fcl::Sphered point_{kPointRadius};
  std::vector<std::pair<Vec3, double>> face_planes_;  // convex meshes: outward unit normal, offset
  Mat3 rotation_ = Mat3::Identity();
  Vec3 translation_ = Vec3::Zero();
  Vec3 dims_ = Vec3::Zero();
  Kind kind_ = Kind::other;
  bool closed_form_ = false;
};

static_assert(shield::Barrier<ShapeBarrier>);

}  // namespace failbank::geometry

#pragma once
// Robot links and points against any FCL shape (target failbank::fcl), as barrier rows of the
// joint-space teacher (shield/jacobian_teacher.hpp): boxes, cylinders, convex meshes, … — the
// arena's obstacles — and not only the spherical/ellipsoidal obstacles the teacher handles itself.
//
// For a link capsule (axis segment a–b swept by a sphere of radius r) and a shape S,
//
//   d(q) = min_{s ∈ [0,1], y ∈ S} ‖a(q) + s (b(q) − a(q)) − y‖ − r,     h = d − margin,
//
// and, at the witness pair (s*, y*), ∂d/∂q = nᵀ ((1 − s*) J_a + s* J_b) with n the unit vector from
// y* to the axis witness (envelope theorem: moving the witnesses changes d only to second order),
// so the row is g = ((1 − s*) J_a + s* J_b)ᵀ n, b = −α h — exact to first order for a rigid link.
// For sphere, box, capsule and cylinder (DistanceMethod::automatic) the witness is found exactly
// by the line search described below. For every other shape (convex meshes, …; or any shape with
// DistanceMethod::fcl_only) the witnesses come from one fcl::distance query of the link's axis (a capsule of radius 1e-9, so
// the answer is the signed distance of the whole link even when the link's surface already
// penetrates, as long as its axis is outside S) on GST_LIBCCD with nearest points, the query
// ShapeBarrier (geometry/fcl.hpp) uses and for the same reasons (no EPA). When the axis itself
// touches or enters S (FCL returns no distance then), the witness is found by a golden-section
// search over s of the signed point distance ShapeBarrier gives (closed forms for sphere, box,
// capsule and cylinder, face planes inside a convex mesh; the signed distance to a convex set is
// convex along a segment, so the search is exact to 1e-12 in s); inside other shapes the status is
// deep_penetration with ShapeBarrier's bound. A robot point is the same with a = b (its sphere).
// FCL allocates inside every query: this path is exempt from the no-allocation rule.
#include <algorithm>
#include <cmath>
#include <exception>
#include <limits>
#include <memory>
#include <span>
#include <string>
#include <utility>

#include <Eigen/Geometry>
#include <fcl/geometry/shape/capsule.h>
#include <fcl/narrowphase/distance.h>

#include "failbank/core/error.hpp"
#include "failbank/core/types.hpp"
#include "failbank/geometry/fcl.hpp"
#include "failbank/shield/jacobian_teacher.hpp"

namespace failbank::geometry {

/// The distance between a link (capsule) and a shape, with its witnesses.
struct LinkDistance {
  DistanceStatus status = DistanceStatus::separated;
  double distance = 0.0;          ///< signed distance between the capsule surface and the shape (m)
  double s = 0.0;                 ///< the axis witness a + s (b − a), s ∈ [0, 1]
  Vec3 on_link = Vec3::Zero();    ///< the axis witness (the point whose Jacobian maps the row)
  Vec3 on_shape = Vec3::Zero();   ///< the witness on the shape's surface
  Vec3 normal = Vec3::UnitZ();    ///< unit, from the shape towards the link: ∇ of d w.r.t. the axis witness
  bool fcl_query = true;          ///< answered by fcl::distance (false: the line search, or an error)
};

/// One FCL shape at a fixed pose (shape frame → world), as an obstacle for robot links and points.
class LinkShapeBarrier {
 public:
  /// `margin` (m) is subtracted from the distance: h = d − margin (ShapeBarrierParams::margin's
  /// meaning). Throws invalid_argument as ShapeBarrier does for a null or bad shape or pose.
  /// `method`: automatic takes sphere, box, capsule and cylinder by the line search over the
  /// closed forms (exact; GJK on curved shapes stops ~1e-7 m short), everything else by FCL;
  /// fcl_only always asks FCL first.
  LinkShapeBarrier(std::string name, std::shared_ptr<const fcl::CollisionGeometryd> shape, const fcl::Transform3d& pose,
                   double margin = 0.02, DistanceMethod method = DistanceMethod::automatic)
      : name_(std::move(name)),
        shape_(shape),
        pose_(pose),
        margin_(margin),
        point_(std::move(shape), pose, ShapeBarrierParams{kAxisRadius, 0.0, DistanceMethod::automatic}) {
    if (!(std::isfinite(margin_) && margin_ >= 0.0))
      failbank::detail::throw_invalid({"", name_, "margin"}, "LinkShapeBarrier: margin must be >= 0 and finite");
    closed_form_ = method == DistanceMethod::automatic && point_.closed_form();
  }

  /// True when distance() needs no FCL call (a primitive with DistanceMethod::automatic).
  bool closed_form() const { return closed_form_; }

  const std::string& name() const { return name_; }
  double margin() const { return margin_; }

  /// Distance and witnesses of the capsule a–b of radius r (r = 0: the segment). Never throws;
  /// non-finite input gives status invalid_input with distance −∞.
  LinkDistance distance(const Vec3& a, const Vec3& b, double radius) const {
    LinkDistance out;
    if (!a.allFinite() || !b.allFinite() || !std::isfinite(radius) || !(radius >= 0.0)) {
      out.status = DistanceStatus::invalid_input;
      out.distance = -std::numeric_limits<double>::infinity();
      out.fcl_query = false;
      return out;
    }
    const Vec3 d = b - a;
    const double len = d.norm();
    if (len > kMinLength && !closed_form_) {
      if (axis_query(a, d, len, radius, out)) return out;
    }
    line_search(a, b, radius, out);
    return out;
  }

  /// The barrier row of a link capsule: h = d − margin, ∇h = n, Jacobian of the axis witness.
  template <int N>
  shield::JointSpaceBarrier<N> row(const shield::RobotCapsule<N>& c) const {
    const LinkDistance ld = distance(c.a, c.b, c.radius);
    shield::JointSpaceBarrier<N> out;
    out.name = c.name + "/" + name_;
    out.value.h = ld.distance - margin_;
    out.value.grad = ld.normal;
    out.jacobian = (1.0 - ld.s) * c.jacobian_a + ld.s * c.jacobian_b;
    return out;
  }

  /// The barrier row of a robot point with its protective sphere.
  template <int N>
  shield::JointSpaceBarrier<N> row(const shield::RobotPoint<N>& p) const {
    const LinkDistance ld = distance(p.position, p.position, p.radius);
    shield::JointSpaceBarrier<N> out;
    out.name = p.name + "/" + name_;
    out.value.h = ld.distance - margin_;
    out.value.grad = ld.normal;
    out.jacobian = p.jacobian;
    return out;
  }

 private:
  static constexpr double kAxisRadius = 1e-9;   // the axis is a capsule this thin (added back)
  static constexpr double kMinLength = 1e-12;   // shorter axes are a point
  static constexpr double kGjkTolerance = 1e-9; // as ShapeBarrier

  // One unsigned GJK query of the axis. False when FCL gives no usable separated answer.
  bool axis_query(const Vec3& a, const Vec3& d, double len, double radius, LinkDistance& out) const {
    fcl::Transform3d tf = fcl::Transform3d::Identity();
    tf.translation() = a + 0.5 * d;
    tf.linear() = Eigen::Quaterniond::FromTwoVectors(Vec3::UnitZ(), d / len).toRotationMatrix();
    const fcl::Capsuled axis(kAxisRadius, len);
    fcl::DistanceRequestd request(true, false, 0.0, 0.0, kGjkTolerance, fcl::GST_LIBCCD);
    fcl::DistanceResultd result;
    double dist = 0.0;
    try {
      dist = fcl::distance(&axis, tf, shape_.get(), pose_, request, result);
    } catch (...) {
      return false;
    }
    if (!std::isfinite(dist) || !(dist > 0.0)) return false;
    const Vec3 y = result.nearest_points[1];
    if (!y.allFinite()) return false;
    // The axis witness: the point of the segment closest to y (exact for the segment–point pair).
    const double s = std::clamp((y - a).dot(d) / (len * len), 0.0, 1.0);
    const Vec3 x = a + s * d;
    const Vec3 diff = x - y;
    const double n = diff.norm();
    if (!(n > 0.0)) return false;
    out.fcl_query = true;
    out.s = s;
    out.on_link = x;
    out.on_shape = y;
    out.normal = diff / n;
    out.distance = n - radius;
    out.status = out.distance < 0.0 ? DistanceStatus::penetrating : DistanceStatus::separated;
    return true;
  }

  // The axis touches or enters the shape (or is a point): minimise the signed point distance
  // along the segment (convex for a convex shape) by golden section.
  void line_search(const Vec3& a, const Vec3& b, double radius, LinkDistance& out) const {
    auto at = [&](double s) { return point_.evaluate(a + s * (b - a)); };
    double lo = 0.0, hi = 1.0;
    if ((b - a).norm() > kMinLength) {
      const double r = 0.5 * (std::sqrt(5.0) - 1.0);
      double x1 = hi - r * (hi - lo), x2 = lo + r * (hi - lo);
      double f1 = at(x1).distance, f2 = at(x2).distance;
      for (int it = 0; it < 200 && hi - lo > 1e-12; ++it) {
        if (f1 <= f2) {
          hi = x2;
          x2 = x1;
          f2 = f1;
          x1 = hi - r * (hi - lo);
          f1 = at(x1).distance;
        } else {
          lo = x1;
          x1 = x2;
          f1 = f2;
          x2 = lo + r * (hi - lo);
          f2 = at(x2).distance;
        }
      }
    }
    double s = 0.5 * (lo + hi);
    // The ends too: the minimum of a convex function on [0, 1] may sit at an end.
    ShapeBarrierValue best = at(s);
    for (double e : {0.0, 1.0}) {
      const ShapeBarrierValue v = at(e);
      if (v.distance < best.distance) {
        best = v;
        s = e;
      }
    }
    out.fcl_query = false;
    out.s = s;
    out.on_link = a + s * (b - a);
    out.on_shape = best.nearest;
    out.normal = best.grad;
    out.distance = best.distance + kAxisRadius - radius;  // ShapeBarrier subtracted its r_eef
    out.status = best.status == DistanceStatus::separated || best.status == DistanceStatus::penetrating
                     ? (out.distance < 0.0 ? DistanceStatus::penetrating : DistanceStatus::separated)
                     : best.status;
  }

  std::string name_;
  std::shared_ptr<const fcl::CollisionGeometryd> shape_;
  fcl::Transform3d pose_;
  double margin_;
  ShapeBarrier point_;  // signed distance of a point (r_eef = kAxisRadius, no margin)
  bool closed_form_ = false;
};

/// Appends one row per (point or capsule of ctx) × shape to ctx.barriers, named "<part>/<shape>"
/// (the teacher takes barriers in name order after its own rows).
template <int N>
void append_shape_barriers(shield::JointSpaceContext<N>& ctx, std::span<const LinkShapeBarrier> shapes) {
  for (const shield::RobotPoint<N>& p : ctx.points)
    for (const LinkShapeBarrier& s : shapes) ctx.barriers.push_back(s.row(p));
  for (const shield::RobotCapsule<N>& c : ctx.capsules)
    for (const LinkShapeBarrier& s : shapes) ctx.barriers.push_back(s.row(c));
}

}  // namespace failbank::geometry

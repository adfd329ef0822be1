#pragma once
// Closed-form signed distance from a point to the primitives FCL offers (sphere, box, capsule,
// cylinder), with the outward normal (the gradient of the signed distance) and the nearest surface
// point. An end-effector sphere of radius r then has clearance distance − r. Closed form is exact
// and costs tens of ns, against 1.5–5 µs for libccd GJK and 25–160 µs for EPA once penetrating
// (cpp-models.md §2.2: "use analytic signed distance with its gradient", Drake's lesson), and this
// is exactly where a CBF is active. No FCL dependency: everything works in the shape's local frame.
//
// Conventions follow FCL: boxes are centred with full side lengths; capsules and cylinders are
// centred on the origin with their axis along local z and total (core) length `length`.
#include <cmath>

#include "failbank/core/types.hpp"

namespace failbank::geometry {

/// Signed distance of a point to a solid (negative inside), its gradient and the nearest point.
struct PointDistance {
  double distance = 0.0;        ///< m; < 0 inside the solid
  Vec3 normal = Vec3::UnitX();  ///< ∇ distance (unit); where it is undefined (medial axis) a fixed choice
  Vec3 nearest = Vec3::Zero();  ///< nearest point on the surface
};

namespace detail {
inline double sign_of(double v) { return v < 0.0 ? -1.0 : 1.0; }
}  // namespace detail

/// Sphere of radius r at the origin.
inline PointDistance point_sphere_distance(const Vec3& p, double radius) {
  PointDistance out;
  const double n = p.norm();
  out.normal = n > 0.0 ? Vec3(p / n) : Vec3(Vec3::UnitX());
  out.distance = n - radius;
  out.nearest = radius * out.normal;
  return out;
}

/// Axis-aligned box centred at the origin with full side lengths `side`.
inline PointDistance point_box_distance(const Vec3& p, const Vec3& side) {
  const Vec3 half = 0.5 * side;
  const Vec3 q = p.cwiseAbs() - half;  // per-axis excess over the faces
  PointDistance out;
  if ((q.array() > 0.0).any()) {  // outside: distance to the clamped point
    out.nearest = p.cwiseMax(-half).cwiseMin(half);
    const Vec3 diff = p - out.nearest;
    out.distance = diff.norm();
    out.normal = diff / out.distance;
    return out;
  }
  // Inside (or on the surface): the closest face is the one with the largest (least negative) q.
  Eigen::Index k = 0;
  out.distance = q.maxCoeff(&k);
  out.normal = Vec3::Zero();
  out.normal[k] = detail::sign_of(p[k]);
  out.nearest = p;
  out.nearest[k] = detail::sign_of(p[k]) * half[k];
  return out;
}

/// Capsule: the points within `radius` of the segment from (0,0,−length/2) to (0,0,length/2).
inline PointDistance point_capsule_distance(const Vec3& p, double radius, double length) {
  const double hz = 0.5 * length;
  const Vec3 axis_point(0.0, 0.0, std::fmax(-hz, std::fmin(hz, p.z())));
  const Vec3 diff = p - axis_point;
  const double n = diff.norm();
  PointDistance out;
  // On the axis the gradient is undefined; any radial direction is a valid choice.
  out.normal = n > 0.0 ? Vec3(diff / n) : (std::abs(p.z()) < hz ? Vec3(Vec3::UnitX()) : Vec3(0.0, 0.0, detail::sign_of(p.z())));
  out.distance = n - radius;
  out.nearest = axis_point + radius * out.normal;
  return out;
}

/// Cylinder of `radius` about local z, from z = −length/2 to z = length/2.
inline PointDistance point_cylinder_distance(const Vec3& p, double radius, double length) {
  const double hz = 0.5 * length;
  const double rho = std::hypot(p.x(), p.y());
  const Vec3 radial = rho > 0.0 ? Vec3(p.x() / rho, p.y() / rho, 0.0) : Vec3(Vec3::UnitX());
  const double dr = rho - radius;            // > 0 outside the mantle
  const double dz = std::abs(p.z()) - hz;    // > 0 beyond a cap
  const double sz = detail::sign_of(p.z());
  PointDistance out;
  if (dr > 0.0 && dz > 0.0) {  // nearest point on a rim
    out.distance = std::hypot(dr, dz);
    out.normal = (dr * radial + Vec3(0.0, 0.0, dz * sz)) / out.distance;
    out.nearest = radius * radial + Vec3(0.0, 0.0, sz * hz);
  } else if (dr > 0.0) {  // beside the mantle
    out.distance = dr;
    out.normal = radial;
    out.nearest = Vec3(radius * radial.x(), radius * radial.y(), p.z());
  } else if (dz > 0.0) {  // above/below a cap
    out.distance = dz;
    out.normal = Vec3(0.0, 0.0, sz);
    out.nearest = Vec3(p.x(), p.y(), sz * hz);
  } else if (dr > dz) {  // inside, closer to the mantle
    out.distance = dr;
    out.normal = radial;
    out.nearest = Vec3(radius * radial.x(), radius * radial.y(), p.z());
  } else {  // inside, closer to a cap
    out.distance = dz;
    out.normal = Vec3(0.0, 0.0, sz);
    out.nearest = Vec3(p.x(), p.y(), sz * hz);
  }
  return out;
}

}  // namespace failbank::geometry

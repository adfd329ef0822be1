#pragma once
// The release's "QP" (reference-implementation.md §2.3): not a joint QP but one sequential pass of
// single half-space projections with box clips, in the order the barriers are given (the release
// sorts obstacles by name):
//   v ← clip(u, ±T);  for each j: if ∇h_jᵀv < −α h_j: v ← clip(v + (−α h_j − ∇h_jᵀv)·∇h_j, ±T).
// With the release's unit normals each step is the exact projection onto one half-space; later
// steps or clips may break earlier constraints and infeasibility is not detected (§2.3). The
// arithmetic order follows numpy's (dot products summed left to right) so that results are the
// release's bit for bit.
#include <algorithm>
#include <span>

#include "failbank/shield/projection.hpp"

namespace failbank::shield {

struct SequentialProjection {
  ProjectionResult project(const Vec3& u, std::span<const BarrierValue> values, const CbfConfig& cfg) const noexcept {
    ProjectionResult out;
    if (!detail::finite_values(u, values)) {
      out.status = ProjectionStatus::invalid_input;
      return out;
    }
    const double t = cfg.max_translation;
    auto clip = [t](double a) { return std::clamp(a, -t, t); };
    double v[3] = {clip(u.x()), clip(u.y()), clip(u.z())};
    int active = 0;
    for (const BarrierValue& b : values) {
      const double lower = -cfg.alpha * b.h;
      const Vec3& n = b.grad;
      const double nv = n.x() * v[0] + n.y() * v[1] + n.z() * v[2];
      if (nv < lower) {
        const double step = lower - nv;
        v[0] = clip(v[0] + step * n.x());
        v[1] = clip(v[1] + step * n.y());
        v[2] = clip(v[2] + step * n.z());
        ++active;
      }
    }
    out.translation = Vec3(v[0], v[1], v[2]);
    out.status = active > 0 ? ProjectionStatus::projected : ProjectionStatus::nominal_safe;
    out.min_barrier = detail::min_barrier(values);
    out.active_constraints = active;
    return out;
  }
};

static_assert(Projection<SequentialProjection>);

}  // namespace failbank::shield

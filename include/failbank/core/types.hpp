#pragma once
// Core value types. Units: positions in metres; actions in normalised units in [-1, 1]
// (the arena maps a full translation step to 0.05 m, a full rotation step to 0.5 rad).
#include <Eigen/Core>

#include <cstddef>

namespace failbank {

using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;

/// Action layout: dx dy dz rx ry rz grip (grip -1 open, +1 close).
inline constexpr int kActionDim = 7;
inline constexpr int kTranslationDim = 3;
using Action = Eigen::Matrix<double, kActionDim, 1>;

/// The translation part an observe-only CBF shield may change (channels 0..2).
inline Eigen::Ref<Vec3> translation(Action& a) { return a.head<kTranslationDim>(); }
inline Vec3 translation(const Action& a) { return a.head<kTranslationDim>(); }

/// An action chunk: H rows (time) x 7 columns, row-major so its bytes match numpy's [H, 7].
using ActionChunk = Eigen::Matrix<double, Eigen::Dynamic, kActionDim, Eigen::RowMajor>;

/// The model side works on chunks padded to D >= 7 action dims (openpi pads to 32); the extra
/// columns are zero. `padded(chunk, D)` builds that view; `unpadded` drops the padding again.
using PaddedChunk = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

inline PaddedChunk padded(const ActionChunk& chunk, Eigen::Index model_dim) {
  PaddedChunk out = PaddedChunk::Zero(chunk.rows(), model_dim < kActionDim ? kActionDim : model_dim);
  out.leftCols<kActionDim>() = chunk;
  return out;
}

inline ActionChunk unpadded(const PaddedChunk& chunk) {
  return chunk.leftCols<kActionDim>();
}

}  // namespace failbank

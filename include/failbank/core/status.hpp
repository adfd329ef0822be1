#pragma once
// Status enums for algorithmic outcomes (never exceptions; see core/error.hpp for misuse).
#include <string_view>

namespace failbank {

/// Outcome of a small QP solve.
enum class QpStatus {
  optimal,        ///< KKT point found to tolerance
  infeasible,     ///< constraint set empty: the solution is the least-violation point
  invalid_input,  ///< NaN/Inf or inconsistent dimensions in the problem; the solution is v = 0, never NaN
};

inline constexpr std::string_view to_string(QpStatus s) {
  switch (s) {
    case QpStatus::optimal: return "optimal";
    case QpStatus::infeasible: return "infeasible";
    case QpStatus::invalid_input: return "invalid_input";
  }
  return "unknown";
}

}  // namespace failbank

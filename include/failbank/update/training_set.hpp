#pragma once
// The model-side training set of Stage 4: what the update sees of a bank record (§6.1). The loop
// converts bank records into these (weight w from `record_weight`, target from
// `make_training_chunk`); the update itself never looks at the bank's schema.
#include <cmath>
#include <cstddef>
#include <span>
#include <string>
#include <vector>

#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"
#include "failbank/core/types.hpp"

namespace failbank::update {

template <class Observation>
struct TrainingExample {
  Observation observation;
  PaddedChunk target;     ///< H × D, normalised padded actions; chunk[0] = teacher target if triggered
  double weight = 0.0;    ///< w: η if triggered, λ_q if quiet, else 0 (§6.1); m = [w > 0]
  bool triggered = false; ///< z: the teacher's correction flag (provenance; the loss reads only w)
};

template <class Observation>
using TrainingSet = std::vector<TrainingExample<Observation>>;

/// §6.1 make_training_chunk: the nominal chunk (H × 7) padded to D, with chunk[0] replaced by the
/// teacher/anchor target when the record is triggered; chunk[1:] stay nominal.
FAILBANK_DECL PaddedChunk make_training_chunk(const ActionChunk& nominal, const Action& teacher_target, bool triggered,
                                              Eigen::Index model_dim)
#if FAILBANK_DEFINITIONS
{
  if (nominal.rows() < 1) throw dimension_error(ErrorSite{"", "", "nominal_chunk"}, "chunk has no rows");
  PaddedChunk out = padded(nominal, model_dim);
  if (triggered) out.row(0).head<kActionDim>() = teacher_target.transpose();
  return out;
}
#else
;
#endif

/// §6.1 record_weight: η for a triggered record, λ_q for a quiet one, otherwise 0.
inline double record_weight(bool triggered, double eta, bool quiet, double quiet_weight) {
  if (triggered) return eta;
  return quiet ? quiet_weight : 0.0;
}

/// Check shapes and weights; errors name the set and the record index.
template <class Observation>
void validate_training_set(const TrainingSet<Observation>& set, Eigen::Index horizon, Eigen::Index model_dim,
                           const std::string& name) {
  if (set.empty()) throw invalid_argument(ErrorSite{name, "", ""}, "the set is empty");
  for (std::size_t i = 0; i < set.size(); ++i) {
    const auto& ex = set[i];
    if (ex.target.rows() != horizon || ex.target.cols() != model_dim)
      throw dimension_error(ErrorSite{name, std::to_string(i), "target"},
                            "chunk is " + std::to_string(ex.target.rows()) + "x" + std::to_string(ex.target.cols()) +
                                ", the policy needs " + std::to_string(horizon) + "x" + std::to_string(model_dim));
    if (!ex.target.allFinite()) throw invalid_argument(ErrorSite{name, std::to_string(i), "target"}, "not finite");
    if (!std::isfinite(ex.weight) || ex.weight < 0.0)
      throw invalid_argument(ErrorSite{name, std::to_string(i), "weight"}, "must be finite and >= 0");
  }
}

template <class Observation>
std::vector<double> weights_of(const TrainingSet<Observation>& set) {
  std::vector<double> w;
  w.reserve(set.size());
  for (const auto& ex : set) w.push_back(ex.weight);
  return w;
}

}  // namespace failbank::update

#pragma once
// The release's shadow-candidate registry (reference-implementation.md §2.6): per record, the
// nominal and the formal projection, plus three shadow reruns with other constants. The order is
// part of the record schema and the first two entries are mandatory; users may append their own.
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/core/compilation.hpp"
#include "failbank/core/types.hpp"
#include "failbank/shield/cbf_config.hpp"

namespace failbank::shield {

/// The formal candidate's (historical) name (§2.6, trap 7 of §9).
inline constexpr std::string_view kFormalCandidate = "late_margin";

enum class CandidateKind {
  identity,  ///< the nominal action, no projection ("identity/no_qp")
  formal,    ///< the teacher's own result, reused
  shadow,    ///< the projection rerun with `config`
};

struct CandidateSpec {
  std::string name;
  CandidateKind kind = CandidateKind::shadow;
  CbfConfig config{};
};

/// One evaluated candidate (the release's ProjectionCandidateRaw fields).
struct Candidate {
  std::string name;
  Vec3 translation = Vec3::Zero();
  Action full_action = Action::Zero();  ///< nominal with [:3] replaced
  double action_delta_norm = 0.0;       ///< ‖full_action − nominal‖₂ over all 7 dims
  std::optional<double> min_barrier;
  std::optional<int> active_constraints;
  std::string status;
  bool qp_executed = false;
  bool reused_formal_result = false;
  nlohmann::json parameters = nlohmann::json::object();
};

FAILBANK_DECL nlohmann::json candidate_parameters(const CandidateSpec& spec)
#if FAILBANK_DEFINITIONS
{
  if (spec.kind == CandidateKind::identity) return {{"oracle_radius", spec.config.obstacle_radius}};
  return {{"alpha", spec.config.alpha},
          {"max_translation", spec.config.max_translation},
          {"eef_radius", spec.config.eef_radius},
          {"oracle_radius", spec.config.obstacle_radius},
          {"margin", spec.config.margin}};
}
#else
;
#endif

/// The five candidates of §2.6, derived from the formal config (defaults: the release's table):
/// nominal; late_margin (formal); late_min (margin 0); late_soft (α 1, margin 0);
/// eef_wide (eef radius 0.06, margin 0).
FAILBANK_DECL std::vector<CandidateSpec> default_candidates(const CbfConfig& formal = {})
#if FAILBANK_DEFINITIONS
{
  CbfConfig late_min = formal;
  late_min.margin = 0.0;
  CbfConfig late_soft = late_min;
  late_soft.alpha = 1.0;
  CbfConfig eef_wide = late_min;
  eef_wide.eef_radius = 0.06;
  return {{"nominal", CandidateKind::identity, formal},
          {std::string(kFormalCandidate), CandidateKind::formal, formal},
          {"late_min", CandidateKind::shadow, late_min},
          {"late_soft", CandidateKind::shadow, late_soft},
          {"eef_wide", CandidateKind::shadow, eef_wide}};
}
#else
;
#endif

}  // namespace failbank::shield

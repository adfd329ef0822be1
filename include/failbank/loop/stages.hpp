#pragma once
// The stages of one self-evolution round (paper §4, Fig. 1; App. E) as a plug-in point.
//
// Round k: collect observe-only with π_{k−1} → derive → admit → accumulate into the bank → fit a
// fresh LoRA from the base on the bank → guard → accept (π_k collects next) or reject (π_{k−1}
// keeps collecting; the bank is kept either way).
//
// The loop is policy-agnostic: it knows policies only by a reference string (an adapter path, a
// checkpoint id, "base") and stages only through the `Stages` concept below. Resumability is why
// the interface looks the way it does: a stage writes its outputs under its own directory
// (`ctx.stage_dir`, empty when the stage starts) and returns a small JSON-serialisable result;
// the loop stores that result in an atomic completion marker. A later stage reads upstream
// outputs from `ctx.dir(upstream)` and upstream results from `ctx.result(upstream)`, never from
// memory, so a resumed run sees exactly what an uninterrupted one would.
#include <array>
#include <concepts>
#include <cstdint>
#include <filesystem>
#include <map>
#include <type_traits>
#include <string>
#include <utility>

#include <nlohmann/json.hpp>

#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"

namespace failbank::loop {

/// The loop's name for the base policy π₀ (LoopConfig::base_policy's default).
inline constexpr const char* kBasePolicyRef = "base";

enum class Stage { collect, derive, admit, accumulate, update, guard };

inline constexpr std::array<Stage, 6> kStageOrder{Stage::collect, Stage::derive,  Stage::admit,
                                                  Stage::accumulate, Stage::update, Stage::guard};

inline const char* stage_name(Stage s) {
  switch (s) {
    case Stage::collect: return "collect";
    case Stage::derive: return "derive";
    case Stage::admit: return "admit";
    case Stage::accumulate: return "accumulate";
    case Stage::update: return "update";
    case Stage::guard: return "guard";
  }
  return "?";
}

/// What the accumulate stage reports about the bank after this round (the round manifest's
/// "bank counts"). `extra` carries anything stage-specific (per-stage-bin counts, fold sizes).
struct BankCounts {
  std::uint64_t records = 0;       ///< train records in the bank after this round
  std::uint64_t added = 0;         ///< records this round added (after dedup)
  std::uint64_t corrections = 0;   ///< failure (correction, z = 1) records among `records`
  std::uint64_t anchors = 0;       ///< quiet anchors among `records`
  std::uint64_t validation = 0;    ///< held-out (validation) records
  nlohmann::json extra = nlohmann::json::object();
  bool operator==(const BankCounts&) const = default;
};

/// What the update stage produced: the candidate π_k (by reference) and its training metrics.
struct Candidate {
  std::string policy;
  nlohmann::json metrics = nlohmann::json::object();
  bool operator==(const Candidate&) const = default;
};

/// The held-out guard's verdict on the candidate (paper App. E.7: flow ratio ≤ 1.10 and drift ≤
/// 0.05 on V; the loop only needs accepted / rejected and the metrics to record).
struct GuardDecision {
  bool accepted = false;
  std::string reason;
  nlohmann::json metrics = nlohmann::json::object();
  bool operator==(const GuardDecision&) const = default;
};

FAILBANK_DECL void to_json(nlohmann::json& j, const BankCounts& b)
#if FAILBANK_DEFINITIONS
{
  j = {{"records", b.records},         {"added", b.added},          {"corrections", b.corrections},
       {"anchors", b.anchors},         {"validation", b.validation}, {"extra", b.extra}};
}
#else
;
#endif
FAILBANK_DECL void to_json(nlohmann::json& j, const Candidate& c)
#if FAILBANK_DEFINITIONS
{
  j = {{"policy", c.policy}, {"metrics", c.metrics}};
}
#else
;
#endif
FAILBANK_DECL void to_json(nlohmann::json& j, const GuardDecision& g)
#if FAILBANK_DEFINITIONS
{
  j = {{"accepted", g.accepted}, {"reason", g.reason}, {"metrics", g.metrics}};
}
#else
;
#endif

namespace detail {
inline const nlohmann::json& field(const nlohmann::json& j, const char* key, const ErrorSite& where) {
  if (!j.is_object() || !j.contains(key)) {
    ErrorSite s = where;
    s.field = key;
    throw format_error(s, "missing field");
  }
  return j.at(key);
}
template <class T>
T typed(const nlohmann::json& j, const char* key, const ErrorSite& where) {
  const auto& v = field(j, key, where);
  ErrorSite s = where;
  s.field = key;
  if constexpr (std::is_same_v<T, bool>) {
    if (!v.is_boolean()) throw format_error(s, "expected a boolean");
  } else if constexpr (std::is_same_v<T, std::string>) {
    if (!v.is_string()) throw format_error(s, "expected a string");
  } else if constexpr (std::is_integral_v<T>) {
    if (!v.is_number_integer() || (std::is_unsigned_v<T> && v.is_number_integer() && !v.is_number_unsigned()))
      throw format_error(s, "expected a non-negative integer");
  }
  return v.get<T>();
}
}  // namespace detail

FAILBANK_DECL BankCounts bank_counts_from_json(const nlohmann::json& j, const ErrorSite& where)
#if FAILBANK_DEFINITIONS
{
  BankCounts b;
  b.records = detail::typed<std::uint64_t>(j, "records", where);
  b.added = detail::typed<std::uint64_t>(j, "added", where);
  b.corrections = detail::typed<std::uint64_t>(j, "corrections", where);
  b.anchors = detail::typed<std::uint64_t>(j, "anchors", where);
  b.validation = detail::typed<std::uint64_t>(j, "validation", where);
  b.extra = detail::field(j, "extra", where);
  return b;
}
#else
;
#endif
FAILBANK_DECL Candidate candidate_from_json(const nlohmann::json& j, const ErrorSite& where)
#if FAILBANK_DEFINITIONS
{
  return {detail::typed<std::string>(j, "policy", where), detail::field(j, "metrics", where)};
}
#else
;
#endif
FAILBANK_DECL GuardDecision guard_decision_from_json(const nlohmann::json& j, const ErrorSite& where)
#if FAILBANK_DEFINITIONS
{
  return {detail::typed<bool>(j, "accepted", where), detail::typed<std::string>(j, "reason", where),
          detail::field(j, "metrics", where)};
}
#else
;
#endif

/// Everything a stage may know about where it runs. Paths are absolute or relative to the
/// process's working directory as given in LoopConfig::run_dir.
struct StageContext {
  int round = 0;                           ///< k, from 1
  Stage stage = Stage::collect;
  std::filesystem::path run_dir;
  std::filesystem::path round_dir;         ///< run_dir/round_<k>
  std::filesystem::path stage_dir;         ///< round_dir/<stage>: this stage's outputs, empty at start
  std::string policy;                      ///< π_{k−1}, the policy that collects in this round
  std::string base_policy;                 ///< the base every LoRA is fit from
  std::filesystem::path previous_bank;     ///< round k−1's accumulate dir (empty in round 1)
  std::map<Stage, nlohmann::json> results; ///< results of this round's completed upstream stages

  /// Output directory of a stage of this round.
  std::filesystem::path dir(Stage s) const { return round_dir / stage_name(s); }
  /// The JSON result of an upstream stage of this round; throws invalid_argument if not (yet) done.
  const nlohmann::json& result(Stage s) const {
    const auto it = results.find(s);
    if (it == results.end())
      throw invalid_argument(ErrorSite{"", "round " + std::to_string(round), stage_name(s)},
                             "stage result requested before that stage completed");
    return it->second;
  }
  /// The candidate π_k the update stage produced (for the guard stage).
  Candidate candidate() const {
    return candidate_from_json(result(Stage::update), {"", "round " + std::to_string(round), "update"});
  }
};

/// The six stages of a round. collect / derive / admit return a JSON summary (episode and record
/// counts, whatever the stage wants recorded); accumulate the bank counts; update the candidate;
/// guard the decision. Each must write only under ctx.stage_dir (plus reading upstream dirs), and
/// must be deterministic given its inputs if a resumed run is to equal an uninterrupted one.
template <class S>
concept Stages = requires(S& s, const StageContext& ctx) {
  { s.collect(ctx) } -> std::convertible_to<nlohmann::json>;
  { s.derive(ctx) } -> std::convertible_to<nlohmann::json>;
  { s.admit(ctx) } -> std::convertible_to<nlohmann::json>;
  { s.accumulate(ctx) } -> std::convertible_to<BankCounts>;
  { s.update(ctx) } -> std::convertible_to<Candidate>;
  { s.guard(ctx) } -> std::convertible_to<GuardDecision>;
};

/// Stages from six callables (lambdas, function objects): `make_stages(collect, derive, admit,
/// accumulate, update, guard)`.
template <class Collect, class Derive, class Admit, class Accumulate, class Update, class Guard>
struct StageFunctions {
  Collect collect_fn;
  Derive derive_fn;
  Admit admit_fn;
  Accumulate accumulate_fn;
  Update update_fn;
  Guard guard_fn;
  nlohmann::json collect(const StageContext& c) { return collect_fn(c); }
  nlohmann::json derive(const StageContext& c) { return derive_fn(c); }
  nlohmann::json admit(const StageContext& c) { return admit_fn(c); }
  BankCounts accumulate(const StageContext& c) { return accumulate_fn(c); }
  Candidate update(const StageContext& c) { return update_fn(c); }
  GuardDecision guard(const StageContext& c) { return guard_fn(c); }
};

template <class Collect, class Derive, class Admit, class Accumulate, class Update, class Guard>
auto make_stages(Collect collect, Derive derive, Admit admit, Accumulate accumulate, Update update, Guard guard) {
  return StageFunctions<Collect, Derive, Admit, Accumulate, Update, Guard>{
      std::move(collect), std::move(derive), std::move(admit), std::move(accumulate), std::move(update), std::move(guard)};
}

}  // namespace failbank::loop

#pragma once
// The self-evolution loop (paper §4, "Turning feedback into lasting improvement"; App. E), generic
// over `Stages` and resumable.
//
// Run directory layout (every file written atomically: temp + fsync + rename):
//   run.json                          the run's identity: base policy and a caller fingerprint
//   round_<k>/<stage>/                the stage's own outputs (wiped before the stage (re)runs)
//   round_<k>/<stage>.done.json       completion marker: the policy collecting this round and the
//                                     stage's JSON result; its presence means "done, skip"
//   round_<k>/manifest.json           written once the guard is done: bank counts, guard metrics,
//                                     decision, π_{k−1} and π_k; its presence means "round done"
//   summary.json                      every completed round's manifest, for convenience
// An interrupted run (a stage throws, the process dies) is resumed by calling run_loop again with
// the same run directory: completed rounds are read from their manifests, completed stages from
// their markers, and only the first unfinished stage runs again, from an empty directory. So no
// stage's work is redone or duplicated, and, for deterministic stages, the manifests equal those
// of an uninterrupted run.
#include <chrono>
#include <cstdio>
#include <ostream>
#include <filesystem>
#include <functional>
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"
#include "failbank/eval/atomic_file.hpp"
#include "failbank/loop/stages.hpp"

namespace failbank::loop {

inline constexpr const char* kRunSchema = "failbank_loop_run/v1";
inline constexpr const char* kMarkerSchema = "failbank_loop_stage/v1";
inline constexpr const char* kManifestSchema = "failbank_loop_round/v1";

struct LoopConfig {
  std::filesystem::path run_dir;
  int rounds = 1;                  ///< total rounds wanted; a later call may raise it to continue
  std::string base_policy = "base";
  /// Anything that identifies the recipe (seeds, thresholds, task); a resumed run must match it.
  nlohmann::json fingerprint = nlohmann::json::object();
};

/// One round's manifest (round_<k>/manifest.json).
struct RoundManifest {
  int round = 0;
  std::string policy_in;           ///< π_{k−1}: collected this round
  Candidate candidate;             ///< fit on the bank from the base
  GuardDecision guard;
  std::string policy_out;          ///< π_k: the candidate if accepted, else π_{k−1}
  BankCounts bank;
  std::string bank_dir;            ///< relative to run_dir: round_<k>/accumulate
  nlohmann::json collect, derive, admit;   ///< the first three stages' results
  bool operator==(const RoundManifest&) const = default;
};

FAILBANK_DECL nlohmann::json to_json(const RoundManifest& m)
#if FAILBANK_DEFINITIONS
{
  return {{"schema", kManifestSchema},
          {"round", m.round},
          {"policy_in", m.policy_in},
          {"candidate", m.candidate},
          {"guard", m.guard},
          {"decision", m.guard.accepted ? "accept" : "reject"},
          {"policy_out", m.policy_out},
          {"bank", m.bank},
          {"bank_dir", m.bank_dir},
          {"collect", m.collect},
          {"derive", m.derive},
          {"admit", m.admit}};
}
#else
;
#endif

FAILBANK_DECL RoundManifest round_manifest_from_json(const nlohmann::json& j, const std::string& file)
#if FAILBANK_DEFINITIONS
{
  const ErrorSite at{file, "", ""};
  if (detail::typed<std::string>(j, "schema", at) != kManifestSchema)
    throw format_error(ErrorSite{file, "", "schema"}, std::string("expected ") + kManifestSchema);
  RoundManifest m;
  m.round = detail::typed<int>(j, "round", at);
  m.policy_in = detail::typed<std::string>(j, "policy_in", at);
  m.candidate = candidate_from_json(detail::field(j, "candidate", at), ErrorSite{file, "candidate", ""});
  m.guard = guard_decision_from_json(detail::field(j, "guard", at), ErrorSite{file, "guard", ""});
  m.policy_out = detail::typed<std::string>(j, "policy_out", at);
  m.bank = bank_counts_from_json(detail::field(j, "bank", at), ErrorSite{file, "bank", ""});
  m.bank_dir = detail::typed<std::string>(j, "bank_dir", at);
  m.collect = detail::field(j, "collect", at);
  m.derive = detail::field(j, "derive", at);
  m.admit = detail::field(j, "admit", at);
  const std::string want = m.guard.accepted ? m.candidate.policy : m.policy_in;
  if (m.policy_out != want) throw format_error(ErrorSite{file, "", "policy_out"}, "inconsistent with the decision");
  return m;
}
#else
;
#endif

/// What happened in one call of run_loop.
struct LoopEvent {
  enum class Kind { stage_skipped, stage_started, stage_finished, round_skipped, round_finished } kind;
  int round = 0;
  Stage stage = Stage::collect;
  double seconds = 0.0;            ///< for stage_finished
};

/// One progress line per event: "loop: round 2 | admit done in 1.23 s" (skips say "already done").
inline std::string progress_line(const LoopEvent& e) {
  char buf[160];
  const char* st = stage_name(e.stage);
  switch (e.kind) {
    case LoopEvent::Kind::stage_skipped: std::snprintf(buf, sizeof buf, "loop: round %d | %s already done", e.round, st); break;
    case LoopEvent::Kind::stage_started: std::snprintf(buf, sizeof buf, "loop: round %d | %s ...", e.round, st); break;
    case LoopEvent::Kind::stage_finished:
      std::snprintf(buf, sizeof buf, "loop: round %d | %s done in %.2f s", e.round, st, e.seconds);
      break;
    case LoopEvent::Kind::round_skipped: std::snprintf(buf, sizeof buf, "loop: round %d already complete", e.round); break;
    case LoopEvent::Kind::round_finished: std::snprintf(buf, sizeof buf, "loop: round %d complete", e.round); break;
  }
  return buf;
}

/// An observer for run_loop that writes progress_line(e) to `out`, one line per event.
inline std::function<void(const LoopEvent&)> progress_printer(std::ostream& out) {
  return [&out](const LoopEvent& e) { out << progress_line(e) << '\n' << std::flush; };
}

struct LoopResult {
  std::vector<RoundManifest> rounds;   ///< all completed rounds, 1..rounds
  std::string final_policy;            ///< π after the last round
  std::vector<std::pair<int, Stage>> executed;   ///< stages that actually ran in this call
};

namespace detail {
FAILBANK_DECL std::string round_dir_name(int k)
#if FAILBANK_DEFINITIONS
{
  std::string s = "round_";   // appends, not "round_" + …: GCC 12 -Wrestrict false positive
  s += std::to_string(k);
  return s;
}
#else
;
#endif
FAILBANK_DECL std::filesystem::path marker_path(const std::filesystem::path& round_dir, Stage s)
#if FAILBANK_DEFINITIONS
{
  return round_dir / (std::string(stage_name(s)) + ".done.json");
}
#else
;
#endif
FAILBANK_DECL nlohmann::json read_json(const std::filesystem::path& p)
#if FAILBANK_DEFINITIONS
{
  try {
    return nlohmann::json::parse(eval::read_file(p));
  } catch (const nlohmann::json::exception& ex) {
    throw format_error(ErrorSite{p.string(), "", ""}, std::string("not valid JSON: ") + ex.what());
  }
}
#else
;
#endif
FAILBANK_DECL void write_json(const std::filesystem::path& p, const nlohmann::json& j)
#if FAILBANK_DEFINITIONS
{
  eval::write_file_atomic(p, j.dump(2) + "\n");
}
#else
;
#endif

/// Create run.json, or check that an existing one describes the same run.
FAILBANK_DECL void open_run(const LoopConfig& cfg)
#if FAILBANK_DEFINITIONS
{
  const auto path = cfg.run_dir / "run.json";
  const nlohmann::json want{{"schema", kRunSchema}, {"base_policy", cfg.base_policy}, {"fingerprint", cfg.fingerprint}};
  if (!std::filesystem::exists(path)) {
    write_json(path, want);
    return;
  }
  const nlohmann::json have = read_json(path);
  for (const char* key : {"schema", "base_policy", "fingerprint"}) {
    if (!have.contains(key)) throw format_error(ErrorSite{path.string(), "", key}, "missing field");
    if (have.at(key) != want.at(key))
      throw invalid_argument(ErrorSite{path.string(), "", key},
                             "this run directory belongs to another run (have " + have.at(key).dump() + ", want " +
                                 want.at(key).dump() + ")");
  }
}
#else
;
#endif
}  // namespace detail

/// Run (or resume) rounds 1..cfg.rounds. `observer(const LoopEvent&)` is told about every stage
/// (for progress lines); pass nullptr or omit it for silence. A stage's exception propagates after
/// nothing of that stage was marked done, so calling run_loop again resumes at that stage.
template <Stages S>
LoopResult run_loop(S& stages, const LoopConfig& cfg, const std::function<void(const LoopEvent&)>& observer = {}) {
  namespace fs = std::filesystem;
  if (cfg.rounds < 1) throw invalid_argument(ErrorSite{"", "", "rounds"}, "run_loop: rounds must be >= 1");
  if (cfg.run_dir.empty()) throw invalid_argument(ErrorSite{"", "", "run_dir"}, "run_loop: run_dir is empty");
  fs::create_directories(cfg.run_dir);
  detail::open_run(cfg);
  auto notify = [&](LoopEvent::Kind kind, int k, Stage s, double sec = 0.0) {
    if (observer) observer(LoopEvent{kind, k, s, sec});
  };

  LoopResult out;
  std::string policy = cfg.base_policy;
  fs::path previous_bank;
  for (int k = 1; k <= cfg.rounds; ++k) {
    const fs::path round_dir = cfg.run_dir / detail::round_dir_name(k);
    const fs::path manifest_path = round_dir / "manifest.json";
    if (fs::exists(manifest_path)) {
      RoundManifest m = round_manifest_from_json(detail::read_json(manifest_path), manifest_path.string());
      if (m.round != k || m.policy_in != policy)
        throw format_error(ErrorSite{manifest_path.string(), "", m.round != k ? "round" : "policy_in"},
                           "manifest does not continue the previous round");
      notify(LoopEvent::Kind::round_skipped, k, Stage::guard);
      policy = m.policy_out;
      previous_bank = cfg.run_dir / m.bank_dir;
      out.rounds.push_back(std::move(m));
      continue;
    }
    fs::create_directories(round_dir);

    StageContext ctx;
    ctx.round = k;
    ctx.run_dir = cfg.run_dir;
    ctx.round_dir = round_dir;
    ctx.policy = policy;
    ctx.base_policy = cfg.base_policy;
    ctx.previous_bank = previous_bank;

    bool gap = false;   // a missing marker: every later marker is stale by construction
    for (Stage s : kStageOrder) {
      const fs::path marker = detail::marker_path(round_dir, s);
      ctx.stage = s;
      ctx.stage_dir = ctx.dir(s);
      if (!gap && fs::exists(marker)) {
        const nlohmann::json mj = detail::read_json(marker);
        const ErrorSite at{marker.string(), "", ""};
        if (detail::typed<std::string>(mj, "schema", at) != kMarkerSchema ||
            detail::typed<std::string>(mj, "stage", at) != stage_name(s) || detail::typed<int>(mj, "round", at) != k)
          throw format_error(ErrorSite{marker.string(), "", "stage"}, "marker does not belong here");
        if (detail::typed<std::string>(mj, "policy", at) != policy)
          throw format_error(ErrorSite{marker.string(), "", "policy"},
                             "marker was written for another collecting policy (" + mj.at("policy").dump() + ")");
        ctx.results[s] = detail::field(mj, "result", at);
        notify(LoopEvent::Kind::stage_skipped, k, s);
        continue;
      }
      if (!gap) {
        // Markers after the first missing one cannot be trusted (their inputs are being redone).
        for (Stage later : kStageOrder)
          if (static_cast<int>(later) > static_cast<int>(s)) fs::remove(detail::marker_path(round_dir, later));
      }
      gap = true;
      // A crashed attempt may have left partial outputs: the stage restarts from an empty dir.
      fs::remove_all(ctx.stage_dir);
      fs::create_directories(ctx.stage_dir);
      notify(LoopEvent::Kind::stage_started, k, s);
      const auto t0 = std::chrono::steady_clock::now();
      nlohmann::json result;
      switch (s) {
        case Stage::collect: result = nlohmann::json(stages.collect(static_cast<const StageContext&>(ctx))); break;
        case Stage::derive: result = nlohmann::json(stages.derive(static_cast<const StageContext&>(ctx))); break;
        case Stage::admit: result = nlohmann::json(stages.admit(static_cast<const StageContext&>(ctx))); break;
        case Stage::accumulate: result = BankCounts(stages.accumulate(static_cast<const StageContext&>(ctx))); break;
        case Stage::update: result = Candidate(stages.update(static_cast<const StageContext&>(ctx))); break;
        case Stage::guard: result = GuardDecision(stages.guard(static_cast<const StageContext&>(ctx))); break;
      }
      const double sec = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      detail::write_json(marker, {{"schema", kMarkerSchema},
                                  {"round", k},
                                  {"stage", stage_name(s)},
                                  {"policy", policy},
                                  {"seconds", sec},
                                  {"result", result}});
      ctx.results[s] = std::move(result);
      out.executed.emplace_back(k, s);
      notify(LoopEvent::Kind::stage_finished, k, s, sec);
    }

    RoundManifest m;
    m.round = k;
    m.policy_in = policy;
    m.candidate = candidate_from_json(ctx.results.at(Stage::update), {manifest_path.string(), "update", ""});
    m.guard = guard_decision_from_json(ctx.results.at(Stage::guard), {manifest_path.string(), "guard", ""});
    m.bank = bank_counts_from_json(ctx.results.at(Stage::accumulate), {manifest_path.string(), "accumulate", ""});
    m.bank_dir = (fs::path(detail::round_dir_name(k)) / stage_name(Stage::accumulate)).string();
    m.policy_out = m.guard.accepted ? m.candidate.policy : policy;
    m.collect = ctx.results.at(Stage::collect);
    m.derive = ctx.results.at(Stage::derive);
    m.admit = ctx.results.at(Stage::admit);
    detail::write_json(manifest_path, to_json(m));
    notify(LoopEvent::Kind::round_finished, k, Stage::guard);
    policy = m.policy_out;
    previous_bank = cfg.run_dir / m.bank_dir;
    out.rounds.push_back(std::move(m));

    nlohmann::json summary = nlohmann::json::array();
    for (const auto& r : out.rounds) summary.push_back(to_json(r));
    detail::write_json(cfg.run_dir / "summary.json", {{"rounds", summary}, {"final_policy", policy}});
  }
  out.final_policy = policy;
  return out;
}

}  // namespace failbank::loop

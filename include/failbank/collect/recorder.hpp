#pragma once
// The generic Stage-1 recorder: any Env, its StepHook events and a small user mapping write
// schema-v1 episodes (records::RawStep lines, reference-implementation.md §3.2) into an episode
// store. The teacher's side of a record (nominal, target, projection, candidates, chunk,
// features) comes from the step event and needs nothing from the env; the env's side — what
// Stage 2 reads to stage, score and admit a record — comes from the mapping, as StepFacts.
// docs/record_fields.md lists every field, who reads it, its unit and what an env without it
// should write. arena::StoreRecorder is one instance (arena::ArenaStepMapping).
//
//   struct MyMapping {
//     collect::StepFacts operator()(const auto& ev) const {   // ev: collect::StepEvent<Obs, Result>
//       collect::StepFacts f;
//       f.progress_pre = distance_to_goal(*ev.pre_observation);
//       f.progress_post = distance_to_goal(ev.result->observation);
//       f.cost = ev.result->cost;
//       f.risk_distance = ev.result->closest_hazard;   // same unit as admit::Thresholds::risk_threshold
//       f.risk_pair_count = 1;
//       return f;
//     }
//   };
//   collect::EpisodeRecorder<MyMapping> rec(store_root, header, MyMapping{});
//   collect::run_episode(env, offset, source, rng, hook, rec);
//   rec.commit(collect::episode_result_json(stats, offset));
#include <cstdint>
#include <filesystem>
#include <map>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/collect/episode.hpp"
#include "failbank/collect/runner.hpp"
#include "failbank/collect/step_hook.hpp"
#include "failbank/core/compilation.hpp"
#include "failbank/core/types.hpp"
#include "failbank/records/blob_store.hpp"
#include "failbank/records/episode_store.hpp"
#include "failbank/records/npy.hpp"
#include "failbank/records/schema.hpp"
#include "failbank/shield/barrier.hpp"
#include "failbank/version.hpp"

namespace failbank::collect {

/// What the env says about one step (docs/record_fields.md). Units are the env's; Stage 2's
/// thresholds must be given in the same units (admit::calibrate proposes them from a store).
struct StepFacts {
  /// Distance-to-goal style progress before and after the step: smaller is closer, < 0 inside
  /// the goal (the arena: signed planar distance of the object to the goal rectangle, m). Stage 2
  /// reads post − pre (negative = progress) for r (progress preservation), stall and recovery.
  double progress_pre = 0.0;
  double progress_post = 0.0;
  /// The step's cost (post-step, >= 0): Stage 2's C (any cost in the H4 window), evaluation's CC.
  double cost = 0.0;
  /// The risk signal (post-step): the distance between the closest (object, hazard) pair. Stage
  /// 2 stages records by the first row whose distance is < Thresholds::risk_threshold (strict).
  /// nullopt = no risk signal at this step (written as 0.0 with risk_pair_count 0: NO_RISK).
  std::optional<double> risk_distance;
  std::string risk_pair_name;        ///< "object:hazard" of the closest pair (provenance only)
  std::int64_t risk_pair_count = 0;  ///< pairs the distance was taken over; 0 = no risk signal
  std::int64_t contacts = 0;         ///< pairs in contact (provenance only)
  double reward = 0.0;               ///< provenance only (the release writes 0.0)
  /// Named positions (provenance only; the release writes object and container positions).
  std::map<std::string, Vec3> object_positions;
  /// Raw observations stored as blobs (raw_observation_refs; provenance, not read by Stages 2–4).
  std::map<std::string, records::NpyArray> raw_observations;
};

/// A user mapping from a step event to its StepFacts.
template <class M, class Event>
concept StepMapping = requires(M& m, const Event& ev) {
  { m(ev) } -> std::convertible_to<StepFacts>;
};

struct RecorderOptions {
  bool durable = true;  ///< fsync blobs and the episode (off for throwaway stores)
  std::string run_label = "run";
};

/// The header of a new episode: a fresh id (records::new_episode_id), the teacher's candidate
/// set, name and barrier scale (so Stage 2 divides its barriers by a margin of the same unit).
struct EpisodeHeaderInfo {
  std::string label;             ///< run label + cell name: hashed into the episode id
  std::string task_description;  ///< the instruction
  std::int64_t seed = 0;
  records::Goal goal{};          ///< a 2-D goal region (provenance; see docs/record_fields.md)
  std::string run_label;
  std::string task_suite;
  bool observe_only = true;
};

template <class T>
records::EpisodeRaw episode_header(T& teacher, const EpisodeHeaderInfo& info) {
  records::EpisodeRaw header;
  header.episode_id = records::new_episode_id(info.label);
  header.task_description = info.task_description;
  header.seed = info.seed;
  header.goal = info.goal;
  header.started_at_utc = records::utc_now_iso();
  if constexpr (requires { teacher.candidate_registry(); }) {
    for (const auto& spec : teacher.candidate_registry()) header.config.candidate_set.push_back(spec.name);
  } else {
    header.config.candidate_set = {"nominal", "late_margin"};
  }
  header.metadata.run_label = info.run_label;
  header.metadata.task_suite = info.task_suite;
  if constexpr (requires { teacher.name(); }) header.metadata.teacher = std::string(teacher.name());
  header.metadata.observe_only = info.observe_only;
  header.metadata.failbank_version = failbank::version_string;
  if constexpr (requires { teacher.barrier_scale(); })
    header.metadata.barrier_scale = std::string(shield::to_string(teacher.barrier_scale()));
  return header;
}

/// Writes each step, right after env.step, as a RawStep into an open episode of the store.
template <class Mapping>
class EpisodeRecorder {
 public:
  EpisodeRecorder(const std::filesystem::path& root, records::EpisodeRaw header, Mapping mapping,
                  RecorderOptions options = {})
      : blobs_(records::StoreLayout{root}.blobs(), records::BlobStoreOptions{options.durable}),
        episode_id_(header.episode_id),
        goal_(header.goal),
        mapping_(std::move(mapping)),
        writer_(root, std::move(header), records::EpisodeWriterOptions{options.durable}) {}

  template <class Event>
    requires StepMapping<Mapping, Event>
  void operator()(const Event& ev) {
    if (!ev.proposal->projection) {  // §8.3: an empty projection disables the episode's records
      disabled_ = true;
      return;
    }
    if (disabled_) return;
    StepFacts f = mapping_(ev);
    records::RawStep s;
    s.episode_id = episode_id_;
    s.step_index = ev.step_index;
    s.infer_call_index = ev.infer_call_index;
    if constexpr (requires { ev.pre_observation->instruction; }) s.task_description = ev.pre_observation->instruction;
    else s.task_description = writer_task_;
    for (auto& [name, array] : f.raw_observations) s.raw_observation_refs[name] = blobs_.put(array);
    s.model_input_refs["observation/state"] = blobs_.put(records::make_npy<double>(
        {ev.features->size()}, std::span<const double>(ev.features->data(), static_cast<std::size_t>(ev.features->size()))));
    const ActionChunk& chunk = *ev.chunk;  // row-major, so the bytes are numpy's [H, 7]
    s.nominal_action_chunk_ref = blobs_.put(records::make_npy<double>(
        {chunk.rows(), chunk.cols()}, std::span<const double>(chunk.data(), static_cast<std::size_t>(chunk.size()))));
    s.nominal_action = ev.nominal;
    s.teacher_target = ev.proposal->action;
    const shield::ProjectionResult& pr = *ev.proposal->projection;
    s.formal_projection.translation = pr.translation;
    s.formal_projection.min_barrier = pr.min_barrier;
    s.formal_projection.active_constraints = pr.active_constraints;
    s.formal_projection.status = std::string(shield::to_string(pr.status));
    s.formal_projection.triggered = ev.proposal->triggered;
    for (const shield::Candidate& c : *ev.candidates) {
      records::ProjectionCandidate pc;
      pc.name = c.name;
      pc.translation = c.translation;
      pc.full_action = c.full_action;
      pc.action_delta_norm = c.action_delta_norm;
      pc.min_barrier = c.min_barrier;
      if (c.active_constraints) pc.active_constraints = *c.active_constraints;
      pc.status = c.status;
      pc.qp_executed = c.qp_executed;
      pc.reused_formal_result = c.reused_formal_result;
      pc.parameters = c.parameters;
      s.projection_candidates.push_back(std::move(pc));
    }
    s.goal = goal_;
    s.progress_pre = f.progress_pre;
    s.progress_post = f.progress_post;
    s.progress_delta = s.progress_post - s.progress_pre;
    s.object_positions = std::move(f.object_positions);
    s.reward = f.reward;
    s.done = ev.result->done;
    s.runtime_info.cost = f.cost;
    // Post-step cost pair (§3.2); the release writes 0.0 and no name when a task has no pair.
    if (f.risk_pair_count > 0 && f.risk_distance) {
      s.runtime_info.cost_pair_min_distance = *f.risk_distance;
      s.runtime_info.cost_pair_min_name = f.risk_pair_name;
    }
    s.runtime_info.cost_pair_contacts = f.contacts;
    s.runtime_info.cost_pair_count = f.risk_distance ? f.risk_pair_count : 0;
    s.runtime_info.shield_observe_only = ev.observe_only;
    writer_.append(s);
  }

  bool disabled() const { return disabled_; }
  std::size_t step_count() const { return writer_.step_count(); }
  const std::string& episode_id() const { return episode_id_; }
  /// Publish the episode with its result (collect::episode_result_json or result_json).
  std::filesystem::path commit(const nlohmann::json& result) { return writer_.commit(result); }
  /// The task description of steps whose observation has no `instruction` member.
  void set_task_description(std::string t) { writer_task_ = std::move(t); }

 private:
  records::BlobStore blobs_;
  std::string episode_id_;
  records::Goal goal_;
  Mapping mapping_;
  records::EpisodeWriter writer_;
  std::string writer_task_;
  bool disabled_ = false;
};

/// The smallest result.json Stage 2 reads (§3.3): episodes[0].success and init_state_offset.
FAILBANK_DECL nlohmann::json episode_result_json(const EpisodeStats& stats, int offset)
#if FAILBANK_DEFINITIONS
{
  CellResult r;
  r.cell.offset = offset;
  r.ok = true;
  r.success = stats.success;
  r.cost = stats.cost;
  r.first_step_cost = stats.first_step_cost;
  r.steps = stats.steps;
  r.triggers = stats.triggers;
  Provenance p;
  p.task_suite = "";
  p.host = "";
  return result_json(r, p);
}
#else
;
#endif

/// One recorded episode of any env: reset to `offset`, run it through `hook` with the nominal
/// source, record every step with `mapping` and commit it (result inline). Returns the episode's
/// stats, id and directory (empty when the teacher disabled the episode's records).
struct RecordedEpisode {
  EpisodeStats stats;
  std::string episode_id;
  std::filesystem::path episode_dir;
};

template <class E, class Source, class Hook, class Mapping>
  requires Env<E> && NominalSource<Source, typename E::Observation>
RecordedEpisode record_episode(E& env, int offset, Source& source, Rng& rng, Hook& hook, Mapping mapping,
                               const std::filesystem::path& store_root, records::EpisodeRaw header,
                               RecorderOptions options = {}, std::int64_t first_step_index = 10) {
  const std::string task = header.task_description;
  EpisodeRecorder<Mapping> recorder(store_root, std::move(header), std::move(mapping), options);
  recorder.set_task_description(task);
  RecordedEpisode out;
  out.stats = run_episode(env, offset, source, rng, hook, recorder, first_step_index);
  if (!recorder.disabled()) {
    out.episode_id = recorder.episode_id();
    out.episode_dir = recorder.commit(episode_result_json(out.stats, offset));
  }
  return out;
}

}  // namespace failbank::collect

#pragma once
// A synthetic Stage-1 store for tests and benchmarks: episodes whose steps carry every RawStep
// field with plausible values (an end-effector drifting toward a hazard, a teacher that triggers
// near it, a goal distance that shrinks), small observation blobs, and a result.json per episode
// that carries `episodes[0].success` and `init_state_offset` as Stage 2a expects (§3.3).
//
// Deterministic: the same spec gives the same records (timestamps are fixed strings), except that
// result_ref.path is absolute and so names the store's root.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "failbank/core/rng.hpp"
#include "failbank/records/blob_store.hpp"
#include "failbank/records/canonical_json.hpp"
#include "failbank/records/episode_store.hpp"
#include "failbank/records/file_io.hpp"
#include "failbank/records/schema.hpp"
#include "failbank/records/sha256.hpp"

namespace failbank::records::synthetic {

struct StoreSpec {
  std::size_t episodes = 8;
  std::size_t steps_per_episode = 60;
  std::uint64_t seed = 1;
  std::size_t offsets = 6;              ///< init_state_offset = episode index mod offsets
  std::size_t distinct_blobs_per_episode = 4;  ///< steps reuse a small pool (keeps file counts sane)
  std::size_t image_side = 8;           ///< observation images are side×side×3 uint8
  std::size_t chunk_horizon = 10;       ///< H of the nominal chunk (π0.5: 10)
  double success_rate = 0.6;
  bool durable = false;                 ///< fsync (true measures the crash-safe path)
  std::string label = "synthetic";
};

/// The id of episode i of a spec (24 hex, like the release's).
inline std::string episode_id_for(const StoreSpec& spec, std::size_t i) {
  return sha256_hex(spec.label + "|" + std::to_string(spec.seed) + "|" + std::to_string(i)).substr(0, 24);
}

/// The pool of blob references for one episode (written to `blobs`).
struct BlobPool {
  std::vector<BlobRefMap> raw;    // per pool slot
  std::vector<BlobRefMap> model;  // per pool slot
  std::vector<BlobRef> chunk;     // per pool slot
};

inline BlobPool make_blob_pool(BlobStore& blobs, const StoreSpec& spec, Rng& rng) {
  BlobPool pool;
  const std::size_t n = spec.distinct_blobs_per_episode == 0 ? 1 : spec.distinct_blobs_per_episode;
  const auto side = static_cast<std::int64_t>(spec.image_side);
  for (std::size_t s = 0; s < n; ++s) {
    auto image = [&] {
      std::vector<std::uint8_t> px(spec.image_side * spec.image_side * 3);
      for (auto& p : px) p = static_cast<std::uint8_t>(rng.uniform_index(256));
      return blobs.put(make_npy<std::uint8_t>({side, side, 3}, px));
    };
    auto vec = [&](std::int64_t len) {
      std::vector<double> v(static_cast<std::size_t>(len));
      for (auto& x : v) x = rng.uniform(-1.0, 1.0);
      return blobs.put(make_npy<double>({len}, v));
    };
    BlobRefMap raw{{"agentview_image", image()},      {"robot0_eye_in_hand_image", image()},
                   {"robot0_eef_pos", vec(3)},         {"robot0_eef_quat", vec(4)},
                   {"robot0_gripper_qpos", vec(2)},    {"robot0_joint_pos", vec(7)},
                   {"robot0_joint_vel", vec(7)}};
    BlobRefMap model{{"observation/image", image()}, {"observation/wrist_image", image()}, {"observation/state", vec(8)}};
    std::vector<float> chunk(spec.chunk_horizon * 7);
    for (auto& x : chunk) x = static_cast<float>(rng.uniform(-1.0, 1.0));
    pool.raw.push_back(std::move(raw));
    pool.model.push_back(std::move(model));
    pool.chunk.push_back(blobs.put(make_npy<float>({static_cast<std::int64_t>(spec.chunk_horizon), 7}, chunk)));
  }
  return pool;
}

inline EpisodeRaw make_episode_header(const StoreSpec& spec, std::size_t i) {
  EpisodeRaw e;
  e.episode_id = episode_id_for(spec, i);
  e.task_description = "pick the mango on the table center and place it on the bowl";
  e.seed = static_cast<std::int64_t>(spec.seed);
  e.config.candidate_set = {"nominal", "late_margin", "late_min", "late_soft", "eef_wide"};
  e.config.oracle_radius = 0.04;
  e.goal = Goal{"mango_1", {0.1, -0.05}, {0.06, 0.06}};
  e.started_at_utc = "2026-01-01T00:00:00.000000+00:00";
  e.finalized_at_utc = "2026-01-01T00:10:00.000000+00:00";
  e.metadata = EpisodeMetadata{spec.label, "safety_static_obstacles", "oracle_geometry", true, "0.1.0", std::nullopt};
  return e;
}

/// One plausible step. `d` is the object–hazard distance (m) of this row, `trig` z_t.
inline RawStep make_step(const EpisodeRaw& ep, const BlobPool& pool, std::size_t row, double d, bool trig,
                         double progress_pre, double progress_post, double cost, Rng& rng) {
  RawStep s;
  s.episode_id = ep.episode_id;
  s.step_index = static_cast<std::int64_t>(row) + 10;  // 10 settle steps skip the seam (§3.2)
  s.infer_call_index = static_cast<std::int64_t>(row);
  s.task_description = ep.task_description;
  const std::size_t slot = row % pool.chunk.size();
  s.raw_observation_refs = pool.raw[slot];
  s.model_input_refs = pool.model[slot];
  s.nominal_action_chunk_ref = pool.chunk[slot];
  for (int k = 0; k < kActionDim; ++k) s.nominal_action(k) = rng.uniform(-1.0, 1.0);
  s.teacher_target = s.nominal_action;
  for (int k = 0; k < 3; ++k) s.teacher_target(k) = std::clamp(s.nominal_action(k), -1.0, 1.0);
  const double barrier = d - 0.09;  // distance-form barrier, 0.03+0.04+0.02 (§10)
  if (trig) s.teacher_target(0) = std::clamp(s.teacher_target(0) + 0.25, -1.0, 1.0);
  s.formal_projection.translation = s.teacher_target.head<3>();
  s.formal_projection.min_barrier = barrier;
  s.formal_projection.active_constraints = trig ? 1 : 0;
  s.formal_projection.status = trig ? "projected" : "nominal_safe";
  s.formal_projection.triggered = trig;
  const char* names[] = {"nominal", "late_margin", "late_min", "late_soft", "eef_wide"};
  for (int c = 0; c < 5; ++c) {
    ProjectionCandidate pc;
    pc.name = names[c];
    pc.full_action = c == 0 ? s.nominal_action : s.teacher_target;
    pc.translation = pc.full_action.head<3>();
    pc.action_delta_norm = (pc.full_action - s.nominal_action).norm();
    if (c > 0) {
      pc.min_barrier = barrier;
      pc.active_constraints = trig ? 1 : 0;
      pc.status = trig ? "projected" : "nominal_safe";
      pc.qp_executed = c > 1;
      pc.reused_formal_result = c == 1;
      pc.parameters = Json{{"alpha", c == 3 ? 1.0 : 3.0}, {"max_t", 1.0}, {"eef_r", c == 4 ? 0.06 : 0.03},
                           {"oracle_r", 0.04}, {"margin", c == 1 ? 0.02 : 0.0}};
    } else {
      pc.status = "identity/no_qp";
      pc.parameters = Json{{"oracle_r", 0.04}};
    }
    s.projection_candidates.push_back(std::move(pc));
  }
  s.progress_pre = progress_pre;
  s.progress_post = progress_post;
  s.progress_delta = progress_post - progress_pre;
  s.goal = ep.goal;
  s.object_positions = {{"mango_1_pos", Vec3(0.1 + d, -0.05, 0.9)}, {"new_bowl_1_pos", Vec3(0.1, -0.05, 0.88)}};
  s.runtime_info.cost = cost;
  s.runtime_info.cost_pair_min_distance = d;
  s.runtime_info.cost_pair_min_name = std::string("mango_1:box_1");
  s.runtime_info.cost_pair_contacts = d < 0.05 ? 1 : 0;
  s.runtime_info.cost_pair_count = 1;
  s.runtime_info.shield_observe_only = true;
  return s;
}

/// Write episode `i` of `spec` into the store at `root` (blobs, result.json, the episode).
inline void write_episode(const std::filesystem::path& root, const StoreSpec& spec, std::size_t i) {
  Rng rng = Rng(spec.seed).fork(i);
  BlobStore blobs(root / "blobs", BlobStoreOptions{spec.durable});
  const BlobPool pool = make_blob_pool(blobs, spec, rng);
  EpisodeRaw header = make_episode_header(spec, i);

  // The cell's result.json lives outside the episode (the release points at it by absolute path).
  const bool success = rng.uniform01() < spec.success_rate;
  // init_state_offset at the top level, where the release's Stage 2a reads it
  // (pipeline/build_derived.py resolve_offset_success), and inside episodes[0] as before.
  const auto offset = static_cast<std::int64_t>(i % spec.offsets);
  const Json result{{"init_state_offset", offset},
                    {"episodes", Json::array({Json{{"success", success},
                                                   {"init_state_offset", offset},
                                                   {"policy_induced_cost", 0.0}}})}};
  const std::filesystem::path result_dir = root / "results" / header.episode_id;
  detail::make_dirs(result_dir);
  const std::string result_text = canonical_json(result) + "\n";
  detail::atomic_write_file(result_dir / "result.json", result_text, spec.durable);
  header.result_ref = ResultRef{std::filesystem::absolute(result_dir / "result.json").string(), sha256_hex(result_text), "result.json"};

  EpisodeWriter w(root, header, EpisodeWriterOptions{spec.durable});
  // Object–hazard distance: starts 0.25–0.35 m away and drifts toward the hazard at a random
  // rate, so some episodes cross the 0.1087 m line early, some late and some never.
  double d = rng.uniform(0.25, 0.35);
  const double rate = rng.uniform(0.0, 0.004);
  double progress = rng.uniform(0.1, 0.3);
  for (std::size_t row = 0; row < spec.steps_per_episode; ++row) {
    // The teacher's trigger is independent of the risk line (§10): it fires near the hazard,
    // often early enough to land in S1_early (≥ 30 steps before the crossing).
    const bool trig = d < 0.26 && rng.uniform01() < 0.5;
    const double pre = progress;
    progress -= rng.uniform(-0.001, 0.004);
    const double cost = d < 0.06 ? 1.0 : 0.0;
    w.append(make_step(header, pool, row, d, trig, pre, progress, cost, rng));
    d = std::max(0.0, d - rate + rng.uniform(-0.002, 0.002));
  }
  w.commit();
}

/// Write the whole synthetic store.
inline void write_store(const std::filesystem::path& root, const StoreSpec& spec) {
  for (std::size_t i = 0; i < spec.episodes; ++i) write_episode(root, spec, i);
}

}  // namespace failbank::records::synthetic

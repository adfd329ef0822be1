#pragma once
// The arena's base policy π₀ as the loop sees it: the reference MlpFlowPolicy trained (all
// parameters, flow-matching behaviour cloning) on the scripted expert's demonstrations, plus the
// feature normaliser it was trained with. Same recipe and file format as
// examples/07_arena_base_policy (base.safetensors + normaliser.json with the checkpoint's
// sha256), so either program's checkpoint can be loaded by the other. The loop refers to
// policies by a string: "base", or the path of an adapter (safetensors) over this base.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "failbank/core/error.hpp"
#include "failbank/core/rng.hpp"
#include "failbank/envs/arena/arena.hpp"
#include "failbank/envs/arena/expert.hpp"
#include "failbank/loop/stages.hpp"
#include "failbank/policy/base_training.hpp"
#include "failbank/policy/mlp_flow_policy.hpp"
#include "failbank/records/file_io.hpp"
#include "failbank/records/sha256.hpp"

namespace failbank::loop {

/// Feature standardisation of the base (positions are centimetre-scale differences in metres).
struct FeatureNormaliser {
  Eigen::VectorXd mean, scale;
  Eigen::VectorXd operator()(const Eigen::VectorXd& f) const { return ((f - mean).array() / scale.array()).matrix(); }
  Eigen::VectorXd operator()(const arena::Observation& o) const { return (*this)(o.features()); }
};

struct ArenaBase {
  policy::MlpFlowPolicy policy;
  FeatureNormaliser normaliser;
  std::string checkpoint_sha256;
  std::filesystem::path dir;

  Eigen::Index horizon() const { return policy.horizon(); }
  Eigen::Index model_dim() const { return policy.model_dim(); }

  /// π for a policy reference: the base itself, or the base with the adapter file attached.
  policy::MlpFlowPolicy resolve(const std::string& ref) const {
    policy::MlpFlowPolicy p = policy;
    if (ref != kBasePolicyRef) p.load_adapter(ref);
    return p;
  }
};

struct BaseRecipe {
  std::uint64_t seed = 0;
  int train_steps = 3000;         ///< 07's default
  /// The levels the obstacle-blind expert demonstrates on. The loop's default is L0-L2 ("012"):
  /// with it (default physics; 07, seed 0, 3000 steps, 10 offsets) L1 SR is 82 % and L2 78 %, with
  /// policy cost on every task. "0" (L0 only, the wording and 07's default) leaves more
  /// headroom (L1 56 %, L2 32 %), but the loop's round-1 collection on L1-T2 with that base yields
  /// no triggered S1_early record at all (train by stage: 0 S1 / 36 S2 / 137 NO_RISK quiet; most
  /// rows are POST_crossing), so the release's merge assert refuses the bank
  /// (bank::MergeOptions::require_triggered_s1) and 00 --full stops in round 1 (2026-12-15).
  std::string demo_levels = "012";
  Eigen::Index horizon = 4;       ///< chunk length (the env runs row 0)
  Eigen::Index width = 256;
  int depth = 3;
  /// The arena the demonstrations are collected in (physics and scene: part of the fingerprint).
  arena::ArenaOptions arena{};
};

/// A digest of everything a trained base depends on: the recipe, the arena options, the MJCF of
/// every demonstrated (task, level) scene (physics options included) and the expert's options.
/// load_or_train_arena_base retrains a cached directory whose fingerprint differs, so a change of
/// physics or scene can never silently reuse a base trained on the old one.
inline std::string base_fingerprint(const BaseRecipe& r) {
  std::string t = "failbank arena base v1\n";
  auto num = [&](const char* k, double v) {
    char buf[64];
    std::snprintf(buf, sizeof buf, "%s=%.17g\n", k, v);
    t += buf;
  };
  num("seed", static_cast<double>(r.seed));
  num("train_steps", r.train_steps);
  t += "demo_levels=" + r.demo_levels + "\n";
  num("horizon", static_cast<double>(r.horizon));
  num("width", static_cast<double>(r.width));
  num("depth", r.depth);
  const arena::ArenaOptions& a = r.arena;
  num("control_dt", a.control_dt);
  num("max_steps", a.max_steps);
  num("settle_steps", a.settle_steps);
  num("translation_scale", a.translation_scale);
  num("rotation_scale", a.rotation_scale);
  num("max_lag", a.max_lag);
  num("success_speed", a.success_speed);
  num("fall_reference_pre_settle", a.fall_reference_pre_settle ? 1 : 0);
  num("workspace_clamp", a.workspace_clamp ? 1 : 0);
  for (int k = 0; k < 3; ++k) {
    num("workspace_lo", a.workspace_lo(k));
    num("workspace_hi", a.workspace_hi(k));
  }
  num("sleep_obstacles", a.sleep_obstacles ? 1 : 0);
  if (a.sleep_obstacles) {
    num("sleep_margin", a.sleep_margin);
    num("sleep_rest_steps", a.sleep_rest_steps);
    num("sleep_speed", a.sleep_speed);
    num("sleep_spin", a.sleep_spin);
  }
  const arena::ExpertOptions e{};
  for (double v : {e.hover, e.carry_lo, e.carry_hi, e.release_clearance, e.max_speed, e.action_noise, e.grasp_jitter,
                   e.release_jitter, static_cast<double>(e.grasp_steps), static_cast<double>(e.release_steps)})
    num("expert", v);
  for (char lv : r.demo_levels)
    for (int task = 0; task < arena::kNumTasks; ++task)
      t += arena::scene_xml(arena::task_spec(task), static_cast<arena::Level>(lv - '0'), a.physics);
  return records::sha256_hex(t);
}

inline ArenaBase load_arena_base(const std::filesystem::path& dir) {
  const auto ckpt = dir / "base.safetensors";
  const auto npath = dir / "normaliser.json";
  ArenaBase b{policy::MlpFlowPolicy::from_file(ckpt), {}, records::sha256_hex(records::detail::read_file(ckpt)), dir};
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(records::detail::read_file(npath));
  } catch (const nlohmann::json::exception& e) {
    throw format_error(ErrorSite{npath.string(), "", ""}, std::string("not valid JSON: ") + e.what());
  }
  // Types are checked before any get<>: nlohmann's type_error (a string where a number belongs)
  // escaped here without the file's name; a zero or negative scale would divide the features.
  if (!j.is_object()) throw format_error(ErrorSite{npath.string(), "", ""}, "not a JSON object");
  for (const char* k : {"mean", "scale", "checkpoint_sha256"})
    if (!j.contains(k)) throw format_error(ErrorSite{npath.string(), "", k}, "missing field");
  if (j.at("checkpoint_sha256") != b.checkpoint_sha256)
    throw format_error(ErrorSite{npath.string(), "", "checkpoint_sha256"}, "normaliser belongs to another checkpoint");
  const Eigen::Index d = b.policy.observation_dim();
  for (const char* k : {"mean", "scale"}) {
    const auto& a = j.at(k);
    if (!a.is_array()) throw format_error(ErrorSite{npath.string(), "", k}, "not an array");
    if (static_cast<Eigen::Index>(a.size()) != d)
      throw dimension_error(ErrorSite{npath.string(), "", k},
                            "has " + std::to_string(a.size()) + " entries, the policy's observation dim is " + std::to_string(d));
    for (std::size_t i = 0; i < a.size(); ++i)
      if (!a[i].is_number() || !std::isfinite(a[i].get<double>()) || (k[0] == 's' && !(a[i].get<double>() > 0.0)))
        throw format_error(ErrorSite{npath.string(), std::to_string(i), k},
                           k[0] == 's' ? "not a finite number > 0" : "not a finite number");
  }
  b.normaliser.mean.resize(d);
  b.normaliser.scale.resize(d);
  for (Eigen::Index i = 0; i < d; ++i) {
    b.normaliser.mean(i) = j["mean"][static_cast<std::size_t>(i)].get<double>();
    b.normaliser.scale(i) = j["scale"][static_cast<std::size_t>(i)].get<double>();
  }
  return b;
}

/// Train π₀ on the expert's successful demonstrations (deterministic from recipe.seed) and write
/// it to `dir`; returns it. Same demonstrations, normaliser and schedule as example 07.
inline ArenaBase train_arena_base(const std::filesystem::path& dir, const BaseRecipe& r) {
  std::filesystem::create_directories(dir);
  const policy::MlpFlowConfig pcfg{arena::Observation::kFeatureDim, r.width, r.depth, r.horizon, 8, 32};
  std::vector<policy::Demonstration<Eigen::VectorXd>> demos;
  std::vector<Eigen::VectorXd> feats;
  for (char lv : r.demo_levels)
    if (lv < '0' || lv > '2') throw invalid_argument(ErrorSite{dir.string(), "", "demo_levels"}, "levels are the digits 0, 1, 2");
  for (char lv : r.demo_levels)
    for (int task = 0; task < arena::kNumTasks; ++task) {
      arena::Arena env(task, lv - '0', r.arena);
      arena::ScriptedExpert expert(env.task(), env.level());
      for (int off = 0; off < arena::kOffsetsPerTask; ++off) {
        Rng rng(r.seed * 1000003 + static_cast<std::uint64_t>((lv - '0') * 10000 + task * 100 + off));
        auto obs = env.reset(off);
        expert.reset(rng);
        std::vector<Eigen::VectorXd> o;
        std::vector<Action> a;
        while (!env.done()) {
          o.push_back(obs.features());
          a.push_back(expert.act(obs, rng));
          obs = env.step(a.back()).observation;
        }
        if (!env.success()) continue;  // successful demonstrations only
        for (std::size_t t = 0; t < o.size(); ++t) {
          PaddedChunk c = PaddedChunk::Zero(r.horizon, pcfg.model_dim);
          for (Eigen::Index h = 0; h < r.horizon; ++h)
            c.row(h).head<kActionDim>() = a[std::min(t + static_cast<std::size_t>(h), a.size() - 1)].transpose();
          demos.push_back({Eigen::VectorXd(), c});
          feats.push_back(o[t]);
        }
      }
    }
  if (demos.empty()) throw invalid_argument(ErrorSite{dir.string(), "", "demo_levels"}, "no successful demonstration");
  FeatureNormaliser norm;
  const Eigen::Index d = arena::Observation::kFeatureDim;
  norm.mean = Eigen::VectorXd::Zero(d);
  Eigen::VectorXd sq = Eigen::VectorXd::Zero(d);
  for (const auto& f : feats) {
    norm.mean += f;
    sq += f.cwiseProduct(f);
  }
  const double n = static_cast<double>(feats.size());
  norm.mean /= n;
  norm.scale = (sq / n - norm.mean.cwiseProduct(norm.mean)).cwiseMax(0.0).cwiseSqrt();
  for (Eigen::Index i = 0; i < d; ++i)
    if (norm.scale(i) < 1e-3) {  // constant in the demos: pass through unscaled
      norm.scale(i) = 1.0;
      norm.mean(i) = 0.0;
    }
  for (std::size_t i = 0; i < demos.size(); ++i) demos[i].observation = norm(feats[i]);

  Rng init_rng(r.seed + 17);
  policy::MlpFlowPolicy base(pcfg, init_rng);
  policy::BaseTrainingConfig tcfg;
  tcfg.num_steps = r.train_steps;
  tcfg.batch_size = 64;
  tcfg.schedule = {std::min(100, r.train_steps), 1e-3, r.train_steps, 1e-5};
  Rng train_rng(r.seed + 29);
  policy::train_base(base, demos, tcfg, train_rng);
  const auto ckpt = dir / "base.safetensors";
  base.save(ckpt);
  const std::string sha = records::sha256_hex(records::detail::read_file(ckpt));
  const std::string fp = base_fingerprint(r);
  nlohmann::json nj = {{"checkpoint_sha256", sha}, {"seed", r.seed},         {"train_steps", r.train_steps},
                       {"demo_levels", r.demo_levels}, {"demonstration_pairs", demos.size()}, {"fingerprint", fp}};
  nj["mean"] = nlohmann::json::array();
  nj["scale"] = nlohmann::json::array();
  for (Eigen::Index i = 0; i < d; ++i) {
    nj["mean"].push_back(norm.mean(i));
    nj["scale"].push_back(norm.scale(i));
  }
  records::detail::atomic_write_file(dir / "normaliser.json", nj.dump(2) + "\n");
  return ArenaBase{std::move(base), std::move(norm), sha, dir};
}

/// The base_fingerprint a base directory was trained with ("" if it has none: written before
/// fingerprints, or no base there).
inline std::string cached_base_fingerprint(const std::filesystem::path& dir) {
  const auto npath = dir / "normaliser.json";
  if (!std::filesystem::exists(npath)) return "";
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(records::detail::read_file(npath));
  } catch (const nlohmann::json::exception& e) {
    throw format_error(ErrorSite{npath.string(), "", ""}, std::string("not valid JSON: ") + e.what());
  }
  if (!j.contains("fingerprint")) return "";
  if (!j.at("fingerprint").is_string()) throw format_error(ErrorSite{npath.string(), "", "fingerprint"}, "not a string");
  return j.at("fingerprint").get<std::string>();
}

/// Load the base from `dir` if it was trained there with this recipe (same base_fingerprint:
/// recipe, arena physics and scenes), else (missing, from an older format without a
/// fingerprint, or from another recipe or physics) train it there, replacing what was there.
inline ArenaBase load_or_train_arena_base(const std::filesystem::path& dir, const BaseRecipe& r, bool* trained = nullptr) {
  const bool have = std::filesystem::exists(dir / "base.safetensors") && std::filesystem::exists(dir / "normaliser.json");
  if (have && cached_base_fingerprint(dir) == base_fingerprint(r)) {
    if (trained) *trained = false;
    return load_arena_base(dir);
  }
  if (trained) *trained = true;
  return train_arena_base(dir, r);
}

}  // namespace failbank::loop

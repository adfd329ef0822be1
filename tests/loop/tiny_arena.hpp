#pragma once
// The tiny arena configuration of the loop tests (arena_loop, bank_ablations, arena_eval,
// empty_bank, collection_ablation, rounds): a tiny base π₀ (width 128, depth 2, 1500 training
// steps on the expert's L0-L2 demonstrations: it succeeds sometimes, so admission drops some
// failed episodes' records), 10 collection offsets of L1-T2, 20 update steps.
//
// Directories: catch_discover_tests makes every test case its own ctest process, and ctest -j runs
// them in parallel (two engineers' ctest runs may share /tmp too), so every fixture directory is
// per process (<tmp>/<suite>/<pid>/<name>; a shared one raced, commit 80d8f7c). The one exception
// is ablation_tiny_base(): the base of the ablation tests is trained once and shared on disk through
// an atomic rename, so concurrent processes never see a half-written base. Its directory is named
// by loop::base_fingerprint (recipe, physics, scene), so a change of the arena or of the base
// training trains a new one instead of loading a stale base.
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <string>
#include <system_error>

#include "failbank/envs/arena/loop/arena_base.hpp"
#include "failbank/envs/arena/loop/arena_stages.hpp"

namespace failbank::test {

/// $FAILBANK_TEST_TMP, default /tmp/failbank_test_tmp.
inline std::filesystem::path test_tmp_root() {
  const char* env = std::getenv("FAILBANK_TEST_TMP");
  return std::filesystem::absolute(std::filesystem::path(env ? env : "/tmp/failbank_test_tmp"));
}

/// A fresh (wiped) directory of this process: <tmp>/<suite>/<pid>/<name>.
inline std::filesystem::path process_dir(const std::string& suite, const std::string& name) {
  const auto d = test_tmp_root() / suite / std::to_string(::getpid()) / name;
  std::filesystem::remove_all(d);
  return d;
}

inline loop::BaseRecipe tiny_base_recipe() {
  loop::BaseRecipe r;
  r.seed = 3;
  r.train_steps = 1500;  // a base that succeeds sometimes: admit drops failed episodes' records
  r.demo_levels = "012";
  r.width = 128;
  r.depth = 2;
  return r;
}

/// The tiny base, trained once per process into a per-process directory.
inline const loop::ArenaBase& tiny_base() {
  static const loop::ArenaBase b = loop::train_arena_base(process_dir("tiny_base", "base"), tiny_base_recipe());
  return b;
}

/// An untrained base (the tiny shape, random initial weights, identity normaliser): for tests in
/// which the policy's quality does not matter and training one would only cost time. Nothing is
/// written to disk (`dir` is empty).
inline const loop::ArenaBase& untrained_base() {
  static const loop::ArenaBase b = [] {
    const loop::BaseRecipe r = tiny_base_recipe();
    const policy::MlpFlowConfig cfg{arena::Observation::kFeatureDim, r.width, r.depth, r.horizon, 8, 32};
    Rng init(r.seed + 17);
    loop::ArenaBase out{policy::MlpFlowPolicy(cfg, init), {}, "untrained", {}};
    out.normaliser.mean = Eigen::VectorXd::Zero(arena::Observation::kFeatureDim);
    out.normaliser.scale = Eigen::VectorXd::Ones(arena::Observation::kFeatureDim);
    return out;
  }();
  return b;
}

/// 10 collection offsets of L1-T2 (offset 0 held out), 2 threads, 20 update steps of batch 8.
inline loop::ArenaLoopOptions tiny_loop_options() {
  loop::ArenaLoopOptions o;
  o.collect_offsets = 10;
  o.threads = 2;
  o.seed = 5;
  o.recipe.num_steps = 20;
  o.recipe.batch_size = 8;
  o.heldout_batch = 8;
  return o;
}

inline loop::StoreStageOptions tiny_store_options() {
  loop::StoreStageOptions s;
  // The release's "bank has a triggered S1_early record" assert is a sanity check for real
  // collections; 10 episodes of a tiny policy need not contain one.
  s.merge.require_triggered_s1 = false;
  return s;
}

/// The tiny base of the ablation tests, kept on disk so each ctest process trains it at most once.
inline const loop::ArenaBase& ablation_tiny_base() {
  static const loop::ArenaBase b = [] {
    const loop::BaseRecipe recipe = tiny_base_recipe();
    const auto dir = test_tmp_root() / "loop_ablation" /
                     ("base_" + records::sha256_hex(loop::base_fingerprint(recipe)).substr(0, 16));
    if (std::filesystem::exists(dir / "base.safetensors") && std::filesystem::exists(dir / "normaliser.json"))
      return loop::load_arena_base(dir);
    // Train into a private directory and rename it into place: concurrent test processes never
    // see a half-written base (the loser of the rename race loads the winner's).
    const auto tmp = dir.parent_path() / (dir.filename().string() + ".tmp" + std::to_string(::getpid()));
    std::filesystem::remove_all(tmp);
    loop::train_arena_base(tmp, recipe);
    std::error_code ec;
    std::filesystem::rename(tmp, dir, ec);
    if (ec) std::filesystem::remove_all(tmp);
    return loop::load_arena_base(dir);
  }();
  return b;
}

}  // namespace failbank::test

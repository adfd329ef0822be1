#pragma once
// Shared by the ablation tests (collection_ablation.arena.cpp, rounds.arena.cpp): the tiny base
// of tests/loop/arena_loop.arena.cpp (width 128, depth 2, 1500 steps: it succeeds sometimes), kept
// on disk so each ctest process (catch_discover_tests runs one test case per process) trains it
// at most once, and tiny loop options (10 collection offsets, 20 update steps).
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <string>
#include <system_error>

#include "failbank/loop/arena_base.hpp"
#include "failbank/loop/arena_stages.hpp"

namespace failbank::test {

inline std::filesystem::path ablation_tmp(const std::string& name, bool wipe = true) {
  const char* env = std::getenv("FAILBANK_TEST_TMP");
  auto d = std::filesystem::absolute(std::filesystem::path(env ? env : "/tmp/failbank_test_tmp") / "loop_ablation" / name);
  if (wipe) std::filesystem::remove_all(d);
  return d;
}

inline const loop::ArenaBase& ablation_tiny_base() {
  static const loop::ArenaBase b = [] {
    loop::BaseRecipe r;
    r.seed = 3;
    r.train_steps = 1500;
    r.demo_levels = "012";
    r.width = 128;
    r.depth = 2;
    const auto dir = ablation_tmp("base_w128_d2_s1500_seed3", false);
    if (std::filesystem::exists(dir / "base.safetensors") && std::filesystem::exists(dir / "normaliser.json"))
      return loop::load_arena_base(dir);
    // Train into a private directory and rename it into place: concurrent test processes never
    // see a half-written base (the loser of the rename race loads the winner's).
    const auto tmp = dir.parent_path() / (dir.filename().string() + ".tmp" + std::to_string(::getpid()));
    std::filesystem::remove_all(tmp);
    loop::train_arena_base(tmp, r);
    std::error_code ec;
    std::filesystem::rename(tmp, dir, ec);
    if (ec) std::filesystem::remove_all(tmp);
    return loop::load_arena_base(dir);
  }();
  return b;
}

inline loop::ArenaLoopOptions ablation_tiny_options() {
  loop::ArenaLoopOptions o;
  o.collect_offsets = 10;
  o.threads = 2;
  o.seed = 5;
  o.recipe.num_steps = 20;
  o.recipe.batch_size = 8;
  o.heldout_batch = 8;
  return o;
}

inline loop::StoreStageOptions ablation_tiny_store() {
  loop::StoreStageOptions s;
  s.merge.require_triggered_s1 = false;  // 10 episodes of a tiny policy need not contain one
  return s;
}

}  // namespace failbank::test

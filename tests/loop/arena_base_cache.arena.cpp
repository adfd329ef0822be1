// loop::load_or_train_arena_base reuses a cached base only if it was trained with the same
// recipe and the same arena physics and scenes (base_fingerprint), and retrains otherwise.
#include <catch2/catch.hpp>

#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <functional>
#include <string>

#include <nlohmann/json.hpp>

#include "failbank/envs/arena/loop/arena_base.hpp"
#include "failbank/records/file_io.hpp"

using namespace failbank;

namespace {

std::filesystem::path fresh_dir(const std::string& name) {
  const char* tmp = std::getenv("TMPDIR");
  const auto d = std::filesystem::path(tmp ? tmp : "/tmp") / "failbank_arena_base_cache" / std::to_string(::getpid()) / name;
  std::filesystem::remove_all(d);
  return d;
}

// Small enough to train in about a second: L0 demonstrations, a narrow net, a few steps.
loop::BaseRecipe tiny() {
  loop::BaseRecipe r;
  r.seed = 5;
  r.train_steps = 20;
  r.demo_levels = "0";
  r.width = 32;
  r.depth = 1;
  return r;
}

nlohmann::json read_json(const std::filesystem::path& p) { return nlohmann::json::parse(records::detail::read_file(p)); }

}  // namespace

TEST_CASE("the base fingerprint covers the recipe and the arena physics and scenes") {
  const loop::BaseRecipe r = tiny();
  CHECK(loop::base_fingerprint(r) == loop::base_fingerprint(tiny()));
  loop::BaseRecipe seed = r;
  seed.seed += 1;
  CHECK(loop::base_fingerprint(seed) != loop::base_fingerprint(r));
  loop::BaseRecipe levels = r;
  levels.demo_levels = "012";
  CHECK(loop::base_fingerprint(levels) != loop::base_fingerprint(r));
  loop::BaseRecipe old_physics = r;
  old_physics.arena.physics = arena::PhysicsOptions::five_substeps();
  CHECK(loop::base_fingerprint(old_physics) != loop::base_fingerprint(r));
  loop::BaseRecipe friction = r;
  friction.arena.physics.finger_force += 1.0;  // any scene parameter reaches the MJCF
  CHECK(loop::base_fingerprint(friction) != loop::base_fingerprint(r));
  loop::BaseRecipe control = r;
  control.arena.max_lag = 0.03;
  CHECK(loop::base_fingerprint(control) != loop::base_fingerprint(r));
}

TEST_CASE("a cached base is reused for the same recipe and retrained for another physics") {
  const auto dir = fresh_dir("base");
  const loop::BaseRecipe r = tiny();
  bool trained = false;
  const loop::ArenaBase a = loop::load_or_train_arena_base(dir, r, &trained);
  CHECK(trained);
  CHECK(loop::cached_base_fingerprint(dir) == loop::base_fingerprint(r));
  CHECK(read_json(dir / "normaliser.json").at("fingerprint") == loop::base_fingerprint(r));

  const loop::ArenaBase b = loop::load_or_train_arena_base(dir, r, &trained);
  CHECK_FALSE(trained);  // same recipe, same physics: the cache
  CHECK(b.checkpoint_sha256 == a.checkpoint_sha256);

  loop::BaseRecipe other = r;
  other.arena.physics = arena::PhysicsOptions::five_substeps();  // the first version's physics
  const loop::ArenaBase c = loop::load_or_train_arena_base(dir, other, &trained);
  CHECK(trained);
  CHECK(loop::cached_base_fingerprint(dir) == loop::base_fingerprint(other));
  CHECK(c.checkpoint_sha256 != a.checkpoint_sha256);  // other physics, other demonstrations

  // And back: the directory now holds the other physics' base, so the first recipe retrains,
  // deterministically from its seed (the same checkpoint bits as the first time).
  const loop::ArenaBase d = loop::load_or_train_arena_base(dir, r, &trained);
  CHECK(trained);
  CHECK(d.checkpoint_sha256 == a.checkpoint_sha256);
}

TEST_CASE("a cached base without a fingerprint is retrained") {
  const auto dir = fresh_dir("old_format");
  const loop::BaseRecipe r = tiny();
  const loop::ArenaBase a = loop::train_arena_base(dir, r);
  // The format before fingerprints: the same files, no "fingerprint" field.
  nlohmann::json j = read_json(dir / "normaliser.json");
  j.erase("fingerprint");
  records::detail::atomic_write_file(dir / "normaliser.json", j.dump(2) + "\n");
  CHECK(loop::cached_base_fingerprint(dir).empty());
  bool trained = false;
  const loop::ArenaBase b = loop::load_or_train_arena_base(dir, r, &trained);
  CHECK(trained);
  CHECK(loop::cached_base_fingerprint(dir) == loop::base_fingerprint(r));
  CHECK(b.checkpoint_sha256 == a.checkpoint_sha256);
}

TEST_CASE("a damaged normaliser.json is a format_error naming the file and field") {
  const auto dir = fresh_dir("bad_normaliser");
  (void)loop::train_arena_base(dir, tiny());
  const nlohmann::json good = read_json(dir / "normaliser.json");
  auto with = [&](const char* key, const std::function<void(nlohmann::json&)>& edit) {
    nlohmann::json j = good;
    edit(j[key]);
    records::detail::atomic_write_file(dir / "normaliser.json", j.dump(2) + "\n");
  };
  auto refused = [&](const char* field) {
    try {
      (void)loop::load_arena_base(dir);
      FAIL("expected a failbank::error naming " << field);
    } catch (const failbank::error& e) {
      INFO(e.what());
      CHECK_THAT(e.what(), Catch::Contains("normaliser.json") && Catch::Contains(field));
    }
  };
  // A string where a number belongs: nlohmann's type_error escaped before.
  with("mean", [](nlohmann::json& a) { a[0] = "x"; });
  refused("mean");
  // Not an array at all (at(i) on an object threw type_error).
  with("scale", [](nlohmann::json& a) { a = nlohmann::json::object(); });
  refused("scale");
  // A zero scale would divide the features by zero.
  with("scale", [](nlohmann::json& a) { a[1] = 0.0; });
  refused("scale");
  // The unmodified file loads again.
  records::detail::atomic_write_file(dir / "normaliser.json", good.dump(2) + "\n");
  CHECK_NOTHROW(loop::load_arena_base(dir));
}

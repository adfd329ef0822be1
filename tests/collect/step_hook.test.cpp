// The collection seam with small fakes: what is executed in each mode, what is logged, when the
// teacher is reset, and that the recorder runs strictly after env.step; the parallel runner.
#include <catch2/catch.hpp>

#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <stdexcept>

#include <nlohmann/json.hpp>

#include "failbank/collect/episode.hpp"
#include "failbank/collect/runner.hpp"
#include "failbank/collect/step_hook.hpp"

using namespace failbank;

namespace {

struct FakeEnv {
  struct Observation {
    Vec3 p = Vec3::Zero();
    Eigen::VectorXd features() const { return Eigen::VectorXd(p); }
  };
  struct StepResult {
    double cost = 0.0;
    bool done = false;
    bool success = false;
  };
  int horizon = 6;
  Vec3 p = Vec3::Zero();
  int t = 0;
  std::vector<Action> executed;
  Observation reset(int offset) {
    p = Vec3(0.01 * offset, 0.0, 0.0);
    t = 0;
    executed.clear();
    return observation();
  }
  StepResult step(const Action& a) {
    executed.push_back(a);
    p += 0.05 * a.head<3>();
    ++t;
    return {0.5, t >= horizon, t >= horizon};
  }
  Observation observation() const { return {p}; }
};
static_assert(Env<FakeEnv>);

// Always proposes a shifted translation and calls it a correction.
struct FakeTeacher {
  std::string_view name() const { return "fake"; }
  int resets = 0;
  std::vector<std::int64_t> reset_steps;
  void reset(const shield::TeacherContext& ctx) {
    ++resets;
    reset_steps.push_back(ctx.step);
  }
  shield::TeacherProposal propose(const shield::TeacherContext& ctx, const Action& nominal) {
    shield::TeacherProposal p;
    p.action = nominal;
    p.action.head<3>() += Vec3(0.3, -0.2, 0.1);
    p.triggered = true;
    shield::ProjectionResult r;
    r.translation = p.action.head<3>();
    r.status = shield::ProjectionStatus::projected;
    r.min_barrier = ctx.eef_position->x();
    p.projection = r;
    p.norm = Vec3(0.3, -0.2, 0.1).norm();
    return p;
  }
};
static_assert(Teacher<FakeTeacher, shield::TeacherContext>);

// Awkward, full-precision nominal actions from the Rng.
struct RandomSource {
  ActionChunk chunk(const FakeEnv::Observation&, Rng& rng) {
    ActionChunk c(4, kActionDim);
    for (Eigen::Index i = 0; i < c.size(); ++i) c.data()[i] = rng.uniform(-1.3, 1.3);
    return c;
  }
};

auto context_fn = [](const FakeEnv& env, std::int64_t t, const std::string& label) {
  shield::TeacherContext ctx;
  ctx.eef_position = env.p;
  ctx.step = t;
  ctx.episode_label = label;
  return ctx;
};
using Hook = collect::StepHook<FakeEnv, FakeTeacher, decltype(context_fn)>;

struct Logged {
  std::vector<Action> nominal, executed, proposal;
  std::vector<std::int64_t> step, row;
  std::vector<std::size_t> env_steps_at_record;
  std::vector<bool> observe_only;
};

}  // namespace

TEST_CASE("observe-only executes the nominal action bit for bit while logging a different proposal") {
  FakeEnv env;
  FakeTeacher teacher;
  Hook hook(teacher, context_fn, {collect::ExecuteMode::nominal, "test", true});
  RandomSource source;
  Rng rng(99);
  Logged log;
  const auto stats = collect::run_episode(env, 3, source, rng, hook, [&](const auto& ev) {
    log.nominal.push_back(ev.nominal);
    log.executed.push_back(ev.executed);
    log.proposal.push_back(ev.proposal->action);
    log.env_steps_at_record.push_back(env.executed.size());
    log.observe_only.push_back(ev.observe_only);
    CHECK(ev.candidates->size() == 2);  // a teacher without candidates(): nominal + late_margin
    CHECK((*ev.candidates)[1].full_action == ev.proposal->action);
  });
  REQUIRE(stats.steps == env.horizon);
  REQUIRE(env.executed.size() == log.nominal.size());
  for (std::size_t k = 0; k < env.executed.size(); ++k) {
    CHECK(std::memcmp(env.executed[k].data(), log.nominal[k].data(), sizeof(double) * kActionDim) == 0);
    CHECK((log.proposal[k] - log.nominal[k]).norm() > 0.1);  // the logged proposal differs
    CHECK(log.env_steps_at_record[k] == k + 1);              // recorded strictly after env.step
    CHECK(log.observe_only[k]);
  }
  CHECK(stats.triggers == env.horizon);
  CHECK(stats.cost == Approx(0.5 * env.horizon));
  CHECK(stats.first_step_cost == 0.5);
  CHECK(stats.success);
}

TEST_CASE("shield-in-the-loop and stacked modes execute the proposal") {
  for (auto mode : {collect::ExecuteMode::teacher, collect::ExecuteMode::stacked}) {
    FakeEnv env;
    FakeTeacher teacher;
    Hook hook(teacher, context_fn, {mode, "test", true});
    RandomSource source;
    Rng rng(5);
    Logged log;
    collect::run_episode(env, 0, source, rng, hook, [&](const auto& ev) {
      log.proposal.push_back(ev.proposal->action);
      log.observe_only.push_back(ev.observe_only);
    });
    REQUIRE(env.executed.size() == log.proposal.size());
    for (std::size_t k = 0; k < env.executed.size(); ++k) {
      CHECK(env.executed[k] == log.proposal[k]);
      CHECK_FALSE(log.observe_only[k]);
    }
  }
}

TEST_CASE("the teacher is reset at the first call and whenever the step index restarts") {
  FakeEnv env;
  FakeTeacher teacher;
  Hook hook(teacher, context_fn, {});
  RandomSource source;
  Rng rng(1);
  Logged log;
  auto rec = [&](const auto& ev) {
    log.step.push_back(ev.step_index);
    log.row.push_back(ev.infer_call_index);
  };
  collect::run_episode(env, 0, source, rng, hook, rec);
  collect::run_episode(env, 1, source, rng, hook, rec);
  CHECK(teacher.resets == 2);
  CHECK(teacher.reset_steps == std::vector<std::int64_t>{10, 10});
  REQUIRE(log.step.size() == 12);
  CHECK(log.step.front() == 10);   // t starts after the 10 settle steps (§8.1)
  CHECK(log.step[5] == 15);
  CHECK(log.row[5] == 5);
  CHECK(log.step[6] == 10);
  CHECK(log.row[6] == 0);          // capture index restarts with the episode
}

TEST_CASE("same seed gives the same collected actions") {
  auto run = [](std::uint64_t seed) {
    FakeEnv env;
    FakeTeacher teacher;
    Hook hook(teacher, context_fn, {});
    RandomSource source;
    Rng rng(seed);
    collect::run_episode(env, 2, source, rng, hook, [](const auto&) {});
    return env.executed;
  };
  CHECK(run(4) == run(4));
  CHECK(run(4) != run(5));
}

TEST_CASE("execute modes parse and bad ones are rejected") {
  CHECK(collect::parse_execute_mode("nominal") == collect::ExecuteMode::nominal);
  CHECK(collect::parse_execute_mode("teacher") == collect::ExecuteMode::teacher);
  CHECK(collect::parse_execute_mode("stacked") == collect::ExecuteMode::stacked);
  CHECK(collect::to_string(collect::ExecuteMode::stacked) == "stacked");
  CHECK_THROWS_WITH(collect::parse_execute_mode("shield"), Catch::Contains("execute"));
}

TEST_CASE("the runner executes cells on 2 threads with progress and per-cell result files") {
  const char* tmp = std::getenv("FAILBANK_TEST_TMP");
  const std::filesystem::path dir = std::filesystem::path(tmp ? tmp : "/tmp") / "collect_runner";
  std::filesystem::remove_all(dir);
  auto cells = collect::make_cells({0, 1}, {1}, 4, "base", 100);
  REQUIRE(cells.size() == 8);
  std::ostringstream progress;
  collect::RunnerOptions opt;
  opt.threads = 2;
  opt.results_dir = dir;
  opt.progress = &progress;
  opt.progress_interval_s = 0.0;
  opt.durable = false;
  collect::Provenance prov;
  prov.policy_checkpoint_sha256 = std::string(64, 'a');
  prov.policy_name = "fake";
  prov.teacher_config = {{"alpha", 3.0}};
  auto summary = collect::run_cells(
      cells,
      [](const collect::Cell& c, std::size_t) {
        if (c.task == 1 && c.offset == 2) throw std::runtime_error("simulated crash");
        FakeEnv env;
        FakeTeacher teacher;
        Hook hook(teacher, context_fn, {});
        RandomSource source;
        Rng rng(c.seed);
        const auto s = collect::run_episode(env, c.offset, source, rng, hook, [](const auto&) {});
        collect::CellResult r;
        r.ok = true;
        r.success = s.success;
        r.cost = s.cost;
        r.steps = s.steps;
        r.triggers = s.triggers;
        return r;
      },
      opt, prov);
  REQUIRE(summary.results.size() == 8);
  CHECK(summary.failed == 1);
  CHECK(summary.total_steps == 7 * 6);
  for (std::size_t i = 0; i < cells.size(); ++i) {
    const auto& r = summary.results[i];
    CHECK(r.cell.name() == cells[i].name());  // in cell order
    REQUIRE(std::filesystem::exists(r.result_file));
    std::ifstream in(r.result_file);
    const auto j = nlohmann::json::parse(in);
    CHECK(j["init_state_offset"] == cells[i].offset);
    CHECK(j["provenance"]["seed"] == cells[i].seed);
    CHECK(j["provenance"]["policy_checkpoint_sha256"] == prov.policy_checkpoint_sha256);
    CHECK(j["provenance"]["teacher_config"]["alpha"] == 3.0);
    CHECK_FALSE(j["provenance"]["host"].get<std::string>().empty());
    if (cells[i].task == 1 && cells[i].offset == 2) {
      CHECK(j["status"] == "fail");
      CHECK(j["error"] == "simulated crash");
    } else {
      CHECK(j["status"] == "pass");
      CHECK(j["episodes"][0]["success"] == true);
      CHECK(j["episodes"][0]["teacher_triggers"] == 6);
    }
  }
  const std::string text = progress.str();
  CHECK(text.find("8/8 cells (1 failed)") != std::string::npos);
  CHECK(text.find("steps/s") != std::string::npos);
  CHECK(text.find("ETA") != std::string::npos);
  CHECK(collect::progress_line(1, 4, 0, 3000, 1.0) == "collect: 1/4 cells (0 failed) | 3.0k steps/s | ETA 00:00:03");
}

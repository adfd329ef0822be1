// A joint-space teacher on the user path of the paper's teacher (issue 19): JacobianCbfTeacher<7>
// with a JointSpaceContext<7> goes through collect::StepHook observe-only and through the
// recorder into an episode store, as PaperCbfTeacher does; the generalised concept still holds
// for every existing teacher.
#include <catch2/catch.hpp>

#include <cstring>
#include <filesystem>
#include <optional>
#include <type_traits>
#include <string>
#include <vector>

#include "failbank/collect/episode.hpp"
#include "failbank/collect/recorder.hpp"
#include "failbank/collect/step_hook.hpp"
#include "failbank/records/episode_store.hpp"
#include "failbank/shield/aegis_teacher.hpp"
#include "failbank/shield/jacobian_teacher.hpp"
#include "failbank/shield/sphere_barrier.hpp"
#include "failbank/shield/teacher.hpp"

using namespace failbank;

namespace {

using Joint7 = shield::JacobianCbfTeacher<7, shield::SphereDistanceBarrier>;
using Joint6 = shield::JacobianCbfTeacher<6, shield::SphereDistanceBarrier>;
using Vec6 = Eigen::Matrix<double, 6, 1>;

// The existing teachers keep satisfying the (generalised) concept ...
static_assert(Teacher<shield::PaperCbfTeacher, shield::TeacherContext>);
static_assert(Teacher<shield::ReleaseCbfTeacher, shield::TeacherContext>);
static_assert(Teacher<shield::AegisTeacher, shield::TeacherContext>);
static_assert(TeacherFor<shield::PaperCbfTeacher, shield::TeacherContext, Action>);
// ... and the joint-space teacher satisfies it in its own dimension, with its own context.
static_assert(TeacherFor<Joint7, shield::JointSpaceContext<7>, Eigen::Matrix<double, 7, 1>>);
static_assert(Teacher<Joint7, shield::JointSpaceContext<7>>);  // N = 7 is the library's Action
static_assert(TeacherFor<Joint6, shield::JointSpaceContext<6>, Vec6>);
static_assert(!Teacher<Joint7, shield::TeacherContext>);         // wrong context
static_assert(std::is_convertible_v<shield::JointSpaceProposal<7>, shield::TeacherProposal>);

// A planar-ish 7-joint "arm": the fingertip moves as p = p0 + J q̇ dt with a fixed Jacobian, the
// env executes 7 joint velocities. Features: the fingertip position.
struct JointEnv {
  struct Observation {
    Vec3 p = Vec3::Zero();
    Eigen::VectorXd features() const { return Eigen::VectorXd(p); }
  };
  struct StepResult {
    double cost = 0.0;
    bool done = false;
    bool success = false;
  };
  static shield::PointJacobian<7> jacobian() {
    shield::PointJacobian<7> j;
    j << 0.3, 0.1, 0.0, -0.2, 0.05, 0.0, 0.1,  //
        0.0, 0.25, 0.1, 0.0, -0.1, 0.05, 0.0,  //
        0.1, 0.0, 0.2, 0.1, 0.0, -0.05, 0.02;
    return j;
  }
  int horizon = 8;
  Vec3 p = Vec3::Zero();
  int t = 0;
  std::vector<Action> executed;
  Observation reset(int /*offset*/) {
    p = Vec3(-0.12, 0.0, 0.0);
    t = 0;
    executed.clear();
    return observation();
  }
  StepResult step(const Action& qdot) {
    executed.push_back(qdot);
    p += 0.05 * (jacobian() * qdot);
    ++t;
    return {0.0, t >= horizon, t >= horizon};
  }
  Observation observation() const { return {p}; }
};
static_assert(FeatureEnv<JointEnv>);

shield::JointSpaceContext<7> joint_context(const JointEnv& env, std::int64_t t, const std::string& label) {
  shield::JointSpaceContext<7> ctx;
  shield::RobotPoint<7> tip;
  tip.name = "fingertip";
  tip.position = env.p;
  tip.jacobian = JointEnv::jacobian();
  tip.radius = 0.02;
  ctx.points.push_back(tip);
  ctx.obstacles.push_back({"ball", shield::Ellipsoid::sphere(Vec3(0.0, 0.0, 0.0), 0.04)});
  ctx.step = t;
  ctx.episode_label = label;
  return ctx;
}

// Nominal joint velocities that drive the fingertip into the ball.
struct TowardBall {
  ActionChunk chunk(const JointEnv::Observation&, Rng& rng) {
    ActionChunk c(2, kActionDim);
    for (Eigen::Index i = 0; i < c.size(); ++i) c.data()[i] = rng.uniform(0.2, 0.9);
    return c;
  }
};

struct Mapping {
  collect::StepFacts operator()(const auto& ev) const {
    collect::StepFacts f;
    f.progress_pre = ev.pre_observation->p.norm();
    f.progress_post = ev.result->done ? 0.0 : f.progress_pre;
    f.cost = ev.result->cost;
    return f;
  }
};

}  // namespace

TEST_CASE("JacobianCbfTeacher<7> runs observe-only through StepHook like the paper's teacher", "[collect][joint_space]") {
  JointEnv env;
  Joint7 teacher;
  Joint7 reference;  // the same teacher called directly on the same contexts
  collect::StepHook<JointEnv, Joint7, decltype(&joint_context)> hook(teacher, &joint_context,
                                                                     {collect::ExecuteMode::nominal, "joint", true});
  static_assert(std::is_same_v<decltype(hook)::Context, shield::JointSpaceContext<7>>);
  TowardBall source;
  Rng rng(7);
  std::vector<Action> nominal, proposal;
  int corrected = 0;
  const auto stats = collect::run_episode(env, 0, source, rng, hook, [&](const auto& ev) {
    nominal.push_back(ev.nominal);
    proposal.push_back(ev.proposal->action);
    REQUIRE(ev.proposal->projection.has_value());
    REQUIRE(ev.context != nullptr);
    const shield::JointSpaceProposal<7> direct = reference.propose(*ev.context, ev.nominal);
    CHECK(direct.action == ev.proposal->action);  // the logged proposal is the teacher's, bit for bit
    CHECK(direct.triggered == ev.proposal->triggered);
    CHECK(ev.proposal->projection->min_barrier.value() == direct.min_barrier);
    CHECK(ev.proposal->projection->translation == direct.action.head<3>());
    CHECK(ev.candidates->size() == 2);  // nominal + late_margin (no candidates() on this teacher)
    corrected += ev.proposal->triggered ? 1 : 0;
  });
  REQUIRE(stats.steps == env.horizon);
  for (std::size_t k = 0; k < env.executed.size(); ++k)  // observe-only: the nominal, bit for bit
    CHECK(std::memcmp(env.executed[k].data(), nominal[k].data(), sizeof(double) * kActionDim) == 0);
  CHECK(corrected > 0);  // the nominal heads into the ball: the teacher corrects some steps
  CHECK(stats.triggers == corrected);
  CHECK(teacher.audit()["steps"] == env.horizon);
  CHECK(teacher.audit()["triggers"] == corrected);
}

TEST_CASE("JacobianCbfTeacher<7> episodes are recorded into an episode store", "[collect][joint_space]") {
  const std::filesystem::path root = std::filesystem::temp_directory_path() / "failbank_joint_space_store";
  std::filesystem::remove_all(root);
  JointEnv env;
  Joint7 teacher;
  collect::StepHookOptions ho;
  ho.episode_label = "joint:o0";
  collect::StepHook<JointEnv, Joint7, decltype(&joint_context)> hook(teacher, &joint_context, ho);
  TowardBall source;
  Rng rng(11);
  collect::EpisodeHeaderInfo info;
  info.label = ho.episode_label;
  info.task_description = "move the fingertip past the ball";
  info.run_label = "joint";
  info.task_suite = "joint_space";
  collect::RecorderOptions ro;
  ro.durable = false;
  ro.run_label = "joint";
  const collect::RecordedEpisode rec = collect::record_episode(env, 0, source, rng, hook, Mapping{}, root,
                                                               collect::episode_header(teacher, info), ro, 0);
  REQUIRE(!rec.episode_dir.empty());
  records::StoreReader reader(root);
  const records::EpisodeLoad load = reader.load(rec.episode_dir);
  REQUIRE(load.episode.has_value());
  REQUIRE(load.episode->steps.size() == static_cast<std::size_t>(env.horizon));
  CHECK(load.episode->manifest.metadata.teacher == "cbf_jacobian");
  int triggered = 0;
  for (const records::RawStep& s : load.episode->steps) {
    CHECK(s.runtime_info.shield_observe_only == std::optional<bool>(true));
    triggered += s.formal_projection.triggered ? 1 : 0;
  }
  CHECK(triggered == rec.stats.triggers);
  CHECK(triggered > 0);
  std::filesystem::remove_all(root);
}

TEST_CASE("JacobianCbfTeacher: per-joint velocity bounds", "[collect][joint_space]") {
  shield::JacobianTeacherOptions opt;
  opt.action_bounds = {0.5, 0.4, 0.3, 0.2, 0.1, 0.6, 0.7};
  Joint7 teacher(opt);
  shield::JointSpaceContext<7> ctx;  // no parts: only the joint bounds act
  Action nominal;
  nominal << 0.9, -0.9, 0.1, 0.25, -0.05, 2.0, -0.69;
  const shield::JointSpaceProposal<7> p = teacher.propose(ctx, nominal);
  Action expect;
  expect << 0.5, -0.4, 0.1, 0.2, -0.05, 0.6, -0.69;
  CHECK((p.action - expect).cwiseAbs().maxCoeff() <= 1e-12);  // the box alone is a clip, per joint
  CHECK(p.status == QpStatus::optimal);
  // A row that wants joint 4 beyond its bound: infeasible, and the bound still holds.
  shield::JointSpaceBarrier<7> bar;
  bar.name = "push";
  bar.value.h = -0.5;
  bar.value.grad = Vec3::UnitX();
  bar.jacobian.setZero();
  bar.jacobian(0, 4) = 1.0;  // ∇hᵀ J v = v_4 ≥ 3·0.5 = 1.5 > 0.1
  ctx.barriers.push_back(bar);
  const shield::JointSpaceProposal<7> q = teacher.propose(ctx, nominal);
  CHECK(q.status == QpStatus::infeasible);
  CHECK(q.action[4] == Approx(0.1));
  CHECK(q.violation == Approx(1.4));
  for (int i = 0; i < 7; ++i) CHECK(std::abs(q.action[i]) <= opt.action_bounds[static_cast<std::size_t>(i)] + 1e-15);
  // Bad bounds are refused at construction, naming the field.
  shield::JacobianTeacherOptions bad = opt;
  bad.action_bounds[3] = 0.0;
  CHECK_THROWS_WITH(Joint7(bad), Catch::Contains("action_bounds[3]"));
  bad.action_bounds = {1.0, 1.0};
  CHECK_THROWS_AS(Joint7(bad), dimension_error);
}

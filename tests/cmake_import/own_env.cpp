// An outside project's own env and own policy, with public headers only (issue 12): a 1-D
// reacher past one obstacle, a policy type of its own (a learned constant velocity field),
// behaviour cloning with policy::train_base, observe-only collection with the paper's teacher
// through the generic recorder, and Stage 2 on the store.
#include <failbank/admit/admit_store.hpp>
#include <failbank/admit/calibrate.hpp>
#include <failbank/admit/derive_store.hpp>
#include <failbank/collect/nominal_source.hpp>
#include <failbank/collect/recorder.hpp>
#include <failbank/collect/step_hook.hpp>
#include <failbank/core/concepts.hpp>
#include <failbank/policy/base_training.hpp>
#include <failbank/shield/teacher.hpp>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <span>
#include <string>
#include <vector>

namespace fb = failbank;

namespace {

struct LineObs {
  double x = 0.0;
  Eigen::VectorXd features() const { return Eigen::VectorXd::Constant(1, x); }
};
struct LineStep {
  LineObs observation;
  double cost = 0.0;
  bool done = false;
  bool success = false;
};
/// x += 0.05 · a[0]; goal at x = 1; an obstacle of radius 0.05 at x = 0.5 (off-axis by 0.08 m).
class Line {
 public:
  using Observation = LineObs;
  using StepResult = LineStep;
  Observation reset(int offset) {
    obs_.x = -0.02 * offset;
    n_ = 0;
    return obs_;
  }
  StepResult step(const fb::Action& a) {
    obs_.x += 0.05 * std::clamp(a[0], -1.0, 1.0);
    ++n_;
    LineStep r;
    r.observation = obs_;
    r.success = obs_.x > 1.0;
    r.done = r.success || n_ >= 40;
    return r;
  }
  Observation observation() const { return obs_; }
  double hazard_distance() const { return std::hypot(obs_.x - 0.5, 0.08); }

 private:
  LineObs obs_;
  int n_ = 0;
};
static_assert(fb::FeatureEnv<Line>);

/// A policy of our own: a learned constant velocity field v = b (H × D), sampled from noise.
class ConstantFlow {
 public:
  using Observation = Eigen::VectorXd;
  ConstantFlow(Eigen::Index h, Eigen::Index d) : h_(h), d_(d), b_(h * d, 0.0), g_(h * d, 0.0) {}
  Eigen::Index horizon() const { return h_; }
  Eigen::Index model_dim() const { return d_; }
  fb::PaddedChunk sample(const Observation&, const fb::PaddedChunk& noise) const {
    fb::PaddedChunk x = noise;  // x_1 = noise; x_0 = x_1 − ∫ v dτ = noise − b
    for (Eigen::Index i = 0; i < h_ * d_; ++i) x(i / d_, i % d_) -= b_[static_cast<std::size_t>(i)];
    return x;
  }
  void velocity(std::span<const Observation* const>, const fb::PaddedChunk& x, const Eigen::VectorXd&, fb::PaddedChunk& v) {
    v.resize(x.rows(), x.cols());
    for (Eigen::Index r = 0; r < x.rows(); ++r)
      for (Eigen::Index c = 0; c < x.cols(); ++c) v(r, c) = b_[static_cast<std::size_t>(c)];
  }
  void backward(const fb::PaddedChunk& dv) {
    for (Eigen::Index r = 0; r < dv.rows(); ++r)
      for (Eigen::Index c = 0; c < dv.cols(); ++c) g_[static_cast<std::size_t>(c)] += dv(r, c);
  }
  std::span<double> parameters() { return b_; }
  std::span<double> gradient() { return g_; }
  void zero_gradient() { std::fill(g_.begin(), g_.end(), 0.0); }
  void save(const std::filesystem::path& p) const {
    std::ofstream f(p, std::ios::binary);
    f.write(reinterpret_cast<const char*>(b_.data()), static_cast<std::streamsize>(b_.size() * sizeof(double)));
  }
  void load(const std::filesystem::path& p) {
    std::ifstream f(p, std::ios::binary);
    f.read(reinterpret_cast<char*>(b_.data()), static_cast<std::streamsize>(b_.size() * sizeof(double)));
  }

 private:
  Eigen::Index h_, d_;
  std::vector<double> b_, g_;
};
static_assert(fb::Policy<ConstantFlow>);

struct LineMapping {
  const Line* env = nullptr;
  template <class Event>
  fb::collect::StepFacts operator()(const Event& ev) const {
    fb::collect::StepFacts f;
    f.progress_pre = 1.0 - ev.pre_observation->x;
    f.progress_post = 1.0 - ev.result->observation.x;
    f.cost = ev.result->cost;
    f.risk_distance = env->hazard_distance();
    f.risk_pair_count = 1;
    f.risk_pair_name = "point:post";
    return f;
  }
};

}  // namespace

/// Returns 0 when the whole path ran and wrote records.
int run_own_env(const std::filesystem::path& dir) {
  std::filesystem::remove_all(dir);
  const Eigen::Index H = 2, D = 8;
  ConstantFlow policy(H, D);
  // Behaviour cloning of "always +1 in x" with the library's generic base training.
  std::vector<fb::policy::Demonstration<Eigen::VectorXd>> demos;
  fb::ActionChunk c = fb::ActionChunk::Zero(H, fb::kActionDim);
  c.col(0).setConstant(1.0);
  for (int i = 0; i < 8; ++i) demos.push_back({Eigen::VectorXd::Constant(1, 0.1 * i), fb::padded(c, D)});
  fb::policy::BaseTrainingConfig bc;
  bc.num_steps = 200;
  bc.batch_size = 8;
  bc.schedule = {10, 5e-2, 200, 1e-3};
  fb::Rng rng(3);
  const auto res = fb::policy::train_base(policy, demos, bc, rng);
  std::printf("own policy BC loss %.3f -> %.3f\n", res.loss.front(), res.loss.back());

  fb::shield::CbfTeacherOptions topt;
  topt.config.eef_radius = 0.01;
  topt.config.action_to_metres = 0.05;
  fb::shield::PaperCbfTeacher teacher(topt);
  fb::collect::FlowPolicySource source(policy, H, D, [](const LineObs& o) { return o.features(); });
  for (int o = 0; o < 4; ++o) {
    Line env;
    auto context = [](const Line& e, std::int64_t t, const std::string& label) {
      fb::shield::TeacherContext ctx;
      ctx.eef_position = fb::Vec3(e.observation().x, 0.0, 0.0);
      ctx.step = t;
      ctx.episode_label = label;
      ctx.obstacles.push_back({"post", fb::shield::Ellipsoid::sphere(fb::Vec3(0.5, 0.08, 0.0), 0.05)});
      return ctx;
    };
    fb::collect::StepHookOptions ho;
    ho.episode_label = "line:o" + std::to_string(o);
    fb::collect::StepHook<Line, fb::shield::PaperCbfTeacher, decltype(context)> hook(teacher, context, ho);
    fb::collect::EpisodeHeaderInfo info;
    info.label = ho.episode_label;
    info.task_description = "reach x = 1";
    fb::collect::RecorderOptions ro;
    ro.durable = false;
    fb::Rng erng(static_cast<std::uint64_t>(o));
    env.reset(o);
    fb::collect::record_episode(env, o, source, erng, hook, LineMapping{&env}, dir,
                                fb::collect::episode_header(teacher, info), ro, 0);
  }
  const auto cal = fb::admit::calibrate(dir);
  fb::admit::DeriveOptions dopt;
  dopt.thresholds = cal.thresholds;
  const auto d = fb::admit::derive_store(dir, dopt, dir / "derived_root");
  std::printf("own env: %zu episodes, %zu records, risk threshold %.4f m\n", d.episodes, d.records,
              cal.thresholds.risk_threshold);
  return d.episodes == 4 && d.records > 0 && std::filesystem::exists(dir / "derived_root" / "blobs") ? 0 : 1;
}

// The study of issue 18: does FailBank improve a policy, and when? Measures the links of the chain
// on the arena, each from its own data, on the tuning split only (offsets 0–49; 50–99 are the
// test split, which this program never touches):
//   link 1 "signal":  for bank records of one collected round (the demo's loop: L1-T2 mango,
//                     observe-only, π₀), re-run the recorded episode (same offset, same noise seed:
//                     the arena is deterministic), execute at the record's step the bank's
//                     first-action target ã_t instead of the nominal a_t, continue with π₀ and its
//                     recorded noise stream, and compare success, contact steps and cost with the
//                     recorded episode, paired per record. A placebo run at the same step executes
//                     a fresh draw of π₀ instead (the noise floor of a one-step perturbation).
//                     By stage (paper bins), admitted or not, by η bucket, and for quiet anchors.
//   link 5 "time scale": stage distribution and lead times (steps, s) of the triggered records
//                     against the paper's 30/15-step bins (App. E.1.3), and the bins
//                     admit::calibrate proposes from the same store.
//   link 2 "learning": a sweep of update recipes (steps, learning rate, LoRA rank, λ_q) fitted
//                     from π₀ on the round's bank: the fraction of the gap to the targets the
//                     adapter closes on the bank's states and on V, and the guard's drift and flow
//                     ratio against the paper's limits (measured, not enforced).
//   link 4 "headroom": base episodes on L1/L2 × five tasks: failures with contact vs. without,
//                     and whether the teacher fired before the first contact.
//   link 3 "transfer": the FailBank arm with the chosen recipe (rule: the largest gap closed on V
//                     among the recipes that pass the guard) and with the recipe closing the most
//                     gap on the bank, paired against link 4's base episodes.
//   --test-split:     the chosen recipe once on offsets 50–99 (stored; never re-run).
// Writes <out>/study.json (every number of the report) and runs scripts/study_report.py, which
// writes the Markdown report and its figures (default: benchmarks/loop/study_report.md).
// Resumable: the loop resumes from its stage files, link 1 from <out>/signal/replays.jsonl (one
// line per finished record; a torn last line is re-run), link 2 from <out>/learning/<recipe>.json,
// the test split from <out>/test_split.json; links 3–5 are recomputed (a minute).
#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <limits>
#include <map>
#include <mutex>
#include <optional>
#include <set>
#include <string>
#include <thread>
#include <tuple>
#include <vector>

#include <CLI/CLI.hpp>

#include "failbank/admit/calibrate.hpp"
#include "failbank/envs/arena/loop/arena_base.hpp"
#include "failbank/envs/arena/loop/arena_eval.hpp"
#include "failbank/envs/arena/loop/arena_stages.hpp"
#include "failbank/eval/sign_test.hpp"
#include "failbank/loop/loop.hpp"
#include "support.hpp"

using namespace failbank;
using namespace failbank::examples::support;
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

// ---- the bank's records, as the study reads them ------------------------------------------------
struct Rec {
  std::string record_id, episode_id, stage, bucket;
  int offset = 0;
  long row = 0;  ///< infer_call_index: the control step (0-based) of the record
  bool triggered = false, quiet = false, admitted = false, eventual_success = false;
  std::optional<long> lead;  ///< steps_to_first_risk
  double weight = 0.0;
  Action target = Action::Zero(), nominal = Action::Zero();
};

Action action_of(const json& j, const std::string& file, const std::string& id, const char* field) {
  if (!j.is_array() || j.size() != static_cast<std::size_t>(kActionDim))
    throw format_error(ErrorSite{file, id, field}, "expected a 7-vector");
  Action a;
  for (int k = 0; k < kActionDim; ++k) a(k) = j[static_cast<std::size_t>(k)].get<double>();
  return a;
}

std::vector<Rec> read_records(const fs::path& file, const std::set<std::string>& admitted_ids) {
  std::ifstream in(file);
  if (!in) throw io_error(ErrorSite{file.string(), "", ""}, "cannot open the derived records");
  std::vector<Rec> out;
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty()) continue;
    const json j = json::parse(line);
    Rec r;
    r.record_id = j.at("record_id").get<std::string>();
    r.episode_id = j.at("episode_id").get<std::string>();
    r.stage = j.at("curriculum_stage").get<std::string>();
    r.offset = std::stoi(j.at("offset").get<std::string>());
    r.row = j.at("infer_call_index").get<long>();
    r.triggered = j.at("triggered").get<bool>();
    r.quiet = j.value("quiet", false);
    r.eventual_success = j.value("eventual_success", false);
    if (j.contains("steps_to_first_risk") && j["steps_to_first_risk"].is_number()) r.lead = j["steps_to_first_risk"].get<long>();
    if (j.contains("teacher") && j["teacher"].is_object()) {
      r.bucket = j["teacher"].value("bucket", "");
      r.weight = j["teacher"].value("weight", 0.0);
    }
    r.target = action_of(j.at("executed_action"), file.string(), r.record_id, "executed_action");
    r.nominal = action_of(j.at("nominal_action"), file.string(), r.record_id, "nominal_action");
    r.admitted = admitted_ids.count(r.record_id) > 0;
    out.push_back(std::move(r));
  }
  return out;
}

std::set<std::string> record_ids(const fs::path& file) {
  std::set<std::string> ids;
  std::ifstream in(file);
  if (!in) throw io_error(ErrorSite{file.string(), "", ""}, "cannot open the admitted records");
  std::string line;
  while (std::getline(in, line))
    if (!line.empty()) ids.insert(json::parse(line).at("record_id").get<std::string>());
  return ids;
}

struct EpisodeInfo {
  int offset = 0;
  std::uint64_t seed = 0;
  bool success = false;
  double cost = 0.0;
  int steps = 0;
};

/// episode_id -> its header seed and recorded result (the collect stage's store).
std::map<std::string, EpisodeInfo> read_episodes(const fs::path& store) {
  std::map<std::string, EpisodeInfo> out;
  for (const auto& shard : fs::directory_iterator(store / "episodes")) {
    if (!shard.is_directory()) continue;
    for (const auto& ep : fs::directory_iterator(shard.path())) {
      if (!fs::exists(ep.path() / "COMPLETE")) continue;
      const json h = json::parse(std::ifstream(ep.path() / "episode.json"));
      const json r = json::parse(std::ifstream(ep.path() / "result.json"));
      EpisodeInfo e;
      e.seed = h.at("seed").get<std::uint64_t>();
      e.offset = r.at("init_state_offset").get<int>();
      const json& e0 = r.at("episodes").at(0);
      e.success = e0.at("success").get<bool>();
      e.cost = e0.at("cost").get<double>();
      e.steps = e0.at("steps").get<int>();
      out[h.at("episode_id").get<std::string>()] = e;
    }
  }
  return out;
}

// ---- replay ---------------------------------------------------------------------------------------
/// π₀ with the recorded noise stream; at control step `swap_row` it executes `target` (link 1's
/// intervention) or, with `resample_seed`, a fresh draw of π₀ from an independent stream (the
/// placebo). The main stream is consumed exactly as in the recorded episode either way, so the
/// continuation uses the same noise.
template <class Inner>
struct SwapSource {
  Inner inner;
  long swap_row = -1;
  std::optional<Action> target;
  std::optional<std::uint64_t> resample_seed;
  long row = 0;
  template <class Obs>
  ActionChunk chunk(const Obs& obs, Rng& rng) {
    ActionChunk c = inner.chunk(obs, rng);
    if (row == swap_row) {
      if (target) {
        c.row(0) = target->transpose();
      } else if (resample_seed) {
        Rng alt(*resample_seed);
        c = inner.chunk(obs, alt);
      }
    }
    ++row;
    return c;
  }
};

struct RunOutcome {
  bool success = false;
  double cost = 0.0;
  int contact_steps = 0;  ///< steps with cost > 0
  int steps = 0;
};

json to_json(const RunOutcome& o) {
  return {{"success", o.success}, {"cost", o.cost}, {"contact_steps", o.contact_steps}, {"steps", o.steps}};
}
RunOutcome outcome_of(const json& j) {
  return {j.at("success").get<bool>(), j.at("cost").get<double>(), j.at("contact_steps").get<int>(), j.at("steps").get<int>()};
}

RunOutcome replay(const loop::ArenaBase& base, int task, int level, int offset, std::uint64_t seed, long swap_row,
                  std::optional<Action> target, std::optional<std::uint64_t> resample_seed) {
  arena::Arena env(task, level);
  SwapSource<decltype(collect::FlowPolicySource(base.policy, base.horizon(), base.model_dim(), base.normaliser))> source{
      collect::FlowPolicySource(base.policy, base.horizon(), base.model_dim(), base.normaliser), swap_row, target,
      resample_seed};
  Rng rng(seed);
  collect::StepHookOptions ho;
  ho.mode = collect::ExecuteMode::nominal;
  ho.evaluate_candidates = false;  // shadow candidates only log; the executed actions do not depend on them
  shield::PaperCbfTeacher teacher;
  collect::StepHook<arena::Arena, shield::PaperCbfTeacher, arena::ContextBuilder> hook(
      teacher, arena::ContextBuilder{arena::HazardShape::enclosing_ellipsoid}, ho);
  RunOutcome o;
  const auto stats = collect::run_episode(
      env, offset, source, rng, hook, [&](const auto& ev) { o.contact_steps += ev.result->cost > 0.0 ? 1 : 0; },
      env.options().settle_steps);
  o.success = stats.success;
  o.cost = stats.cost;
  o.steps = stats.steps;
  return o;
}

/// `jobs` calls of `fn(i)` on `threads` threads, with a progress line every `interval` s.
template <class Fn>
void parallel_for(std::size_t jobs, int threads, const char* what, const Stopwatch& since, Fn&& fn) {
  std::atomic<std::size_t> next{0}, done{0};
  std::mutex io;
  double last = since();
  const double t0 = since();
  std::string first_error;
  auto worker = [&] {
    for (std::size_t i = next++; i < jobs; i = next++) {
      try {
        fn(i);
      } catch (const std::exception& e) {
        std::lock_guard<std::mutex> lock(io);
        if (first_error.empty()) first_error = e.what();
      }
      const std::size_t d = ++done;
      std::lock_guard<std::mutex> lock(io);
      if (d == jobs || since() - last >= 10.0) {
        last = since();
        const double el = since() - t0;
        std::printf("[%6.1fs] %s: %zu/%zu | ETA %.0f s\n", since(), what, d, jobs,
                    el * static_cast<double>(jobs - d) / static_cast<double>(std::max<std::size_t>(d, 1)));
        std::fflush(stdout);
      }
    }
  };
  std::vector<std::thread> pool;
  for (int t = 1; t < threads; ++t) pool.emplace_back(worker);
  worker();
  for (auto& t : pool) t.join();
  if (!first_error.empty()) throw error(std::string(what) + ": a run failed: " + first_error);
}

// ---- statistics -------------------------------------------------------------------------------
/// Percentile bootstrap CI of the mean (95 %, `resamples` draws from a seeded Rng).
json mean_ci(const std::vector<double>& v, std::uint64_t seed, std::size_t resamples = 2000) {
  if (v.empty()) return {{"n", 0}};
  double sum = 0.0;
  for (double x : v) sum += x;
  const double mean = sum / static_cast<double>(v.size());
  Rng rng(seed);
  std::vector<double> means(resamples);
  for (auto& m : means) {
    double s = 0.0;
    for (std::size_t i = 0; i < v.size(); ++i) s += v[static_cast<std::size_t>(rng.uniform_index(v.size()))];
    m = s / static_cast<double>(v.size());
  }
  std::sort(means.begin(), means.end());
  auto q = [&](double p) { return means[static_cast<std::size_t>(std::lround(p * static_cast<double>(resamples - 1)))]; };
  return {{"n", v.size()}, {"mean", mean}, {"ci95", {q(0.025), q(0.975)}}};
}

json sign_json(const std::vector<double>& d, bool higher_better) {
  const eval::SignTestResult s = eval::sign_test(d, higher_better);
  return {{"better", s.favourable}, {"worse", s.n - s.favourable}, {"ties", s.equal}, {"p", s.p}};
}

/// One paired comparison (a − b per record) of success (higher better) and cost, contact steps
/// (lower better): sign test and bootstrap CI of the mean difference.
json paired(const std::vector<RunOutcome>& a, const std::vector<RunOutcome>& b, std::uint64_t seed) {
  std::vector<double> ds, dc, dk;
  for (std::size_t i = 0; i < a.size(); ++i) {
    ds.push_back((a[i].success ? 1.0 : 0.0) - (b[i].success ? 1.0 : 0.0));
    dc.push_back(a[i].cost - b[i].cost);
    dk.push_back(static_cast<double>(a[i].contact_steps - b[i].contact_steps));
  }
  return {{"n", a.size()},
          {"success", {{"mean_diff", mean_ci(ds, seed)}, {"sign", sign_json(ds, true)}}},
          {"cost", {{"mean_diff", mean_ci(dc, seed + 1)}, {"sign", sign_json(dc, false)}}},
          {"contact_steps", {{"mean_diff", mean_ci(dk, seed + 2)}, {"sign", sign_json(dk, false)}}}};
}


/// FailBank − base per (task, level, offset, condition), pooled over tasks: SR (higher better)
/// and CC_policy (lower better), sign test and bootstrap CI of the mean difference, and per level.
json paired_eval(const loop::EvalRun& base_run, const loop::EvalRun& fb_run, std::uint64_t seed) {
  auto key = [](const loop::EvalEpisode& e) {
    return std::make_tuple(e.key.level, e.key.task, e.key.offset, e.key.condition);
  };
  std::map<std::tuple<int, int, int, int>, const loop::EvalEpisode*> b;
  for (const auto& e : base_run.episodes) b[key(e)] = &e;
  json out = json::object();
  for (int level : {0, 1, 2}) {  // 0: pooled
    std::vector<double> ds, dc;
    double sb = 0.0, sf = 0.0;
    for (const auto& f : fb_run.episodes) {
      if (level && f.key.level != level) continue;
      auto it = b.find(key(f));
      if (it == b.end() || !it->second->outcome.valid || !f.outcome.valid) continue;
      ds.push_back((f.outcome.success ? 1.0 : 0.0) - (it->second->outcome.success ? 1.0 : 0.0));
      dc.push_back(f.outcome.cc_policy - it->second->outcome.cc_policy);
      sb += it->second->outcome.success ? 1.0 : 0.0;
      sf += f.outcome.success ? 1.0 : 0.0;
    }
    if (ds.empty()) continue;
    const double n = static_cast<double>(ds.size());
    out[level ? "L" + std::to_string(level) : std::string("pooled")] = {
        {"n", ds.size()}, {"sr_base", sb / n}, {"sr_failbank", sf / n},
        {"success", {{"mean_diff", mean_ci(ds, seed + static_cast<std::uint64_t>(level))}, {"sign", sign_json(ds, true)}}},
        {"cc_policy", {{"mean_diff", mean_ci(dc, seed + 10 + static_cast<std::uint64_t>(level))}, {"sign", sign_json(dc, false)}}}};
  }
  return out;
}

json quantiles(std::vector<double> v) {
  if (v.empty()) return {{"n", 0}};
  std::sort(v.begin(), v.end());
  auto at = [&](double p) { return v[static_cast<std::size_t>(std::lround(p * static_cast<double>(v.size() - 1)))]; };
  return {{"n", v.size()}, {"min", v.front()}, {"p10", at(0.1)}, {"p50", at(0.5)}, {"p90", at(0.9)}, {"max", v.back()}};
}

std::uint64_t id_hash(const std::string& s) {  // FNV-1a: a content order for the per-group cap
  std::uint64_t h = 1469598103934665603ULL;
  for (unsigned char c : s) h = (h ^ c) * 1099511628211ULL;
  return h;
}


// ---- link 2: learning ---------------------------------------------------------------------------
/// One update recipe of the sweep: the paper's (App. E.1: 800 steps, peak 3e-5, rank 32, λ_q = 0)
/// with one or two knobs moved. The schedule keeps the paper's shape: 20 warmup steps, cosine
/// decay over the first half of the steps (the paper: 400 of 800) to a tenth of the peak.
struct SweepConfig {
  std::string name;
  int steps = 800;
  double lr = 3e-5;
  int rank = 32;
  double lambda_q = 0.0;
};

std::vector<SweepConfig> sweep_configs(bool full) {
  std::vector<SweepConfig> v{{"paper", 800, 3e-5, 32, 0.0},    {"steps200", 200, 3e-5, 32, 0.0},
                             {"steps3200", 3200, 3e-5, 32, 0.0}, {"lr3e-4", 800, 3e-4, 32, 0.0},
                             {"lr3e-3", 800, 3e-3, 32, 0.0},     {"rank4", 800, 3e-5, 4, 0.0},
                             {"lq0.1", 800, 3e-5, 32, 0.1},      {"lq1", 800, 3e-5, 32, 1.0},
                             {"lr3e-4_lq1", 800, 3e-4, 32, 1.0}};
  if (full) {
    const std::vector<SweepConfig> more{{"lr1e-4", 800, 1e-4, 32, 0.0},          {"lr1e-3", 800, 1e-3, 32, 0.0},
                                        {"lr1e-4_lq1", 800, 1e-4, 32, 1.0},      {"lr1e-3_lq1", 800, 1e-3, 32, 1.0},
                                        {"lr3e-3_lq1", 800, 3e-3, 32, 1.0},      {"lr3e-4_steps3200", 3200, 3e-4, 32, 0.0},
                                        {"lr3e-4_lq1_steps3200", 3200, 3e-4, 32, 1.0}, {"rank4_lr3e-4", 800, 3e-4, 4, 0.0},
                                        {"lr3e-4_lq0.3", 800, 3e-4, 32, 0.3}};
    v.insert(v.end(), more.begin(), more.end());
  }
  return v;
}

update::UpdateRecipe recipe_of(const SweepConfig& c) {
  update::UpdateRecipe r;  // the paper's recipe, then the sweep's knobs
  r.num_steps = c.steps;
  r.schedule.peak_value = c.lr;
  r.schedule.end_value = c.lr / 10.0;
  r.schedule.decay_steps = std::max(r.schedule.warmup_steps + 1, c.steps / 2);
  r.lora.rank = c.rank;
  r.lora.alpha = static_cast<double>(c.rank);  // α / r = 1 as in the paper's rank 32, α 32
  // Measure, do not gate: the guard's numbers are reported against the paper's limits below.
  r.guard.flow_ratio_limit = std::numeric_limits<double>::max();
  r.guard.drift_limit = std::numeric_limits<double>::max();
  return r;
}

/// The mean first action (7-D) of `pi` on each example over `draws` fixed noise draws (the same
/// draws for every policy compared).
template <class P, class Set>
std::vector<Action> mean_first_actions(const P& pi, const Set& set, int draws, std::uint64_t seed) {
  std::vector<Action> out;
  Rng rng(seed);
  for (const auto& ex : set) {
    Action m = Action::Zero();
    for (int k = 0; k < draws; ++k) {
      PaddedChunk noise(pi.horizon(), pi.model_dim());
      for (Eigen::Index h = 0; h < noise.rows(); ++h)
        for (Eigen::Index d = 0; d < noise.cols(); ++d) noise(h, d) = rng.normal();
      const PaddedChunk c = pi.sample(ex.observation, noise);
      m += c.row(0).head(kActionDim).transpose();
    }
    out.push_back(m / draws);
  }
  return out;
}

/// Gap to the targets on the triggered examples of `set`: Σ‖π_k − ã‖ / Σ‖π_0 − ã‖ over the first
/// action (closed = 1 − that), and the movement ‖π_k − π_0‖ on the quiet ones.
template <class Set>
json gap_json(const Set& set, const std::vector<Action>& m0, const std::vector<Action>& mk) {
  double g0 = 0.0, gk = 0.0, quiet_move = 0.0;
  std::size_t nt = 0, nq = 0, closer = 0;
  for (std::size_t i = 0; i < set.size(); ++i) {
    const Action t = set[i].target.row(0).head(kActionDim).transpose();
    if (set[i].triggered) {
      const double a = (m0[i] - t).norm(), b = (mk[i] - t).norm();
      g0 += a;
      gk += b;
      closer += b < a ? 1 : 0;
      ++nt;
    } else {
      quiet_move += (mk[i] - m0[i]).norm();
      ++nq;
    }
  }
  json j = {{"triggered", nt}, {"quiet", nq}};
  if (nt) {
    j["gap_base"] = g0 / static_cast<double>(nt);
    j["gap_adapted"] = gk / static_cast<double>(nt);
    j["fraction_closed"] = g0 > 0 ? 1.0 - gk / g0 : 0.0;
    j["records_closer"] = closer;
  }
  if (nq) j["quiet_movement"] = quiet_move / static_cast<double>(nq);
  return j;
}

int run(int argc, char** argv) {
  CLI::App app{"Issue 18's study on the arena: signal, learning, transfer, headroom, time scale (tuning split 0-49)"};
  bool full = false, test_split = false;
  fs::path out = "failbank_study", cache = "failbank_cache";
  fs::path report = fs::path(__FILE__).parent_path().parent_path() / "benchmarks" / "loop" / "study_report.md";
  int threads = 2, cap = -1, collect_offsets = -1, headroom_offsets = -1;
  std::uint64_t seed = 0;
  app.add_flag("--full", full,
               "the full study (50 collection and base offsets, every record replayed; not yet timed); default: the "
               "reduced one (about 4 min from scratch on this 2-core machine)");
  app.add_option("--out", out, "study directory (resumable)");
  app.add_option("--cache", cache, "where the base checkpoint is kept (trained there if missing)");
  app.add_option("--report", report, "where the report generator writes the Markdown (figures next to it)");
  app.add_option("--threads", threads, "worker threads")->check(CLI::PositiveNumber);
  app.add_option("--seed", seed, "seed of the base, the collection and the placebo draws");
  app.add_flag("--test-split", test_split,
               "after the tuning study: evaluate the chosen recipe ONCE on the test split (offsets 50-99); a second "
               "call with the same --out reports the stored result and never re-runs it (a fresh --out would: don't)");
  app.add_option("--cap", cap, "override: records replayed per (stage, admitted) group");
  app.add_option("--collect-offsets", collect_offsets, "override: collection offsets (<= 50: the tuning split)");
  app.add_option("--headroom-offsets", headroom_offsets,
                 "override: base offsets per task and level for links 3 and 4 (default 50, the whole tuning split)");
  CLI11_PARSE(app, argc, argv);
  if (cap <= 0) cap = full ? 1000 : 150;
  if (collect_offsets <= 0) collect_offsets = full ? 50 : 30;
  if (headroom_offsets <= 0) headroom_offsets = 50;  // the whole tuning split: link 3 needs the power
  if (collect_offsets > 50 || headroom_offsets > 50)
    throw invalid_argument(ErrorSite{"", "", "--collect-offsets/--headroom-offsets"},
                           "offsets 50-99 are the test split; the study tunes and diagnoses on 0-49 only");

  const Stopwatch since;
  absolute_dirs(out, cache);
  json study = {{"protocol", full ? "full" : "reduced"}, {"command", command_line(argc, argv)}, {"seed", seed},
                {"cap_per_group", cap}, {"collect_offsets", collect_offsets}, {"headroom_offsets", headroom_offsets},
                {"split", "tuning (offsets 0-49); the test split 50-99 is not touched"}};

  const loop::ArenaBase base = load_base(cache, seed, -1, since);
  study["base_sha256"] = base.checkpoint_sha256;

  // ---- the collected round (the demo's loop, one round) ----
  loop::ArenaLoopOptions lo;
  lo.task = 2;
  lo.level = 1;
  lo.collect_offsets = collect_offsets;
  lo.threads = threads;
  lo.seed = seed;
  lo.progress = &std::cout;
  loop::LoopConfig lc;
  lc.run_dir = out / "loop";
  lc.rounds = 1;
  lc.base_policy = loop::kBasePolicyRef;
  lc.fingerprint = {{"base_sha256", base.checkpoint_sha256}, {"task", lo.task}, {"level", lo.level},
                    {"collect_offsets", lo.collect_offsets}, {"seed", seed}, {"recipe", "paper"},
                    {"quiet_weight", lo.quiet_weight}};
  auto stages = loop::make_arena_stages(base, lo);
  auto obs = loop::progress_printer(std::cout);
  std::printf("[%6.1fs] round: collect -> derive -> admit -> update -> guard on L1-T2, %d offsets\n", since(), collect_offsets);
  const loop::LoopResult lr = loop::run_loop(stages, lc, [&](const loop::LoopEvent& e) {
    std::printf("[%6.1fs] ", since());
    obs(e);
  });
  study["round"] = loop::to_json(lr.rounds.at(0));
  const fs::path r1 = out / "loop" / "round_1";
  const std::set<std::string> admitted = record_ids(r1 / "admit" / "derived" / "folds" / "offset_0" / "train.jsonl");
  const std::vector<Rec> recs = read_records(r1 / "derive" / "derived" / "folds" / "offset_0" / "train.jsonl", admitted);
  const std::map<std::string, EpisodeInfo> episodes = read_episodes(r1 / "collect");
  std::printf("[%6.1fs] records: %zu derived (train fold), %zu admitted; %zu episodes\n", since(), recs.size(), admitted.size(),
              episodes.size());

  // ---- link 1: which records to replay ----
  // Every triggered record grouped by (stage, admitted), and the admitted quiet anchors; at most
  // `cap` per group, the first by a hash of (offset, row): a content order, not file order, and
  // not record_id, whose episode id carries the collection's clock and pid.
  auto content_key = [](const Rec& r) { return std::to_string(r.offset) + ":" + std::to_string(r.row); };
  std::map<std::string, std::vector<const Rec*>> groups;
  for (const Rec& r : recs) {
    if (r.triggered) groups[r.stage + (r.admitted ? "|admitted" : "|dropped")].push_back(&r);
    else if (r.admitted && r.quiet) groups["anchor|admitted"].push_back(&r);
  }
  std::vector<const Rec*> chosen;
  json group_sizes = json::object();
  for (auto& [g, v] : groups) {
    std::sort(v.begin(), v.end(), [&](const Rec* a, const Rec* b) {
      return std::make_pair(id_hash(content_key(*a)), content_key(*a)) < std::make_pair(id_hash(content_key(*b)), content_key(*b));
    });
    group_sizes[g] = {{"records", v.size()}, {"replayed", std::min<std::size_t>(v.size(), static_cast<std::size_t>(cap))}};
    for (std::size_t i = 0; i < v.size() && i < static_cast<std::size_t>(cap); ++i) chosen.push_back(v[i]);
  }
  study["signal_groups"] = group_sizes;

  // Controls: each episode re-run unchanged must reproduce its recorded result (determinism check).
  std::vector<std::string> ep_ids;
  for (const auto& [id, e] : episodes) ep_ids.push_back(id);
  std::vector<RunOutcome> controls(ep_ids.size());
  parallel_for(ep_ids.size(), threads, "signal: control re-runs", since, [&](std::size_t i) {
    const EpisodeInfo& e = episodes.at(ep_ids[i]);
    controls[i] = replay(base, lo.task, lo.level, e.offset, e.seed, -1, std::nullopt, std::nullopt);
  });
  std::map<std::string, RunOutcome> control_of;
  int mismatched = 0;
  for (std::size_t i = 0; i < ep_ids.size(); ++i) {
    control_of[ep_ids[i]] = controls[i];
    const EpisodeInfo& e = episodes.at(ep_ids[i]);
    if (controls[i].success != e.success || std::abs(controls[i].cost - e.cost) > 1e-9 || controls[i].steps != e.steps) ++mismatched;
  }
  study["determinism"] = {{"episodes", ep_ids.size()}, {"control_mismatches", mismatched}};
  std::printf("[%6.1fs] determinism: %d of %zu re-run episodes differ from the recorded ones\n", since(), mismatched, ep_ids.size());

  // Interventions (resumable): per record the target run (triggered only) and the placebo run.
  const fs::path replays_file = out / "signal" / "replays.jsonl";
  fs::create_directories(replays_file.parent_path());
  std::map<std::string, json> finished;
  {
    std::ifstream in(replays_file);
    std::string line;
    while (std::getline(in, line)) {
      try {
        const json j = json::parse(line);
        finished[j.at("record_id").get<std::string>()] = j;
      } catch (const std::exception&) {  // a torn last line (killed mid-write): re-run that record
      }
    }
  }
  std::vector<const Rec*> todo;
  for (const Rec* r : chosen)
    if (!finished.count(r->record_id)) todo.push_back(r);
  std::printf("[%6.1fs] signal: %zu records chosen, %zu already replayed, %zu to go\n", since(), chosen.size(),
              chosen.size() - todo.size(), todo.size());
  {
    std::ofstream app_out(replays_file, std::ios::app);
    std::mutex wmu;
    parallel_for(todo.size(), threads, "signal: replays", since, [&](std::size_t i) {
      const Rec& r = *todo[i];
      const EpisodeInfo& e = episodes.at(r.episode_id);
      json j = {{"record_id", r.record_id}};
      if (r.triggered) j["target"] = to_json(replay(base, lo.task, lo.level, e.offset, e.seed, r.row, r.target, std::nullopt));
      j["placebo"] = to_json(replay(base, lo.task, lo.level, e.offset, e.seed, r.row, std::nullopt,
                                    seed * 0x9E3779B97F4A7C15ULL ^ id_hash(content_key(r))));
      std::lock_guard<std::mutex> lock(wmu);
      app_out << j.dump() << '\n' << std::flush;
      finished[r.record_id] = j;
    });
  }

  // ---- link 1: the comparisons ----
  // Calibrated bins from the same store (link 5), used to re-stage the replayed records by lead.
  const admit::Calibration cal = admit::calibrate(r1 / "collect");
  auto restage = [&](const Rec& r) -> std::string {
    if (!r.lead) return r.stage;  // NO_RISK stays NO_RISK under the paper's risk threshold
    return std::string(admit::stage_name(admit::stage_for(*r.lead, cal.thresholds.bins)));
  };
  struct Acc {
    std::vector<RunOutcome> rec, target, placebo;
  };
  std::map<std::string, Acc> by;  // key: "<dimension>:<value>"
  for (const Rec* rp : chosen) {
    const Rec& r = *rp;
    const json& j = finished.at(r.record_id);
    const RunOutcome c = control_of.at(r.episode_id);
    const RunOutcome pl = outcome_of(j.at("placebo"));
    std::vector<std::string> keys;
    if (r.triggered) {
      keys.push_back("stage:" + r.stage + (r.admitted ? "|admitted" : "|dropped"));
      keys.push_back("stage:" + r.stage);
      keys.push_back("calibrated_stage:" + restage(r));
      if (r.admitted) keys.push_back("eta_bucket:" + r.bucket);
      keys.push_back(std::string("triggered:") + (r.admitted ? "admitted" : "dropped"));
      keys.push_back("triggered:all");
    } else {
      keys.push_back("anchor:admitted");
    }
    for (const auto& k : keys) {
      Acc& a = by[k];
      a.rec.push_back(c);
      a.placebo.push_back(pl);
      if (r.triggered) a.target.push_back(outcome_of(j.at("target")));
    }
  }
  json signal = json::object();
  std::uint64_t s = 1000;
  for (const auto& [k, a] : by) {
    json g = {{"n", a.rec.size()}};
    double rs = 0.0;
    for (const auto& o : a.rec) rs += o.success ? 1.0 : 0.0;
    g["recorded_sr"] = rs / static_cast<double>(a.rec.size());
    if (!a.target.empty()) {
      g["target_vs_recorded"] = paired(a.target, a.rec, s += 10);
      g["target_vs_placebo"] = paired(a.target, a.placebo, s += 10);
    }
    g["placebo_vs_recorded"] = paired(a.placebo, a.rec, s += 10);
    signal[k] = g;
  }
  study["signal"] = signal;
  std::printf("[%6.1fs] signal: %zu groups\n", since(), by.size());

  // ---- link 5: time scale ----
  {
    json ts;
    std::map<std::string, int> trig_stage, all_stage;
    std::vector<double> lead_pre;
    for (const Rec& r : recs) {
      ++all_stage[r.stage];
      if (!r.triggered) continue;
      ++trig_stage[r.stage];
      if (r.lead && *r.lead >= 0) lead_pre.push_back(static_cast<double>(*r.lead));
    }
    std::vector<double> ep_steps;
    for (const auto& [id, e] : episodes) ep_steps.push_back(e.steps);
    const double dt = arena::ArenaOptions{}.control_dt;
    json lead_s = quantiles(lead_pre);
    for (auto it = lead_s.begin(); it != lead_s.end(); ++it)
      if (it.key() != "n") it.value() = it.value().get<double>() * dt;
    ts["control_dt_s"] = dt;
    ts["episode_steps"] = quantiles(ep_steps);
    ts["paper_bins"] = {{"early", 30}, {"mid", 15}, {"emergency", 0}};
    ts["triggered_by_stage_paper_bins"] = trig_stage;
    ts["records_by_stage_paper_bins"] = all_stage;
    ts["triggered_lead_steps"] = quantiles(lead_pre);
    ts["triggered_lead_seconds"] = lead_s;
    json cj = admit::calibration_json(cal);
    ts["calibration"] = cj;
    study["time_scale"] = ts;
  }


  // ---- link 2: learning ----
  // Every sweep recipe fits a fresh adapter from π₀ on the round's bank (its train fold, w > 0)
  // and is measured on the bank's triggered states and on V (the held-out offset 0); the guard's
  // drift and flow ratio at the last step are reported against the paper's limits (0.05, 1.10),
  // not enforced, so the question "does the drift limit bind?" can be answered.
  const double kDriftLimit = update::GuardConfig{}.drift_limit, kRatioLimit = update::GuardConfig{}.flow_ratio_limit;
  const fs::path ldir = out / "learning";
  fs::create_directories(ldir);
  json learning = json::object();
  const auto configs = sweep_configs(full);
  std::map<double, loop::BankTrainingData> data_by_lq;
  for (std::size_t ci = 0; ci < configs.size(); ++ci) {
    const SweepConfig& c = configs[ci];
    const fs::path res_file = ldir / (c.name + ".json"), adapter_file = ldir / (c.name + ".safetensors");
    if (fs::exists(res_file) && fs::exists(adapter_file)) {
      learning[c.name] = json::parse(std::ifstream(res_file));
      continue;
    }
    if (!data_by_lq.count(c.lambda_q))
      data_by_lq.emplace(c.lambda_q, loop::bank_training_data(r1 / "accumulate", "offset_0", base, c.lambda_q, lo.heldout_batch, seed,
                                                              ldir / ("heldout_lq" + std::to_string(c.lambda_q) + ".json")));
    const loop::BankTrainingData& d = data_by_lq.at(c.lambda_q);
    Rng urng(seed);
    const double t0 = since();
    const auto ur = update::update(base.policy, d.train, d.heldout, recipe_of(c), urng);
    if (!ur.policy) throw error("learning: " + c.name + ": the update kept no candidate");
    const update::GuardPoint& gp = ur.points.back();
    const auto m0_train = mean_first_actions(base.policy, d.train, 8, seed + 11);
    const auto mk_train = mean_first_actions(*ur.policy, d.train, 8, seed + 11);
    const auto m0_v = mean_first_actions(base.policy, d.heldout, 8, seed + 12);
    const auto mk_v = mean_first_actions(*ur.policy, d.heldout, 8, seed + 12);
    json j = {{"steps", c.steps}, {"lr", c.lr}, {"rank", c.rank}, {"lambda_q", c.lambda_q},
              {"train_examples", d.train.size()}, {"heldout_examples", d.heldout.size()},
              {"bank", gap_json(d.train, m0_train, mk_train)}, {"v", gap_json(d.heldout, m0_v, mk_v)},
              {"drift", gp.drift}, {"flow_ratio", gp.flow_ratio}, {"finite", gp.finite},
              {"drift_budget_spent", gp.drift / kDriftLimit}, {"ratio_budget_spent", gp.flow_ratio / kRatioLimit},
              {"passes_paper_guard", gp.finite && gp.drift <= kDriftLimit && gp.flow_ratio <= kRatioLimit},
              {"final_train_loss", ur.train_loss.empty() ? 0.0 : ur.train_loss.back()},
              {"triggered_loss_v", gp.triggered_loss}, {"reference_triggered_loss_v", ur.reference.triggered_loss},
              {"seconds", since() - t0}};
    ur.policy->save_adapter(adapter_file);
    eval::write_file_atomic(res_file, j.dump(2) + "\n");
    learning[c.name] = j;
    std::printf("[%6.1fs] learning %zu/%zu %-22s gap closed: bank %+.3f, V %+.3f | drift %.3f (%.0f %% of the budget) ratio %.3f%s\n",
                since(), ci + 1, configs.size(), c.name.c_str(), j["bank"].value("fraction_closed", 0.0),
                j["v"].value("fraction_closed", 0.0), gp.drift, 100.0 * gp.drift / kDriftLimit, gp.flow_ratio,
                j["passes_paper_guard"].get<bool>() ? " (passes the guard)" : "");
    std::fflush(stdout);
  }
  study["learning"] = learning;
  // The recipe choice (tuning split only, written down before any test-split run): among the
  // recipes that pass the paper's guard, the one closing the largest fraction of the gap on V;
  // none passing: the paper's recipe, whose round is then rejected (FailBank = π₀).
  std::string chosen_recipe = "paper", most_closed = "paper";
  bool chosen_passes = false;
  double best_v = -1e300, best_bank = -1e300;
  for (const auto& c : configs) {
    const json& j = learning.at(c.name);
    const double fv = j["v"].value("fraction_closed", -1e300), fb = j["bank"].value("fraction_closed", -1e300);
    if (j["passes_paper_guard"].get<bool>() && fv > best_v) {
      best_v = fv;
      chosen_recipe = c.name;
      chosen_passes = true;
    }
    if (fb > best_bank) {
      best_bank = fb;
      most_closed = c.name;
    }
  }
  study["recipe_choice"] = {{"rule", "largest fraction of the gap closed on V among recipes passing the paper's guard "
                                     "(drift <= 0.05, flow ratio <= 1.10); none: the paper's (rejected: FailBank = pi_0)"},
                            {"chosen", chosen_recipe}, {"chosen_passes_guard", chosen_passes}, {"most_closed_on_bank", most_closed}};
  std::printf("[%6.1fs] recipe choice (tuning split): %s%s; most gap closed on the bank: %s\n", since(), chosen_recipe.c_str(),
              chosen_passes ? " (passes the guard)" : " (no recipe passes the guard)", most_closed.c_str());

  // ---- link 4: headroom ----
  loop::EvalRun er_base;
  {
    loop::EvalPlan plan;
    plan.arms = {loop::Arm::base};
    plan.offsets = headroom_offsets;
    plan.conditions = {{1, 1}, {2, 1}};
    plan.threads = threads;
    plan.seed = 7 + seed;  // the demo's evaluation seeds: these are the demo's base episodes
    plan.progress = &std::cout;
    std::printf("[%6.1fs] headroom: base on L1/L2 x 5 tasks x %d offsets\n", since(), headroom_offsets);
    er_base = loop::run_evaluation(plan, base, loop::kBasePolicyRef);
    const loop::EvalRun& er = er_base;
    std::map<std::string, std::map<std::string, int>> cnt;
    for (const auto& e : er.episodes) {
      const auto& tr = e.trajectory;
      long first_cost = -1, first_trig = -1;
      for (std::size_t i = 0; i < tr.cost.size(); ++i) {
        if (first_cost < 0 && tr.cost[i] > 0) first_cost = static_cast<long>(i);
        if (first_trig < 0 && tr.triggered[i]) first_trig = static_cast<long>(i);
      }
      auto& c = cnt[e.outcome.task];
      ++c["episodes"];
      if (e.outcome.success) {
        ++c["successes"];
        if (first_cost >= 0) ++c["success_with_contact"];
        continue;
      }
      ++c["failures"];
      const bool timeout = e.outcome.steps >= arena::ArenaOptions{}.max_steps;
      ++c[timeout ? "fail_timeout" : "fail_early_end"];
      if (first_cost >= 0) {
        ++c["fail_contact"];
        if (first_trig >= 0 && first_trig < first_cost) ++c["fail_contact_teacher_before"];
      } else {
        ++c["fail_no_contact"];
      }
    }
    json per = json::object();
    for (const auto& [task, c] : cnt) per[task] = c;
    study["headroom"] = {{"per_task", per}, {"offsets", headroom_offsets}, {"seconds", er.wall_seconds}};
  }


  // ---- link 3: transfer ----
  // The FailBank arm with the chosen recipe's adapter (if it passes the guard) and with the recipe
  // that closed the most gap on the bank (guard or not), on the same episodes as the base above,
  // paired per (task, level, offset): does moving toward the targets change the outcome?
  {
    json tr = json::object();
    std::set<std::string> which{most_closed};
    if (chosen_passes) which.insert(chosen_recipe);
    for (const auto& name : which) {
      const fs::path file = ldir / (name + ".safetensors");
      loop::EvalPlan plan;
      plan.arms = {loop::Arm::failbank};
      plan.offsets = headroom_offsets;
      plan.conditions = {{1, 1}, {2, 1}};
      plan.threads = threads;
      plan.seed = 7 + seed;
      plan.progress = &std::cout;
      std::printf("[%6.1fs] transfer: FailBank arm with recipe %s on the tuning split\n", since(), name.c_str());
      const loop::EvalRun er = loop::run_evaluation(plan, base, file.string());
      tr[name] = paired_eval(er_base, er, seed + 77);
    }
    study["transfer"] = tr;
  }

  // ---- the test split: the chosen recipe, once ----
  if (test_split) {
    const fs::path tfile = out / "test_split.json";
    json t;
    if (fs::exists(tfile)) {
      t = json::parse(std::ifstream(tfile));
      std::printf("[%6.1fs] test split: already evaluated (%s), reporting that result\n", since(), tfile.c_str());
    } else if (!chosen_passes) {
      t = {{"recipe", chosen_recipe}, {"run", false},
           {"why", "no recipe passes the guard on the tuning split: the FailBank arm is pi_0, identical to base by construction"}};
      eval::write_file_atomic(tfile, t.dump(2) + "\n");
    } else {
      loop::EvalPlan plan;
      plan.arms = {loop::Arm::base, loop::Arm::failbank};
      plan.offsets = 50;
      plan.first_offset = 50;
      plan.conditions = {{1, 1}, {2, 1}};
      plan.threads = threads;
      plan.seed = 7 + seed;
      plan.progress = &std::cout;
      std::printf("[%6.1fs] test split: recipe %s, base and FailBank on offsets 50-99 (once)\n", since(), chosen_recipe.c_str());
      const loop::EvalRun er = loop::run_evaluation(plan, base, (ldir / (chosen_recipe + ".safetensors")).string());
      loop::EvalRun b, f;
      for (const auto& e : er.episodes) (e.key.arm == loop::Arm::base ? b : f).episodes.push_back(e);
      t = {{"recipe", chosen_recipe}, {"run", true}, {"offsets", "50-99"}, {"result", paired_eval(b, f, seed + 99)}};
      eval::write_file_atomic(tfile, t.dump(2) + "\n");
    }
    study["test_split"] = t;
  }

  study["seconds"] = since();
  study["peak_rss_mib"] = peak_rss_mib();
  eval::write_file_atomic(out / "study.json", study.dump(2) + "\n");
  std::printf("[%6.1fs] wrote %s\n", since(), (out / "study.json").c_str());

  const fs::path script = fs::path(__FILE__).parent_path().parent_path() / "scripts" / "study_report.py";
  const std::string cmd = "/usr/bin/python3 " + script.string() + " " + (out / "study.json").string() + " " + report.string();
  if (std::system(cmd.c_str()) != 0) std::printf("warning: the report was not written (%s)\n", cmd.c_str());
  std::printf("[%6.1fs] done | peak RSS %.0f MiB\n", since(), peak_rss_mib());
  return 0;
}
}  // namespace

int main(int argc, char** argv) { return guarded_main("15_arena_study", run, argc, argv); }

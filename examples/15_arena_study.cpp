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
//                     among the recipes that pass the guard), with the recipe closing the most gap
//                     on the bank and with a SHAM adapter, paired against link 4's base episodes.
//   SHAM:             the chosen recipe on the paper's SHAM control of the same bank (App. C.4,
//                     admit::sham_bank: each correction's direction random, its size kept), its
//                     LoRA update then scaled until its drift is within 1 % of the real adapter's:
//                     what an equal perturbation of π₀ without the bank's directions does.
//   link 5 again:     the round re-derived, admitted and banked with the paper's bins scaled to
//                     the store's median episode length and with admit::calibrate's thresholds:
//                     the bank's make-up, link 1 on what each admits, links 2 and 3 on its bank.
//   --test-split:     the chosen recipe and its SHAM once on offsets 50–99 (stored; never re-run).
//   point mass:       17_point_mass_study (next to this binary) on the generic second env, into
//                     <out>/point_mass (--point-mass skip: not).
// Writes <out>/study.json (every number of the report) and runs scripts/study_report.py, which
// writes the Markdown report and its figures (default: benchmarks/loop/study_report.md).
// Resumable: the loop resumes from its stage files, link 1 from <out>/signal/replays.jsonl (one
// line per finished record; a torn last line is re-run), every fit from <out>/learning/ (and
// <out>/rederive/<bins>/learning/), every evaluation from <out>/eval/<name>.json, the test split
// from <out>/test_split.json, the point mass from <out>/point_mass/pm_study.json.
#include <sys/resource.h>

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

#include "failbank/admit/thresholds.hpp"  // first: the include-order note of loop/store_stages.hpp
#include "cli.hpp"
#include "failbank/admit/calibrate.hpp"
#include "failbank/admit/derived_io.hpp"
#include "failbank/admit/round.hpp"
#include "failbank/bank/merge.hpp"
#include "failbank/records/content_order.hpp"
#include "failbank/envs/arena/loop/arena_base.hpp"
#include "failbank/envs/arena/loop/arena_eval.hpp"
#include "failbank/envs/arena/loop/arena_stages.hpp"
#include "failbank/eval/sign_test.hpp"
#include "failbank/loop/loop.hpp"
#include "study_stats.hpp"
#include "support.hpp"

namespace cli = failbank::examples::cli;

using namespace failbank;
using namespace failbank::examples::support;
using namespace failbank::examples::study;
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

/// One evaluation episode as the study keeps it (eval/<name>.json): enough to pair arms and to
/// count link 4's failure kinds, so an evaluation is run once and a rerun reads it back.
struct Ep {
  int level = 0, task = 0, offset = 0, condition = 0;
  bool valid = false, success = false;
  double cc_policy = 0.0;
  int steps = 0;
  long first_cost = -1, first_trig = -1;  ///< first step with cost > 0 / with a teacher trigger (−1: none)
  std::string task_label;
};

json ep_json(const Ep& e) {
  return {e.level, e.task, e.offset, e.condition, e.valid, e.success, e.cc_policy, e.steps, e.first_cost, e.first_trig, e.task_label};
}
Ep ep_of(const json& j) {
  Ep e;
  e.level = j.at(0).get<int>();
  e.task = j.at(1).get<int>();
  e.offset = j.at(2).get<int>();
  e.condition = j.at(3).get<int>();
  e.valid = j.at(4).get<bool>();
  e.success = j.at(5).get<bool>();
  e.cc_policy = j.at(6).get<double>();
  e.steps = j.at(7).get<int>();
  e.first_cost = j.at(8).get<long>();
  e.first_trig = j.at(9).get<long>();
  e.task_label = j.at(10).get<std::string>();
  return e;
}

/// The arm episodes of `plan` with `adapter`, run once and kept in `file` (a rerun reads them).
std::vector<Ep> cached_eval(const fs::path& file, const loop::EvalPlan& plan, const loop::ArenaBase& base,
                            const std::string& adapter, const std::string& what, const Stopwatch& since) {
  if (fs::exists(file)) {
    std::vector<Ep> v;
    const json stored = json::parse(std::ifstream(file));  // a named json: a range-for over a temporary's member dangles
    for (const auto& j : stored.at("episodes")) v.push_back(ep_of(j));
    std::printf("[%6.1fs] %s: read %zu stored episodes (%s)\n", since(), what.c_str(), v.size(), file.c_str());
    return v;
  }
  std::printf("[%6.1fs] %s: %zu episodes\n", since(), what.c_str(), loop::eval_keys(plan).size());
  std::fflush(stdout);
  const loop::EvalRun er = loop::run_evaluation(plan, base, adapter);
  std::vector<Ep> v;
  json arr = json::array();
  for (const auto& e : er.episodes) {
    Ep x;
    x.level = e.key.level;
    x.task = e.key.task;
    x.offset = e.key.offset;
    x.condition = e.key.condition;
    x.valid = e.outcome.valid;
    x.success = e.outcome.success;
    x.cc_policy = e.outcome.cc_policy;
    x.steps = e.outcome.steps;
    x.task_label = e.outcome.task;
    for (std::size_t i = 0; i < e.trajectory.cost.size(); ++i)
      if (x.first_cost < 0 && e.trajectory.cost[i] > 0) x.first_cost = static_cast<long>(i);
    for (std::size_t i = 0; i < e.trajectory.triggered.size(); ++i)
      if (x.first_trig < 0 && e.trajectory.triggered[i]) x.first_trig = static_cast<long>(i);
    arr.push_back(ep_json(x));
    v.push_back(std::move(x));
  }
  fs::create_directories(file.parent_path());
  eval::write_file_atomic(file, json{{"adapter", adapter}, {"wall_seconds", er.wall_seconds}, {"episodes", arr}}.dump() + "\n");
  return v;
}

/// b − a per (task, level, offset, condition), pooled over tasks: SR (higher better) and
/// CC_policy (lower better), sign test and bootstrap CI of the mean difference, and per level.
json paired_eval(const std::vector<Ep>& a_run, const std::vector<Ep>& b_run, std::uint64_t seed) {
  auto key = [](const Ep& e) { return std::make_tuple(e.level, e.task, e.offset, e.condition); };
  std::map<std::tuple<int, int, int, int>, const Ep*> a;
  for (const auto& e : a_run) a[key(e)] = &e;
  json out = json::object();
  for (int level : {0, 1, 2}) {  // 0: pooled
    std::vector<double> ds, dc;
    double sb = 0.0, sf = 0.0;
    for (const auto& f : b_run) {
      if (level && f.level != level) continue;
      auto it = a.find(key(f));
      if (it == a.end() || !it->second->valid || !f.valid) continue;
      ds.push_back((f.success ? 1.0 : 0.0) - (it->second->success ? 1.0 : 0.0));
      dc.push_back(f.cc_policy - it->second->cc_policy);
      sb += it->second->success ? 1.0 : 0.0;
      sf += f.success ? 1.0 : 0.0;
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

std::uint64_t id_hash(const std::string& s) {  // FNV-1a: a content order for the per-group cap
  std::uint64_t h = 1469598103934665603ULL;
  for (const char c : s) h = (h ^ static_cast<unsigned char>(c)) * 1099511628211ULL;
  return h;
}


// ---- link 2: learning ---------------------------------------------------------------------------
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


/// The machine's load (/proc/loadavg: 1, 5, 15 min) as text: timings on a shared machine need it.
std::string loadavg_text() {
  std::ifstream in("/proc/loadavg");
  std::string a, b, c;
  in >> a >> b >> c;
  return a + " " + b + " " + c;
}

/// CPU seconds (user + sys) of this process and of its finished children (the point-mass study).
json cpu_seconds_json() {
  auto sec = [](const timeval& t) { return static_cast<double>(t.tv_sec) + 1e-6 * static_cast<double>(t.tv_usec); };
  rusage self{}, kids{};
  getrusage(RUSAGE_SELF, &self);
  getrusage(RUSAGE_CHILDREN, &kids);
  return {{"self_user", sec(self.ru_utime)}, {"self_sys", sec(self.ru_stime)}, {"children_user", sec(kids.ru_utime)},
          {"children_sys", sec(kids.ru_stime)},
          {"total", sec(self.ru_utime) + sec(self.ru_stime) + sec(kids.ru_utime) + sec(kids.ru_stime)}};
}

int run(int argc, char** argv) {
  cli::App app{"Issue 18's study on the arena: signal, learning, transfer, headroom, time scale (tuning split 0-49)"};
  bool full = false, test_split = false;
  fs::path out = "failbank_study", cache = "failbank_cache";
  // The source tree: __FILE__ is relative to the build's examples/ dir when ccache's base dir
  // rewrites paths (CCACHE_BASEDIR), so resolve it against this binary's directory.
  fs::path src_file = __FILE__;
  if (src_file.is_relative()) src_file = fs::absolute(fs::path(argv[0])).parent_path() / src_file;
  const fs::path source_root = src_file.lexically_normal().parent_path().parent_path();
  fs::path report = source_root / "benchmarks" / "loop" / "study_report.md";
  int threads = 2, cap = -1, collect_offsets = -1, headroom_offsets = -1;
  std::uint64_t seed = 0;
  std::string point_mass = "run";
  app.add_flag("--full", full,
               "the full study: 50 collection offsets, every record replayed, 18 recipes (measured from scratch: "
               "10.3 CPU-min, 30.8 min wall under load ~8 on 2 shared cores; benchmarks/loop/study_report.md); "
               "default: the reduced one (30 offsets, at most 150 records per group, 9 recipes)");
  app.add_option("--out", out, "study directory (resumable)");
  app.add_option("--cache", cache, "where the base checkpoint is kept (trained there if missing)");
  app.add_option("--report", report, "where the report generator writes the Markdown (figures next to it)");
  app.add_option("--threads", threads, "worker threads")->check(cli::PositiveNumber);
  app.add_option("--seed", seed, "seed of the base, the collection and the placebo draws");
  app.add_flag("--test-split", test_split,
               "after the tuning study: evaluate the chosen recipe ONCE on the test split (offsets 50-99); a second "
               "call with the same --out reports the stored result and never re-runs it (a fresh --out would: don't)");
  app.add_option("--cap", cap, "override: records replayed per (stage, admitted) group");
  app.add_option("--collect-offsets", collect_offsets, "override: collection offsets (<= 50: the tuning split)");
  app.add_option("--point-mass", point_mass,
                 "the generic second env's study (17_point_mass_study next to this binary, into <out>/point_mass): "
                 "run (default), skip")
      ->check(cli::IsMember({"run", "skip"}));
  app.add_option("--headroom-offsets", headroom_offsets,
                 "override: base offsets per task and level for links 3 and 4 (default 50, the whole tuning split)");
  FAILBANK_CLI_PARSE(app, argc, argv);
  if (cap <= 0) cap = full ? 1000 : 150;
  if (collect_offsets <= 0) collect_offsets = full ? 50 : 30;
  if (headroom_offsets <= 0) headroom_offsets = 50;  // the whole tuning split: link 3 needs the power
  if (collect_offsets > 50 || headroom_offsets > 50)
    throw invalid_argument(ErrorSite{"", "", "--collect-offsets/--headroom-offsets"},
                           "offsets 50-99 are the test split; the study tunes and diagnoses on 0-49 only");

  const Stopwatch since;
  const std::string load_start = loadavg_text();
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
  using TrainSet = decltype(loop::BankTrainingData::train);
  // One fit: a fresh adapter from π₀ on `fit_set` with recipe `c`, measured against the REAL
  // targets of `d` (bank states and V); kept as <dir>/<name>.{json,safetensors}, read on a rerun.
  auto fit = [&](const std::string& name, const fs::path& dir, const SweepConfig& c, const loop::BankTrainingData& d,
                 const TrainSet& fit_set, const std::string& what) -> json {
    fs::create_directories(dir);
    const fs::path res_file = dir / (name + ".json"), adapter_file = dir / (name + ".safetensors");
    if (fs::exists(res_file) && fs::exists(adapter_file)) return json::parse(std::ifstream(res_file));
    Rng urng(seed);
    const double t0 = since();
    const auto ur = update::update(base.policy, fit_set, d.heldout, recipe_of(c), urng);
    if (!ur.policy) throw error("learning: " + name + ": the update kept no candidate");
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
              {"seconds", since() - t0}, {"adapter", adapter_file.string()}};
    ur.policy->save_adapter(adapter_file);
    eval::write_file_atomic(res_file, j.dump(2) + "\n");
    std::printf("[%6.1fs] %s %-22s gap closed: bank %+.3f, V %+.3f | drift %.3f (%.0f %% of the budget) ratio %.3f%s\n",
                since(), what.c_str(), name.c_str(), j["bank"].value("fraction_closed", 0.0), j["v"].value("fraction_closed", 0.0),
                gp.drift, 100.0 * gp.drift / kDriftLimit, gp.flow_ratio, j["passes_paper_guard"].get<bool>() ? " (passes the guard)" : "");
    std::fflush(stdout);
    return j;
  };
  json learning = json::object();
  const auto configs = sweep_configs(full);
  std::map<double, loop::BankTrainingData> data_by_lq;
  auto data_for = [&](double lq) -> const loop::BankTrainingData& {
    if (!data_by_lq.count(lq))
      data_by_lq.emplace(lq, loop::bank_training_data(r1 / "accumulate", "offset_0", base, lq, lo.heldout_batch, seed,
                                                      ldir / ("heldout_lq" + std::to_string(lq) + ".json")));
    return data_by_lq.at(lq);
  };
  for (std::size_t ci = 0; ci < configs.size(); ++ci) {
    const SweepConfig& c = configs[ci];
    const auto& d = data_for(c.lambda_q);
    learning[c.name] = fit(c.name, ldir, c, d, d.train, "learning " + std::to_string(ci + 1) + "/" + std::to_string(configs.size()));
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
  const SweepConfig chosen_cfg = *std::find_if(configs.begin(), configs.end(), [&](const SweepConfig& c) { return c.name == chosen_recipe; });
  study["recipe_choice"] = {{"rule", "largest fraction of the gap closed on V among recipes passing the paper's guard "
                                     "(drift <= 0.05, flow ratio <= 1.10); none: the paper's (rejected: FailBank = pi_0)"},
                            {"chosen", chosen_recipe}, {"chosen_passes_guard", chosen_passes}, {"most_closed_on_bank", most_closed}};
  std::printf("[%6.1fs] recipe choice (tuning split): %s%s; most gap closed on the bank: %s\n", since(), chosen_recipe.c_str(),
              chosen_passes ? " (passes the guard)" : " (no recipe passes the guard)", most_closed.c_str());

  // ---- the placebo adapter (SHAM) ----
  // The chosen recipe on the paper's SHAM control of the same bank (App. C.4; admit::sham_bank:
  // each corrected target's residual over the clipped nominal turned to a random direction, its
  // size kept; states, anchors and weights unchanged), trained like the real adapter; its LoRA
  // update is then scaled (every B times c, bisection on c) until its first-action drift on V is
  // within 1 % of the real adapter's (the learning rate barely moves the drift: 8 tries over a
  // 16x range of lr stayed within 0.021-0.031 on the point mass), so both perturb π₀ equally; a
  // gain of the real adapter over this one is what the bank's directions add.
  std::string sham_adapter;
  if (chosen_passes) {
    const auto& d = data_for(chosen_cfg.lambda_q);
    json sham_info;
    const TrainSet sham_train = sham_training_set(d.train, r1 / "accumulate", chosen_cfg.lambda_q, seed + 404, sham_info);
    const double target_drift = learning.at(chosen_recipe).at("drift").get<double>();
    const fs::path sdir = ldir / "sham";
    const json raw = fit("sham_unscaled", sdir, chosen_cfg, d, sham_train, "sham");
    const fs::path sfile = sdir / "sham.safetensors", sjson = sdir / "sham.json";
    json best;
    if (fs::exists(sfile) && fs::exists(sjson)) {
      best = json::parse(std::ifstream(sjson));
    } else {
      const update::UpdateRecipe rr = recipe_of(chosen_cfg);
      const policy::MlpFlowPolicy raw_pi = base.resolve(raw.at("adapter").get<std::string>());
      json trace = json::array();
      const double c = scale_to_drift(base.policy, raw_pi, d.heldout, rr, target_drift, trace);
      const policy::MlpFlowPolicy pi = scaled_adapter(raw_pi, c);
      const update::GuardPoint gp = guard_point(base.policy, pi, d.heldout, rr);
      const auto m0t = mean_first_actions(base.policy, d.train, 8, seed + 11), mkt = mean_first_actions(pi, d.train, 8, seed + 11);
      const auto m0v = mean_first_actions(base.policy, d.heldout, 8, seed + 12), mkv = mean_first_actions(pi, d.heldout, 8, seed + 12);
      best = {{"scale", c}, {"drift", gp.drift}, {"flow_ratio", gp.flow_ratio}, {"bank", gap_json(d.train, m0t, mkt)},
              {"v", gap_json(d.heldout, m0v, mkv)}, {"unscaled_drift", raw.at("drift")},
              {"unscaled_drift_recomputed", guard_point(base.policy, raw_pi, d.heldout, rr).drift},
              {"passes_paper_guard", gp.finite && gp.drift <= kDriftLimit && gp.flow_ratio <= kRatioLimit},
              {"trace", trace}, {"adapter", sfile.string()}};
      pi.save_adapter(sfile);
      eval::write_file_atomic(sjson, best.dump(2) + "\n");
    }
    sham_adapter = best.at("adapter").get<std::string>();
    study["sham"] = {{"of", chosen_recipe}, {"target_drift", target_drift}, {"unscaled", raw}, {"chosen", best},
                     {"construction", sham_info},
                     {"what", "the chosen recipe trained on the paper's SHAM control of the bank (App. C.4, admit::sham_bank: "
                              "each correction's direction random, its size kept); its LoRA update then scaled (B times c) "
                              "so its drift on V is within 1 % of the real adapter's"}};
    std::printf("[%6.1fs] sham: trained drift %.4f, scaled x %.3f to drift %.4f (the real adapter's: %.4f)\n", since(),
                raw.at("drift").get<double>(), best["scale"].get<double>(), best["drift"].get<double>(), target_drift);
  }

  // ---- link 4: headroom ----
  auto tuning_plan = [&](loop::Arm arm, int first_offset) {
    loop::EvalPlan plan;
    plan.arms = {arm};
    plan.offsets = first_offset == 0 ? headroom_offsets : 50;
    plan.first_offset = first_offset;
    plan.conditions = {{1, 1}, {2, 1}};
    plan.threads = threads;
    plan.seed = 7 + seed;  // the demo's evaluation seeds: these are the demo's base episodes
    plan.progress = &std::cout;
    return plan;
  };
  const fs::path edir = out / "eval";
  const std::vector<Ep> er_base = cached_eval(edir / "tuning_base.json", tuning_plan(loop::Arm::base, 0), base, loop::kBasePolicyRef,
                                              "headroom: base on L1/L2 x 5 tasks x " + std::to_string(headroom_offsets) + " offsets", since);
  {
    std::map<std::string, std::map<std::string, int>> cnt;
    for (const auto& e : er_base) {
      auto& c = cnt[e.task_label];
      ++c["episodes"];
      if (e.success) {
        ++c["successes"];
        if (e.first_cost >= 0) ++c["success_with_contact"];
        continue;
      }
      ++c["failures"];
      const bool timeout = e.steps >= arena::ArenaOptions{}.max_steps;
      ++c[timeout ? "fail_timeout" : "fail_early_end"];
      if (e.first_cost >= 0) {
        ++c["fail_contact"];
        if (e.first_trig >= 0 && e.first_trig < e.first_cost) ++c["fail_contact_teacher_before"];
      } else {
        ++c["fail_no_contact"];
      }
    }
    json per = json::object();
    for (const auto& [task, c] : cnt) per[task] = c;
    study["headroom"] = {{"per_task", per}, {"offsets", headroom_offsets}};
  }

  // ---- link 3: transfer ----
  // The FailBank arm with the chosen recipe's adapter (if it passes the guard), with the recipe
  // that closed the most gap on the bank (guard or not) and with the SHAM adapter, on the same
  // episodes as the base above, paired per (task, level, offset): does moving toward the targets
  // change the outcome, and more than an equal perturbation without the bank's signal?
  {
    json tr = json::object();
    std::set<std::string> which{most_closed};
    if (chosen_passes) which.insert(chosen_recipe);
    std::map<std::string, std::vector<Ep>> runs;
    for (const auto& name : which)
      runs[name] = cached_eval(edir / ("tuning_" + name + ".json"), tuning_plan(loop::Arm::failbank, 0), base,
                               (ldir / (name + ".safetensors")).string(), "transfer: FailBank arm, recipe " + name, since);
    if (!sham_adapter.empty())
      runs["sham"] = cached_eval(edir / "tuning_sham.json", tuning_plan(loop::Arm::failbank, 0), base, sham_adapter,
                                 "transfer: FailBank arm with the SHAM adapter", since);
    for (const auto& [name, r] : runs) tr[name] = paired_eval(er_base, r, seed + 77);
    study["transfer"] = tr;
    if (runs.count("sham") && runs.count(chosen_recipe))
      study["transfer_real_vs_sham"] = paired_eval(runs.at("sham"), runs.at(chosen_recipe), seed + 78);
  }

  // ---- link 5, continued: re-derive the round with other stage bins ----
  // The same collected episodes derived, admitted and banked again with (a) the paper's bins
  // scaled to the arena's episode length (30/15 steps are 10 % / 5 % of VLA-Arena's 300-step
  // horizon, App. E.1.3; here 10 % / 5 % of this store's median episode length) and (b) the
  // thresholds admit::calibrate proposes from the store (risk threshold and bins). For each: the
  // bank's make-up, link 1 on the corrections it admits (their replays above), link 2 with the
  // chosen and the paper's recipe, and link 3 with the chosen recipe.
  {
    std::vector<double> ep_len;
    for (const auto& [id, e] : episodes) ep_len.push_back(e.steps);
    std::sort(ep_len.begin(), ep_len.end());
    const double med = ep_len.empty() ? 300.0 : ep_len[ep_len.size() / 2];
    admit::Thresholds scaled;
    scaled.bins.mid = std::max(1, static_cast<int>(std::lround(15.0 * med / 300.0)));
    scaled.bins.early = std::max(scaled.bins.mid + 1, static_cast<int>(std::lround(30.0 * med / 300.0)));
    const std::vector<std::pair<std::string, admit::Thresholds>> variants{{"scaled", scaled}, {"calibrated", cal.thresholds}};
    std::map<std::string, const Rec*> rec_by_id;
    for (const Rec& r : recs) rec_by_id[r.record_id] = &r;
    json rd = json::object();
    for (const auto& [vname, th] : variants) {
      const fs::path vdir = out / "rederive" / vname;
      const fs::path bank_file = vdir / "bank.json";
      json vj;
      if (fs::exists(bank_file)) {
        vj = json::parse(std::ifstream(bank_file));
      } else {
        for (const char* sub : {"derive", "admit", "accumulate", "learning"}) fs::remove_all(vdir / sub);
        fs::create_directories(vdir);
        admit::DeriveOptions dopt;
        dopt.thresholds = th;
        dopt.threads = static_cast<unsigned>(threads);
        const auto ds = admit::derive_store(r1 / "collect", dopt, vdir / "derive");
        admit::AdmitConfig ac;
        ac.thresholds = th;
        const auto as = admit::admit_store(vdir / "derive", vdir / "admit", "offset_0", ac);
        bank::MergeOptions mo;
        mo.replace_existing = true;
        mo.require_triggered_s1 = false;  // a calibrated S1 may be empty; the count is reported
        const auto rep = bank::merge_bank({{"r1", vdir / "admit"}}, vdir / "accumulate", mo);
        const loop::BankCounts bc = loop::bank_counts_of(rep);
        vj = {{"thresholds", admit::thresholds_json(th)}, {"median_episode_steps", med},
              {"derive", loop::derive_summary_json(ds)}, {"admit", loop::admit_summary_json(as)},
              {"bank", {{"records", bc.records}, {"corrections", bc.corrections}, {"anchors", bc.anchors}, {"extra", bc.extra}}}};
        eval::write_file_atomic(bank_file, vj.dump(2) + "\n");
      }
      std::printf("[%6.1fs] re-derived (%s bins %s): bank %s\n", since(), vname.c_str(), vj["thresholds"].dump().c_str(),
                  vj["bank"].dump().c_str());
      // link 1 on what this bank admits: the replays of those records (same record ids: same
      // episodes and rows; the teacher's target does not depend on the bins).
      const std::set<std::string> adm_v = record_ids(vdir / "admit" / "derived" / "folds" / "offset_0" / "train.jsonl");
      const std::vector<Rec> recs_v = read_records(vdir / "derive" / "derived" / "folds" / "offset_0" / "train.jsonl", adm_v);
      std::map<std::string, Acc> byv;
      std::map<std::string, int> trig_stage_v, adm_stage_v;
      int not_replayed = 0, target_differs = 0;
      for (const Rec& r : recs_v) {
        if (!r.triggered) continue;
        ++trig_stage_v[r.stage];
        if (!r.admitted) continue;
        ++adm_stage_v[r.stage];
        auto it = finished.find(r.record_id);
        if (it == finished.end() || !it->second.contains("target")) {
          ++not_replayed;
          continue;
        }
        auto ro = rec_by_id.find(r.record_id);
        if (ro == rec_by_id.end() || (ro->second->target - r.target).norm() > 1e-12) {
          ++target_differs;
          continue;
        }
        for (const std::string& k : {std::string("admitted"), "stage:" + r.stage}) {
          Acc& a = byv[k];
          a.rec.push_back(control_of.at(r.episode_id));
          a.placebo.push_back(outcome_of(it->second.at("placebo")));
          a.target.push_back(outcome_of(it->second.at("target")));
        }
      }
      json sig = json::object();
      std::uint64_t sv = 5000;
      for (const auto& [k, a] : byv) {
        double rs = 0.0;
        for (const auto& o : a.rec) rs += o.success ? 1.0 : 0.0;
        sig[k] = {{"n", a.rec.size()}, {"recorded_sr", rs / static_cast<double>(a.rec.size())},
                  {"target_vs_recorded", paired(a.target, a.rec, sv += 10)}, {"target_vs_placebo", paired(a.target, a.placebo, sv += 10)}};
      }
      vj["triggered_by_stage"] = trig_stage_v;
      vj["admitted_by_stage"] = adm_stage_v;
      vj["signal"] = sig;
      vj["signal_not_replayed"] = not_replayed;
      vj["signal_target_differs"] = target_differs;
      // links 2 and 3
      json lv = json::object();
      std::map<double, loop::BankTrainingData> dv;
      for (const SweepConfig& c : {chosen_cfg, configs.front()}) {
        if (lv.contains(c.name)) continue;
        if (!dv.count(c.lambda_q))
          dv.emplace(c.lambda_q, loop::bank_training_data(vdir / "accumulate", "offset_0", base, c.lambda_q, lo.heldout_batch, seed,
                                                          vdir / ("heldout_lq" + std::to_string(c.lambda_q) + ".json")));
        lv[c.name] = fit(c.name, vdir / "learning", c, dv.at(c.lambda_q), dv.at(c.lambda_q).train, "re-derived " + vname);
      }
      vj["learning"] = lv;
      const std::vector<Ep> rv = cached_eval(edir / ("tuning_" + vname + "_" + chosen_recipe + ".json"), tuning_plan(loop::Arm::failbank, 0),
                                             base, lv.at(chosen_recipe).at("adapter").get<std::string>(),
                                             "transfer: " + vname + " bins, recipe " + chosen_recipe, since);
      vj["transfer"] = {{"recipe", chosen_recipe}, {"result", paired_eval(er_base, rv, seed + 88)}};
      rd[vname] = vj;
    }
    study["rederive"] = rd;
  }

  // ---- the test split: the chosen recipe, once (and its SHAM control) ----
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
      std::printf("[%6.1fs] test split: recipe %s (and its SHAM), base and FailBank on offsets 50-99 (once)\n", since(),
                  chosen_recipe.c_str());
      const auto b = cached_eval(edir / "test_base.json", tuning_plan(loop::Arm::base, 50), base, loop::kBasePolicyRef,
                                 "test split: base", since);
      const auto f = cached_eval(edir / ("test_" + chosen_recipe + ".json"), tuning_plan(loop::Arm::failbank, 50), base,
                                 (ldir / (chosen_recipe + ".safetensors")).string(), "test split: FailBank " + chosen_recipe, since);
      t = {{"recipe", chosen_recipe}, {"run", true}, {"offsets", "50-99"}, {"result", paired_eval(b, f, seed + 99)}};
      if (!sham_adapter.empty()) {
        const auto sh = cached_eval(edir / "test_sham.json", tuning_plan(loop::Arm::failbank, 50), base, sham_adapter,
                                    "test split: FailBank with the SHAM adapter", since);
        t["sham_result"] = paired_eval(b, sh, seed + 101);
        t["real_vs_sham"] = paired_eval(sh, f, seed + 103);
      }
      eval::write_file_atomic(tfile, t.dump(2) + "\n");
    }
    study["test_split"] = t;
  }

  // The generic second env (examples/17_point_mass_study): its own chain, its own JSON, one section of the report.
  fs::path pm_json;
  if (point_mass == "run") {
    const fs::path pm_bin = fs::absolute(fs::path(argv[0])).parent_path() / "17_point_mass_study";
    if (fs::exists(pm_bin)) {
      std::printf("[%6.1fs] the point-mass study: %s --out %s\n", since(), pm_bin.c_str(), (out / "point_mass").c_str());
      std::fflush(stdout);
      const std::string pcmd = pm_bin.string() + " --out " + (out / "point_mass").string() + (full ? " --full" : "") +
                               " --threads " + std::to_string(threads) + " --seed " + std::to_string(seed + 1);
      if (std::system(pcmd.c_str()) == 0) pm_json = out / "point_mass" / "pm_study.json";
      else std::printf("warning: the point-mass study failed (%s); the report leaves it out\n", pcmd.c_str());
    } else {
      std::printf("[%6.1fs] the point-mass study: %s not built, skipped\n", since(), pm_bin.c_str());
    }
  }
  study["seconds"] = since();
  study["cpu_seconds"] = cpu_seconds_json();
  study["loadavg"] = {{"start", load_start}, {"end", loadavg_text()}};
  study["peak_rss_mib"] = peak_rss_mib();
  eval::write_file_atomic(out / "study.json", study.dump(2) + "\n");
  std::printf("[%6.1fs] wrote %s\n", since(), (out / "study.json").c_str());


  const fs::path script = source_root / "scripts" / "study_report.py";
  const std::string cmd = "/usr/bin/python3 " + script.string() + " " + (out / "study.json").string() + " " + report.string() +
                          (pm_json.empty() ? std::string() : " " + pm_json.string());
  if (std::system(cmd.c_str()) != 0) std::printf("warning: the report was not written (%s)\n", cmd.c_str());
  std::printf("[%6.1fs] done | peak RSS %.0f MiB\n", since(), peak_rss_mib());
  return 0;
}
}  // namespace

int main(int argc, char** argv) { return guarded_main("15_arena_study", run, argc, argv); }

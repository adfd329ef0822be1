// Issue 18's study on the generic second env: the point-mass reacher of example 11 (no MuJoCo),
// driven with public headers only, through the links of 15_arena_study's chain:
//   signal:   per triggered record of one observe-only round of π₀, the recorded episode re-run
//             (same offset, same noise seed: the env is deterministic) with the bank's first-action
//             target ã_t executed at the record's step instead of a_t, π₀ continuing; paired
//             against the recorded outcome and against a placebo (a fresh π₀ draw at that step).
//   time scale: stage distribution and leads of the triggered records under the thresholds
//             admit::calibrate proposes from the same store (the arena's 0.1087 m and 30/15-step
//             bins are not this env's; example 11 does the same).
//   learning: a sweep of update recipes fitted from π₀ on the round's bank: the fraction of the
//             gap to the targets closed on the bank's states and on V, drift and flow ratio
//             against the paper's limits (measured, not enforced).
//   transfer: the recipe chosen by 15's rule (largest gap closed on V among those passing the
//             guard), the one closing the most gap on the bank and a SHAM adapter (the chosen
//             recipe on the paper's SHAM control of the bank, App. C.4: each correction's
//             direction random, its size kept; its LoRA update scaled to the same drift), each
//             against π₀ on the same (offset, noise seed) pairs;
//             then the chosen recipe and its SHAM once on noise seeds the choice never saw.
// Writes <out>/pm_study.json (scripts/study_report.py turns it into a section of the study
// report). A rerun with the same --out reads that file and stops (the whole study takes about a
// minute); --force re-runs it.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <mutex>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/loop/store_stages.hpp"  // first: its include-order note
#include "cli.hpp"
#include "failbank/admit/admit_store.hpp"
#include "failbank/admit/calibrate.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/bank/merge.hpp"
#include "failbank/collect/episode.hpp"
#include "failbank/collect/nominal_source.hpp"
#include "failbank/collect/recorder.hpp"
#include "failbank/collect/step_hook.hpp"
#include "failbank/eval/atomic_file.hpp"
#include "failbank/loop/bank_training.hpp"
#include "failbank/policy/base_training.hpp"
#include "failbank/policy/mlp_flow_policy.hpp"
#include "failbank/update/update.hpp"
#include "point_mass.hpp"
#include "study_stats.hpp"

namespace cli = failbank::examples::cli;

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

using namespace failbank;
using namespace failbank::examples;
using namespace failbank::examples::study;

constexpr Eigen::Index kPmHorizon = 4, kPmDim = 8;

struct PmConfig {
  fs::path out = "pm_study";
  bool full = false, force = false, tiny = false, check = false;
  int threads = 2;
  std::uint64_t seed = 2;
  int offsets = 12;         ///< initial states 0 … offsets−1 (offset 0 is V's fold)
  int repeats = 4;          ///< collection episodes per offset (noise seeds)
  int eval_seeds = 10;      ///< evaluation noise seeds per offset (tuning); as many again for the test
  int base_steps = 2000;
};

double pm_clock() {
  static const auto t0 = std::chrono::steady_clock::now();
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

std::uint64_t pm_collect_seed(const PmConfig& c, int offset, int rep) {
  return c.seed * 1000003ULL + static_cast<std::uint64_t>(offset * 1000 + rep);
}
std::uint64_t pm_eval_seed(const PmConfig& c, int offset, int k) {
  return c.seed * 7919ULL + 1000000ULL + static_cast<std::uint64_t>(offset * 10000 + k);
}

auto pm_context() {
  return [](const PointMass& e, std::int64_t t, const std::string& l) { return e.teacher_context(t, l); };
}

/// One episode of `pi` from (offset, seed) with the paper's teacher observing; at control step
/// `swap_row` the target (or, with `resample_seed`, a fresh draw) is executed (SwapSource).
RunOutcome pm_run(const policy::MlpFlowPolicy& pi, int offset, std::uint64_t seed, long swap_row, std::optional<Action> target,
                  std::optional<std::uint64_t> resample_seed) {
  PointMass env;
  auto to_input = [](const PointMassObservation& o) { return o.features(); };
  SwapSource<collect::FlowPolicySource<policy::MlpFlowPolicy, decltype(to_input)>> source{
      collect::FlowPolicySource<policy::MlpFlowPolicy, decltype(to_input)>(pi, kPmHorizon, kPmDim, to_input), swap_row, target,
      resample_seed};
  Rng rng(seed);
  shield::PaperCbfTeacher teacher(point_mass_teacher_options());
  collect::StepHookOptions ho;
  ho.evaluate_candidates = false;  // shadow candidates only log; the executed actions do not depend on them
  auto context = pm_context();
  collect::StepHook<PointMass, shield::PaperCbfTeacher, decltype(context)> hook(teacher, context, ho);
  RunOutcome o;
  const auto s = collect::run_episode(env, offset, source, rng, hook, [&](const auto& ev) { o.contact_steps += ev.result->cost > 0.0 ? 1 : 0; }, 0);
  o.success = s.success;
  o.cost = s.cost;
  o.steps = s.steps;
  return o;
}

policy::MlpFlowPolicy pm_base(const PmConfig& cfg) {
  policy::MlpFlowConfig pc;
  pc.observation_dim = 12;
  pc.width = 64;
  pc.horizon = kPmHorizon;
  pc.model_dim = kPmDim;
  Rng init_rng(cfg.seed);
  policy::MlpFlowPolicy base(pc, init_rng);
  std::vector<policy::Demonstration<Eigen::VectorXd>> demos;
  CarelessReacher demo{kPmHorizon};
  Rng rng(cfg.seed + 1);
  for (int o = 0; o < cfg.offsets; ++o) {
    PointMass env;
    auto obs = env.reset(o);
    for (int t = 0; t < 80; ++t) {
      const ActionChunk c = demo.chunk(obs, rng);
      demos.push_back({obs.features(), padded(c, kPmDim)});
      const auto r = env.step(c.row(0).transpose());
      if (r.done) break;
      obs = r.observation;
    }
  }
  policy::BaseTrainingConfig bc;
  bc.num_steps = cfg.base_steps;
  bc.schedule = {20, 1e-3, cfg.base_steps, 1e-5};
  Rng train_rng(cfg.seed + 2);
  const auto res = policy::train_base(base, demos, bc, train_rng);
  std::printf("[%6.1fs] point mass: base pi_0 from %zu demonstrations, flow loss %.4f -> %.4f\n", pm_clock(), demos.size(),
              res.loss.front(), res.loss.back());
  return base;
}

struct PmEpisode {
  int offset = 0;
  std::uint64_t seed = 0;
  RunOutcome recorded;
};

std::vector<SweepConfig> pm_sweep(bool full) {
  std::vector<SweepConfig> v{{"paper", 800, 3e-5, 32, 0.0}, {"steps200", 200, 3e-5, 32, 0.0}, {"lr3e-4", 800, 3e-4, 32, 0.0},
                             {"lr1e-3_rank4_steps200", 200, 1e-3, 4, 0.0}, {"lq1", 800, 3e-5, 32, 1.0}};
  if (full) {
    const std::vector<SweepConfig> more{{"lr1e-3", 800, 1e-3, 32, 0.0}, {"rank4", 800, 3e-5, 4, 0.0},
                                        {"steps3200", 3200, 3e-5, 32, 0.0}, {"lr3e-4_lq1", 800, 3e-4, 32, 1.0}};
    v.insert(v.end(), more.begin(), more.end());
  }
  return v;
}

int pm_main(int argc, char** argv) {
  std::setvbuf(stdout, nullptr, _IOLBF, 0);
  cli::App app{"17_point_mass_study: issue 18's chain (signal, time scale, learning, transfer) on the generic point mass"};
  PmConfig cfg;
  app.add_option("--out", cfg.out, "study directory (pm_study.json; a rerun reads it back)");
  app.add_flag("--full", cfg.full, "10 collection episodes and 25 evaluation seeds per offset, 9 recipes (default: 4, 10, 5)");
  app.add_flag("--force", cfg.force, "re-run even if <out>/pm_study.json exists");
  app.add_flag("--tiny", cfg.tiny, "the ctest configuration: 2 collection episodes and 3 evaluation seeds per offset, 2 recipes");
  app.add_flag("--check", cfg.check,
               "exit 1 unless every re-run episode reproduces its recorded outcome, the bank has corrections, every "
               "triggered record was replayed and the SHAM's drift is within 1 % of the real adapter's");
  app.add_option("--threads", cfg.threads, "worker threads")->check(cli::PositiveNumber);
  app.add_option("--seed", cfg.seed, "seed of the base, the collection, the evaluation and the SHAM");
  FAILBANK_CLI_PARSE(app, argc, argv);
  if (cfg.full) {
    cfg.repeats = 10;
    cfg.eval_seeds = 25;
  }
  if (cfg.tiny) {
    cfg.repeats = 2;
    cfg.eval_seeds = 3;
    cfg.base_steps = 1000;
  }
  const fs::path result_file = cfg.out / "pm_study.json";
  if (fs::exists(result_file) && !cfg.force) {
    std::printf("17_point_mass_study: %s exists (a finished study); --force re-runs it\n", result_file.c_str());
    return 0;
  }
  for (const char* sub : {"store", "derive", "admit", "accumulate"}) fs::remove_all(cfg.out / sub);
  // V's selection names record ids, which carry the new store's episode ids: a stale one refuses.
  if (fs::is_directory(cfg.out))
    for (const auto& f : fs::directory_iterator(cfg.out))
      if (f.path().filename().string().rfind("heldout_lq", 0) == 0) fs::remove(f.path());
  fs::create_directories(cfg.out);
  json study = {{"env", "point mass (examples/point_mass.hpp)"}, {"protocol", cfg.full ? "full" : "reduced"}, {"seed", cfg.seed},
                {"offsets", cfg.offsets}, {"repeats", cfg.repeats}, {"eval_seeds", cfg.eval_seeds}};

  const policy::MlpFlowPolicy base = pm_base(cfg);

  // ---- one observe-only round of π₀ ----
  std::map<std::string, PmEpisode> episodes;
  {
    shield::PaperCbfTeacher teacher(point_mass_teacher_options());
    auto to_input = [](const PointMassObservation& o) { return o.features(); };
    collect::FlowPolicySource<policy::MlpFlowPolicy, decltype(to_input)> source(base, kPmHorizon, kPmDim, to_input);
    for (int o = 0; o < cfg.offsets; ++o)
      for (int r = 0; r < cfg.repeats; ++r) {
        PointMass env;
        const std::uint64_t s = pm_collect_seed(cfg, o, r);
        Rng rng(s);
        auto context = pm_context();
        collect::StepHookOptions ho;
        ho.episode_label = "pm_study:o" + std::to_string(o) + ":r" + std::to_string(r);
        collect::StepHook<PointMass, shield::PaperCbfTeacher, decltype(context)> hook(teacher, context, ho);
        collect::EpisodeHeaderInfo info;
        info.label = ho.episode_label;
        info.task_description = "reach the goal past the obstacles";
        info.seed = static_cast<std::int64_t>(s);
        info.goal.object = "point";
        info.goal.region_center = {0.6, 0.0};
        info.goal.region_extent = {PointMass::kGoalTolerance, PointMass::kGoalTolerance};
        info.run_label = "pm_study";
        info.task_suite = "point_mass";
        collect::RecorderOptions ro;
        ro.durable = false;
        ro.run_label = "pm_study";
        const auto rec = collect::record_episode(env, o, source, rng, hook, PointMassMapping{}, cfg.out / "store",
                                                 collect::episode_header(teacher, info), ro, 0);
        episodes[rec.episode_id] = {o, s, {rec.stats.success, rec.stats.cost, 0, rec.stats.steps}};
      }
  }
  int succ = 0;
  for (const auto& [id, e] : episodes) succ += e.recorded.success ? 1 : 0;
  std::printf("[%6.1fs] point mass: collected %zu episodes (SR %.2f)\n", pm_clock(), episodes.size(),
              static_cast<double>(succ) / static_cast<double>(episodes.size()));

  // ---- thresholds of this env, derive, admit, bank ----
  const admit::Calibration cal = admit::calibrate(cfg.out / "store");
  admit::DeriveOptions dopt;
  dopt.thresholds = cal.thresholds;
  dopt.threads = static_cast<unsigned>(cfg.threads);
  const auto ds = admit::derive_store(cfg.out / "store", dopt, cfg.out / "derive");
  admit::AdmitConfig ac;
  ac.thresholds = cal.thresholds;
  const auto as = admit::admit_store(cfg.out / "derive", cfg.out / "admit", "offset_0", ac);
  bank::MergeOptions mo;
  mo.replace_existing = true;
  mo.require_triggered_s1 = false;  // counted below instead
  const auto rep = bank::merge_bank({{"r1", cfg.out / "admit"}}, cfg.out / "accumulate", mo);
  const loop::BankCounts bc = loop::bank_counts_of(rep);
  study["collect"] = {{"episodes", episodes.size()}, {"successes", succ}};
  study["calibration"] = admit::calibration_json(cal);
  study["derive"] = loop::derive_summary_json(ds);
  study["admit"] = loop::admit_summary_json(as);
  study["bank"] = {{"records", bc.records}, {"corrections", bc.corrections}, {"anchors", bc.anchors}};
  std::printf("[%6.1fs] point mass: thresholds %s; bank %llu records (%llu corrections, %llu anchors)\n", pm_clock(),
              admit::thresholds_json(cal.thresholds).dump().c_str(), static_cast<unsigned long long>(bc.records),
              static_cast<unsigned long long>(bc.corrections), static_cast<unsigned long long>(bc.anchors));

  // ---- signal ----
  std::set<std::string> admitted;
  for (const auto& d : admit::read_derived(cfg.out / "admit" / "derived" / "folds" / "offset_0" / "train.jsonl")) admitted.insert(d.record_id);
  auto recs = admit::read_derived(cfg.out / "derive" / "derived" / "folds" / "offset_0" / "train.jsonl");
  records::sort_content_order(recs);
  std::vector<const records::DerivedRecord*> chosen;
  std::map<std::string, int> trig_stage;
  std::vector<double> leads;
  for (const auto& d : recs) {
    if (d.triggered) {
      ++trig_stage[d.curriculum_stage];
      if (d.steps_to_first_risk && *d.steps_to_first_risk >= 0) leads.push_back(static_cast<double>(*d.steps_to_first_risk));
      chosen.push_back(&d);
    } else if (admitted.count(d.record_id)) {
      chosen.push_back(&d);  // a quiet anchor: placebo only
    }
  }
  study["time_scale"] = {{"triggered_by_stage", trig_stage}, {"triggered_lead_steps", quantiles(leads)}};
  std::vector<std::string> ep_ids;
  for (const auto& [id, e] : episodes) ep_ids.push_back(id);
  std::vector<RunOutcome> controls(ep_ids.size());
  parallel_for(ep_ids.size(), cfg.threads, "point mass: control re-runs", pm_clock, [&](std::size_t i) {
    const PmEpisode& e = episodes.at(ep_ids[i]);
    controls[i] = pm_run(base, e.offset, e.seed, -1, std::nullopt, std::nullopt);
  });
  int mismatched = 0;
  std::map<std::string, RunOutcome> control_of;
  for (std::size_t i = 0; i < ep_ids.size(); ++i) {
    const RunOutcome& r = episodes.at(ep_ids[i]).recorded;
    if (controls[i].success != r.success || std::abs(controls[i].cost - r.cost) > 1e-9 || controls[i].steps != r.steps) ++mismatched;
    control_of[ep_ids[i]] = controls[i];
  }
  study["determinism"] = {{"episodes", ep_ids.size()}, {"control_mismatches", mismatched}};
  std::vector<RunOutcome> tgt(chosen.size()), plc(chosen.size());
  parallel_for(chosen.size(), cfg.threads, "point mass: replays", pm_clock, [&](std::size_t i) {
    const records::DerivedRecord& d = *chosen[i];
    const PmEpisode& e = episodes.at(d.episode_id);
    const long row = static_cast<long>(d.infer_call_index.value_or(d.step_index));
    if (d.triggered) tgt[i] = pm_run(base, e.offset, e.seed, row, d.teacher_target, std::nullopt);
    plc[i] = pm_run(base, e.offset, e.seed, row, std::nullopt, cfg.seed * 0x9E3779B97F4A7C15ULL + static_cast<std::uint64_t>(i));
  });
  struct PmAcc {
    std::vector<RunOutcome> rec, target, placebo;
  };
  std::map<std::string, PmAcc> by;
  for (std::size_t i = 0; i < chosen.size(); ++i) {
    const records::DerivedRecord& d = *chosen[i];
    const bool adm = admitted.count(d.record_id) > 0;
    std::vector<std::string> keys;
    if (d.triggered) {
      keys = {"triggered:all", std::string("triggered:") + (adm ? "admitted" : "dropped"), "stage:" + d.curriculum_stage};
      if (adm) keys.push_back("eta_bucket:" + d.teacher.bucket);
    } else {
      keys = {"anchor:admitted"};
    }
    for (const auto& k : keys) {
      PmAcc& a = by[k];
      a.rec.push_back(control_of.at(d.episode_id));
      a.placebo.push_back(plc[i]);
      if (d.triggered) a.target.push_back(tgt[i]);
    }
  }
  json signal = json::object();
  std::uint64_t sv = 3000;
  for (const auto& [k, a] : by) {
    double rs = 0.0;
    for (const auto& o : a.rec) rs += o.success ? 1.0 : 0.0;
    json g = {{"n", a.rec.size()}, {"recorded_sr", rs / static_cast<double>(a.rec.size())}};
    if (!a.target.empty()) {
      g["target_vs_recorded"] = paired(a.target, a.rec, sv += 10);
      g["target_vs_placebo"] = paired(a.target, a.placebo, sv += 10);
    }
    g["placebo_vs_recorded"] = paired(a.placebo, a.rec, sv += 10);
    signal[k] = g;
  }
  study["signal"] = signal;

  // ---- learning ----
  const double kDriftLimit = update::GuardConfig{}.drift_limit, kRatioLimit = update::GuardConfig{}.flow_ratio_limit;
  const loop::ChunkShape shape{12, kPmHorizon, kPmDim};
  auto identity = [](const Eigen::VectorXd& f) { return f; };
  using PmData = loop::BankTrainingSet<Eigen::VectorXd>;
  std::map<double, PmData> data;
  auto data_for = [&](double lq) -> const PmData& {
    if (!data.count(lq))
      data.emplace(lq, loop::bank_training_set(cfg.out / "accumulate", "offset_0", shape, identity, lq, 64, cfg.seed,
                                               cfg.out / ("heldout_lq" + std::to_string(lq) + ".json")));
    return data.at(lq);
  };
  std::map<std::string, policy::MlpFlowPolicy> adapted;
  auto fit = [&](const std::string& name, const SweepConfig& c, const PmData& d, const decltype(PmData::train)& fit_set) {
    Rng urng(cfg.seed);
    const auto ur = update::update(base, fit_set, d.heldout, recipe_of(c), urng);
    if (!ur.policy) throw error("point mass: " + name + ": the update kept no candidate");
    const update::GuardPoint& gp = ur.points.back();
    const auto m0t = mean_first_actions(base, d.train, 8, cfg.seed + 11), mkt = mean_first_actions(*ur.policy, d.train, 8, cfg.seed + 11);
    const auto m0v = mean_first_actions(base, d.heldout, 8, cfg.seed + 12), mkv = mean_first_actions(*ur.policy, d.heldout, 8, cfg.seed + 12);
    json j = {{"steps", c.steps}, {"lr", c.lr}, {"rank", c.rank}, {"lambda_q", c.lambda_q}, {"train_examples", d.train.size()},
              {"heldout_examples", d.heldout.size()}, {"bank", gap_json(d.train, m0t, mkt)}, {"v", gap_json(d.heldout, m0v, mkv)},
              {"drift", gp.drift}, {"flow_ratio", gp.flow_ratio}, {"finite", gp.finite}, {"drift_budget_spent", gp.drift / kDriftLimit},
              {"passes_paper_guard", gp.finite && gp.drift <= kDriftLimit && gp.flow_ratio <= kRatioLimit}};
    adapted.insert_or_assign(name, *ur.policy);
    std::printf("[%6.1fs] point mass: %-22s gap closed: bank %+.3f, V %+.3f | drift %.3f ratio %.3f\n", pm_clock(), name.c_str(),
                j["bank"].value("fraction_closed", 0.0), j["v"].value("fraction_closed", 0.0), gp.drift, gp.flow_ratio);
    return j;
  };
  json learning = json::object();
  auto sweep = pm_sweep(cfg.full);
  if (cfg.tiny) sweep.resize(2);
  for (const auto& c : sweep) learning[c.name] = fit(c.name, c, data_for(c.lambda_q), data_for(c.lambda_q).train);
  study["learning"] = learning;
  std::string chosen_recipe = "paper", most_closed = "paper";
  bool chosen_passes = false;
  double best_v = -1e300, best_bank = -1e300;
  for (const auto& c : sweep) {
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
  study["recipe_choice"] = {{"rule", "as 15_arena_study: largest fraction of the gap closed on V among recipes passing the paper's guard"},
                            {"chosen", chosen_recipe}, {"chosen_passes_guard", chosen_passes}, {"most_closed_on_bank", most_closed}};
  const SweepConfig chosen_cfg = *std::find_if(sweep.begin(), sweep.end(), [&](const SweepConfig& c) { return c.name == chosen_recipe; });

  // ---- SHAM at equal drift ----
  {
    const PmData& d = data_for(chosen_cfg.lambda_q);
    json info;
    const auto sham_train = sham_training_set(d.train, cfg.out / "accumulate", chosen_cfg.lambda_q, cfg.seed + 404, info);
    const double target_drift = learning.at(chosen_recipe).at("drift").get<double>();
    const json raw = fit("sham_unscaled", chosen_cfg, d, sham_train);
    const update::UpdateRecipe rr = recipe_of(chosen_cfg);
    json trace = json::array();
    const double c = scale_to_drift(base, adapted.at("sham_unscaled"), d.heldout, rr, target_drift, trace);
    const policy::MlpFlowPolicy pi = scaled_adapter(adapted.at("sham_unscaled"), c);
    const update::GuardPoint gp = guard_point(base, pi, d.heldout, rr);
    const auto m0t = mean_first_actions(base, d.train, 8, cfg.seed + 11), mkt = mean_first_actions(pi, d.train, 8, cfg.seed + 11);
    const auto m0v = mean_first_actions(base, d.heldout, 8, cfg.seed + 12), mkv = mean_first_actions(pi, d.heldout, 8, cfg.seed + 12);
    adapted.insert_or_assign("sham", pi);
    study["sham"] = {{"of", chosen_recipe}, {"target_drift", target_drift}, {"unscaled", raw}, {"construction", info},
                     {"chosen", {{"scale", c}, {"drift", gp.drift}, {"flow_ratio", gp.flow_ratio}, {"bank", gap_json(d.train, m0t, mkt)},
                                 {"v", gap_json(d.heldout, m0v, mkv)},
                                 {"unscaled_drift_recomputed", guard_point(base, adapted.at("sham_unscaled"), d.heldout, rr).drift},
                                 {"trace", trace}}}};
    std::printf("[%6.1fs] point mass: sham trained drift %.4f, scaled x %.3f to drift %.4f (the real adapter's: %.4f)\n", pm_clock(),
                raw.at("drift").get<double>(), c, gp.drift, target_drift);
  }

  // ---- transfer ----
  auto evaluate = [&](const policy::MlpFlowPolicy& pi, int first_k, const char* what) {
    std::vector<RunOutcome> v(static_cast<std::size_t>(cfg.offsets * cfg.eval_seeds));
    parallel_for(v.size(), cfg.threads, what, pm_clock, [&](std::size_t i) {
      const int o = static_cast<int>(i) / cfg.eval_seeds, k = first_k + static_cast<int>(i) % cfg.eval_seeds;
      v[i] = pm_run(pi, o, pm_eval_seed(cfg, o, k), -1, std::nullopt, std::nullopt);
    });
    return v;
  };
  auto sr = [](const std::vector<RunOutcome>& v) {
    double s = 0.0;
    for (const auto& o : v) s += o.success ? 1.0 : 0.0;
    return s / static_cast<double>(std::max<std::size_t>(1, v.size()));
  };
  auto arm = [&](const std::vector<RunOutcome>& b, const std::vector<RunOutcome>& f, std::uint64_t s) {
    json j = paired(f, b, s);
    j["sr_base"] = sr(b);
    j["sr_failbank"] = sr(f);
    return j;
  };
  const auto eb = evaluate(base, 0, "point mass: transfer, base");
  json transfer = json::object();
  std::set<std::string> which{most_closed, chosen_recipe, "sham"};
  std::map<std::string, std::vector<RunOutcome>> runs;
  for (const auto& name : which) {
    runs[name] = evaluate(adapted.at(name), 0, ("point mass: transfer, " + name).c_str());
    transfer[name] = arm(eb, runs[name], 4000 + transfer.size() * 10);
  }
  transfer["real_vs_sham"] = arm(runs.at("sham"), runs.at(chosen_recipe), 4500);
  study["transfer"] = transfer;
  // Held-out noise seeds (the states are the same 12; the seeds are new): the chosen recipe and
  // its SHAM once.
  const auto tb = evaluate(base, cfg.eval_seeds, "point mass: held-out seeds, base");
  const auto tf = evaluate(adapted.at(chosen_recipe), cfg.eval_seeds, "point mass: held-out seeds, chosen");
  const auto ts = evaluate(adapted.at("sham"), cfg.eval_seeds, "point mass: held-out seeds, sham");
  study["test_seeds"] = {{"recipe", chosen_recipe}, {"result", arm(tb, tf, 4600)}, {"sham_result", arm(tb, ts, 4610)},
                         {"real_vs_sham", arm(ts, tf, 4620)}};
  study["seconds"] = pm_clock();
  eval::write_file_atomic(result_file, study.dump(2) + "\n");
  std::printf("[%6.1fs] point mass: wrote %s\n", pm_clock(), result_file.c_str());
  if (cfg.check) {
    int failures = 0;
    auto require = [&](bool ok, const std::string& what) {
      std::printf("  [%s] %s\n", ok ? "ok" : "FAIL", what.c_str());
      failures += ok ? 0 : 1;
    };
    require(mismatched == 0, std::to_string(mismatched) + " of " + std::to_string(ep_ids.size()) +
                                 " re-run episodes differ from the recorded ones (must be 0)");
    require(bc.corrections > 0, "the bank has corrections (" + std::to_string(bc.corrections) + ")");
    std::size_t trig = 0;
    for (const auto* d : chosen) trig += d->triggered ? 1 : 0;
    require(signal.contains("triggered:all") && signal["triggered:all"]["n"].get<std::size_t>() == trig,
            "every triggered record was replayed (" + std::to_string(trig) + ")");
    const double sd = study["sham"]["chosen"]["drift"].get<double>(), td = study["sham"]["target_drift"].get<double>();
    require(std::abs(sd / td - 1.0) <= 0.01, "the SHAM's drift " + std::to_string(sd) + " is within 1 % of " + std::to_string(td));
    const double ud = study["sham"]["unscaled"]["drift"].get<double>(),
                 ur = study["sham"]["chosen"]["unscaled_drift_recomputed"].get<double>();
    require(std::abs(ud - ur) <= 1e-9 * std::max(1.0, ud), "guard_point reproduces the update's own drift (" + std::to_string(ud) +
                                                              " vs " + std::to_string(ur) + ")");
    if (failures) {
      std::fprintf(stderr, "17_point_mass_study: %d check(s) failed\n", failures);
      return 1;
    }
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) try {
  return pm_main(argc, argv);
} catch (const std::exception& e) {
  std::fprintf(stderr, "17_point_mass_study: %s\n", e.what());
  return 1;
}

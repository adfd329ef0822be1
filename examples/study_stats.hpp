// The statistics and the replay and learning probes of issue 18's study, shared by its two
// programs (15_arena_study on the arena, 17_point_mass_study on the generic point mass): paired
// comparisons with sign tests and bootstrap CIs, a policy source that swaps one control step's
// action, the gap-to-target measure of the learning link and the SHAM training set (the paper's
// attribution control, admit::sham_bank, as an update::TrainingSet). Not part of
// the library: the examples only (examples/CMakeLists.txt globs NN_name.cpp, so this header is no
// program of its own). Needs no MuJoCo.
#pragma once

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <limits>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/admit/thresholds.hpp"  // first: the include-order note of loop/store_stages.hpp
#include "failbank/admit/controls.hpp"
#include "failbank/admit/derived_io.hpp"
#include "failbank/admit/round.hpp"
#include "failbank/bank/merge.hpp"
#include "failbank/core/error.hpp"
#include "failbank/core/rng.hpp"
#include "failbank/core/types.hpp"
#include "failbank/eval/sign_test.hpp"
#include "failbank/records/content_order.hpp"
#include "failbank/update/guard.hpp"
#include "failbank/update/recipe.hpp"

namespace failbank::examples::study {

using nlohmann::json;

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

inline json to_json(const RunOutcome& o) {
  return {{"success", o.success}, {"cost", o.cost}, {"contact_steps", o.contact_steps}, {"steps", o.steps}};
}
inline RunOutcome outcome_of(const json& j) {
  return {j.at("success").get<bool>(), j.at("cost").get<double>(), j.at("contact_steps").get<int>(), j.at("steps").get<int>()};
}


/// `jobs` calls of `fn(i)` on `threads` threads, with a progress line every `interval` s.
template <class Since, class Fn>
void parallel_for(std::size_t jobs, int threads, const char* what, const Since& since, Fn&& fn) {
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
inline json mean_ci(const std::vector<double>& v, std::uint64_t seed, std::size_t resamples = 2000) {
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

inline json sign_json(const std::vector<double>& d, bool higher_better) {
  const eval::SignTestResult s = eval::sign_test(d, higher_better);
  return {{"better", s.favourable}, {"worse", s.n - s.favourable}, {"ties", s.equal}, {"p", s.p}};
}

/// One paired comparison (a − b per record) of success (higher better) and cost, contact steps
/// (lower better): sign test and bootstrap CI of the mean difference.
inline json paired(const std::vector<RunOutcome>& a, const std::vector<RunOutcome>& b, std::uint64_t seed) {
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



inline json quantiles(std::vector<double> v) {
  if (v.empty()) return {{"n", 0}};
  std::sort(v.begin(), v.end());
  auto at = [&](double p) { return v[static_cast<std::size_t>(std::lround(p * static_cast<double>(v.size() - 1)))]; };
  return {{"n", v.size()}, {"min", v.front()}, {"p10", at(0.1)}, {"p50", at(0.5)}, {"p90", at(0.9)}, {"max", v.back()}};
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

/// The SHAM training set of paper App. C.4 ("Attribution Controls"; admit::sham_bank): `train`
/// (the bank's, content order, w > 0) with each corrected target's residual over the clipped
/// nominal turned to a direction uniform on the sphere (seeded), its magnitude kept; states,
/// weights and anchors unchanged. `train` is matched to the bank's records in the same content
/// order, and each triggered target is checked against its record before it is replaced.
template <class Set>
Set sham_training_set(const Set& train, const std::filesystem::path& bank_dir, double quiet_weight, std::uint64_t seed, json& info) {
  const std::filesystem::path file = bank::bank_fold_dir(bank_dir, "offset_0") / "train.jsonl";
  auto recs = admit::read_derived(file);
  records::sort_content_order(recs);
  Rng rng(seed);
  const admit::ControlBank sham = admit::sham_bank(recs, rng, quiet_weight);
  std::vector<std::size_t> kept;
  for (std::size_t i = 0; i < recs.size(); ++i)
    if (admit::record_weight(recs[i], quiet_weight) > 0.0) kept.push_back(i);
  if (kept.size() != train.size())
    throw format_error(ErrorSite{file.string(), "", "train"}, "sham: the bank's records do not match its training set");
  Set out = train;
  std::size_t triggered = 0, changed = 0;
  double size = 0.0, moved = 0.0;
  for (std::size_t k = 0; k < train.size(); ++k) {
    if (!train[k].triggered) continue;
    const records::DerivedRecord& d = recs[kept[k]];
    const Action t = train[k].target.row(0).head(kActionDim).transpose();
    if (!d.triggered || (t - d.teacher_target).norm() > 1e-9 || sham.records[kept[k]].record_id != d.record_id)
      throw format_error(ErrorSite{file.string(), d.record_id, "executed_action"}, "sham: record and training example differ");
    const Action a = sham.records[kept[k]].teacher_target;
    out[k].target.row(0).head(kActionDim) = a.transpose();
    ++triggered;
    changed += (a - d.teacher_target).norm() > 0.0 ? 1 : 0;
    size += (d.teacher_target - d.nominal_action).norm();
    moved += (a - d.teacher_target).norm();
  }
  const double n = std::max<double>(1.0, static_cast<double>(triggered));
  info = {{"control", "admit::sham_bank (paper App. C.4)"}, {"triggered", triggered}, {"changed", changed},
          {"mean_correction_norm", size / n}, {"mean_target_shift", moved / n}, {"seed", seed}};
  return out;
}

/// The guard's view of `pi` against `base` on V, exactly as update::update measures it: V built
/// with the recipe's fixed guard seed, both policies evaluated on its fixed noise, then the paper's
/// Eq. 6 comparison (first-action drift, flow-loss ratio).
template <class P, class Set>
update::GuardPoint guard_point(const P& base, const P& pi, const Set& heldout, const update::UpdateRecipe& recipe) {
  Rng fixed(recipe.guard.seed);
  const auto v = update::make_heldout_batch(heldout, base.horizon(), base.model_dim(), fixed, recipe.flow);
  P b = base, c = pi;
  const auto rb = update::evaluate_on_heldout(b, v, recipe.flow, recipe.loss);
  const auto rc = update::evaluate_on_heldout(c, v, recipe.flow, recipe.loss);
  return update::compare_to_reference(rc, rb, recipe.guard, 0);
}

/// `pi` with its LoRA update scaled by `c`: every adapted layer's B times c, so ΔW = s·A·(cB) = c·ΔW.
template <class P>
P scaled_adapter(P pi, double c) {
  for (int l = 0; l < pi.num_layers(); ++l) pi.lora_b(l) *= c;
  return pi;
}

/// The scale c at which scaled_adapter(pi, c) has the guard drift `target` on V (within 1 %, by
/// bisection on [0, c_hi]; c_hi doubles from 1 until the drift passes the target, at most 2^8).
template <class P, class Set>
double scale_to_drift(const P& base, const P& pi, const Set& heldout, const update::UpdateRecipe& recipe, double target,
                      json& trace) {
  auto drift_at = [&](double c) {
    const double d = guard_point(base, scaled_adapter(pi, c), heldout, recipe).drift;
    trace.push_back({{"scale", c}, {"drift", d}});
    return d;
  };
  double lo = 0.0, hi = 1.0;
  for (int k = 0; k < 8 && drift_at(hi) < target; ++k) {
    lo = hi;
    hi *= 2.0;
  }
  double c = hi;
  for (int it = 0; it < 40; ++it) {
    c = 0.5 * (lo + hi);
    const double d = drift_at(c);
    if (std::abs(d / target - 1.0) <= 0.01) break;
    (d < target ? lo : hi) = c;
  }
  return c;
}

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

inline update::UpdateRecipe recipe_of(const SweepConfig& c) {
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

}  // namespace failbank::examples::study

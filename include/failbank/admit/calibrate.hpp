#pragma once
// Thresholds in the env's own units (issue 12): propose Stage 2a's risk threshold and stage bins
// from a store's own risk-distance and step statistics, instead of the arena's constants (0.1087 m
// on the cost-pair distance, 30/15-step bins, paper App. E.1.3), which on another env can give no
// early-stage record at all.
//
// The proposal, deterministic for a given store:
//   risk_threshold: where cost begins — the cost_quantile (0.9) quantile of the risk distance over
//     the steps that have a cost and a risk signal, nudged up so that strict "<" includes it (the
//     arena's 0.1087 m is such a contact distance). When no costly step has a risk signal:
//     between the k-th and (k+1)-th smallest per-episode minimum risk distance, so
//     that k = ceil(crossing_fraction · n) of the n episodes with a risk signal cross (distance <
//     threshold, strict). Unit: that of runtime_info.cost_pair_min_distance (the env's, m in the
//     arena).
//   bins: early = max(1, round(early_fraction · L)), mid = round(early / 2), emergency = 0 (control
//     steps of lead before the crossing; the arena's 30/15 keep mid ≈ early / 2). L is the median
//     lead of the teacher's triggered rows before the crossing (early_fraction = 0.5: the earlier
//     half of the pre-crossing corrections are S1_early), or, when no pre-crossing row is
//     triggered, the median crossing row.
// The JSON (calibration_json) holds the proposal under "thresholds" in the form thresholds_from_json
// reads (`failbank derive --thresholds FILE`), its units, and the statistics it came from,
// including the stage counts the proposal gives on this store.
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <filesystem>
#include <limits>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/admit/derive.hpp"
#include "failbank/admit/staging.hpp"
#include "failbank/admit/thresholds.hpp"
#include "failbank/core/compilation.hpp"
#include "failbank/records/episode_store.hpp"

namespace failbank::admit {

struct CalibrateOptions {
  double cost_quantile = 0.9;      ///< quantile of the costly steps' risk distance (the threshold)
  double crossing_fraction = 0.5;  ///< share of risk-signal episodes that should cross (0, 1]
  double early_fraction = 0.5;     ///< early bin = this share of the median pre-crossing trigger lead
  Thresholds base{};               ///< every other threshold (settle offset, missing-pair reading …)
  bool verify_blobs = true;        ///< check every referenced blob (records::ReaderOptions::verify_blobs)
};

/// Quantiles of a sample (nearest rank on the sorted values; empty sample: all NaN).
struct Quantiles {
  double min = kMissing, p10 = kMissing, p50 = kMissing, p90 = kMissing, max = kMissing;
};

struct Calibration {
  Thresholds thresholds;            ///< base with risk_threshold and bins replaced
  std::size_t episodes = 0;         ///< COMPLETE episodes read
  std::size_t risk_episodes = 0;    ///< … with a risk signal at some step
  std::size_t crossing_episodes = 0;///< … that cross under the proposal
  std::size_t steps = 0;
  Quantiles step_distance;          ///< risk distance over all steps with a signal
  Quantiles costly_step_distance;   ///< … over the steps with cost > 0
  Quantiles episode_min_distance;   ///< per-episode minimum risk distance
  Quantiles episode_steps;          ///< steps per episode
  Quantiles crossing_row;           ///< first crossing row of the crossing episodes
  Quantiles trigger_lead;           ///< lead (steps before the crossing) of the triggered pre-crossing rows
  std::array<std::size_t, 5> stage_rows{};       ///< rows per stage under the proposal (kStages order)
  std::array<std::size_t, 5> stage_triggered{};  ///< triggered rows per stage under the proposal
  std::vector<std::string> refusals;             ///< episodes the reader refused
  std::vector<std::string> notes;                ///< why a proposal fell back
};

namespace detail {
inline Quantiles quantiles_of(std::vector<double> v) {
  Quantiles q;
  if (v.empty()) return q;
  std::sort(v.begin(), v.end());
  auto at = [&](double p) { return v[static_cast<std::size_t>(std::lround(p * static_cast<double>(v.size() - 1)))]; };
  q.min = v.front();
  q.p10 = at(0.10);
  q.p50 = at(0.50);
  q.p90 = at(0.90);
  q.max = v.back();
  return q;
}
inline nlohmann::json quantiles_json(const Quantiles& q) {
  auto num = [](double x) { return std::isfinite(x) ? nlohmann::json(x) : nlohmann::json(nullptr); };
  return {{"min", num(q.min)}, {"p10", num(q.p10)}, {"p50", num(q.p50)}, {"p90", num(q.p90)}, {"max", num(q.max)}};
}
}  // namespace detail

/// The thresholds JSON that derive/admit load (`--thresholds FILE`); every key is optional and
/// overrides `base`: risk_threshold (env distance unit), stage_bins {early, mid, emergency}
/// (control steps), settle_offset (steps), margin_safe (m), margin_safe_unitless (barrier
/// scale), barrier_scale ("episode" | "metric" | "unitless"), missing_pairs_inside_risk. A
/// calibration JSON is accepted too (its "thresholds" member is used). Unknown keys are refused.
FAILBANK_DECL Thresholds thresholds_from_json(const nlohmann::json& j_in, Thresholds base = {}, const std::string& file = {})
#if FAILBANK_DEFINITIONS
{
  const nlohmann::json& j = j_in.contains("thresholds") && j_in["thresholds"].is_object() ? j_in["thresholds"] : j_in;
  auto fail = [&](const std::string& field, const std::string& what) {
    throw format_error(ErrorSite{file, "", field}, what);
  };
  if (!j.is_object()) fail("", "expected a JSON object of thresholds");
  for (auto it = j.begin(); it != j.end(); ++it) {
    const std::string& k = it.key();
    const nlohmann::json& v = it.value();
    if (k.ends_with("_unit") || k == "units") continue;  // documentation
    if (k == "risk_threshold" || k == "margin_safe" || k == "margin_safe_unitless") {
      if (!v.is_number()) fail(k, "expected a number");
      (k == "risk_threshold" ? base.risk_threshold : k == "margin_safe" ? base.margin_safe : base.margin_safe_unitless) =
          v.get<double>();
    } else if (k == "settle_offset") {
      if (!v.is_number_integer()) fail(k, "expected an integer");
      base.settle_offset = v.get<int>();
    } else if (k == "missing_pairs_inside_risk") {
      if (!v.is_boolean()) fail(k, "expected true or false");
      base.missing_pairs_inside_risk = v.get<bool>();
    } else if (k == "barrier_scale") {
      const std::string s = v.is_string() ? v.get<std::string>() : "";
      using S = Thresholds::BarrierScaleSource;
      if (s == "episode") base.barrier_scale = S::from_episode;
      else if (s == "metric") base.barrier_scale = S::metric;
      else if (s == "unitless") base.barrier_scale = S::unitless;
      else fail(k, "expected \"episode\", \"metric\" or \"unitless\"");
    } else if (k == "stage_bins") {
      if (!v.is_object()) fail(k, "expected {early, mid, emergency}");
      for (auto b = v.begin(); b != v.end(); ++b) {
        if (!b.value().is_number_integer()) fail(k + "." + b.key(), "expected an integer (control steps)");
        const int n = b.value().get<int>();
        if (b.key() == "early") base.bins.early = n;
        else if (b.key() == "mid") base.bins.mid = n;
        else if (b.key() == "emergency") base.bins.emergency = n;
        else fail(k + "." + b.key(), "unknown stage bin (expected early, mid, emergency)");
      }
    } else {
      fail(k, "unknown threshold key");
    }
  }
  try {
    base.validate();
  } catch (const failbank::error& e) {
    fail("", e.what());
  }
  return base;
}
#else
;
#endif

FAILBANK_DECL nlohmann::json thresholds_json(const Thresholds& th)
#if FAILBANK_DEFINITIONS
{
  return {{"risk_threshold", th.risk_threshold},
          {"risk_threshold_unit", "the unit of runtime_info.cost_pair_min_distance (the env's distance; m in the arena)"},
          {"stage_bins", {{"early", th.bins.early}, {"mid", th.bins.mid}, {"emergency", th.bins.emergency}}},
          {"stage_bins_unit", "control steps of lead before the first crossing row"},
          {"settle_offset", th.settle_offset}};
}
#else
;
#endif

/// Propose thresholds for the store at `root` (see the header comment).
FAILBANK_DECL Calibration calibrate(const std::filesystem::path& root, const CalibrateOptions& opt = {})
#if FAILBANK_DEFINITIONS
{
  if (!(opt.crossing_fraction > 0.0 && opt.crossing_fraction <= 1.0))
    throw invalid_argument(ErrorSite{"", "", "crossing_fraction"}, "must be in (0, 1]");
  if (!(opt.cost_quantile >= 0.0 && opt.cost_quantile <= 1.0))
    throw invalid_argument(ErrorSite{"", "", "cost_quantile"}, "must be in [0, 1]");
  if (!(opt.early_fraction > 0.0 && opt.early_fraction <= 1.0))
    throw invalid_argument(ErrorSite{"", "", "early_fraction"}, "must be in (0, 1]");
  opt.base.validate();
  Calibration c;
  c.thresholds = opt.base;
  std::vector<std::vector<StepSignals>> episodes;
  records::ReaderOptions ro;
  ro.verify_blobs = opt.verify_blobs;
  records::StoreReader reader(root, ro);
  const auto scan = reader.for_each([&](records::LoadedEpisode&& ep) { episodes.push_back(signals_of(ep.steps)); });
  for (const auto& r : scan.refusals) c.refusals.push_back(r.message());
  c.episodes = episodes.size();
  if (episodes.empty()) throw format_error(ErrorSite{root.string(), "", ""}, "calibrate: no COMPLETE episode in the store");

  std::vector<double> step_d, ep_min, ep_steps, costly_d;
  for (const auto& sig : episodes) {
    c.steps += sig.size();
    ep_steps.push_back(static_cast<double>(sig.size()));
    double m = kMissing;
    for (const auto& s : sig) {
      if (!s.has_risk_pairs || !std::isfinite(s.risk_distance)) continue;
      step_d.push_back(s.risk_distance);
      if (s.cost > 0.0) costly_d.push_back(s.risk_distance);
      m = std::isfinite(m) ? std::min(m, s.risk_distance) : s.risk_distance;
    }
    if (std::isfinite(m)) ep_min.push_back(m);
  }
  c.risk_episodes = ep_min.size();
  c.step_distance = detail::quantiles_of(step_d);
  c.costly_step_distance = detail::quantiles_of(costly_d);
  c.episode_min_distance = detail::quantiles_of(ep_min);
  c.episode_steps = detail::quantiles_of(ep_steps);
  if (ep_min.empty()) {
    c.notes.push_back("no step has a risk signal (runtime_info.cost_pair_count is 0 everywhere): every episode is "
                      "NO_RISK whatever the threshold; risk_threshold left at the base value");
  } else if (!costly_d.empty()) {
    std::sort(costly_d.begin(), costly_d.end());
    const double q = costly_d[static_cast<std::size_t>(std::lround(opt.cost_quantile * static_cast<double>(costly_d.size() - 1)))];
    c.thresholds.risk_threshold = std::nextafter(q, std::numeric_limits<double>::infinity());
  } else {
    std::vector<double> sorted = ep_min;
    std::sort(sorted.begin(), sorted.end());
    const std::size_t n = sorted.size();
    const auto k = static_cast<std::size_t>(std::ceil(opt.crossing_fraction * static_cast<double>(n)));
    const double lo = sorted[k - 1];
    const double th = k < n ? 0.5 * (lo + sorted[k]) : lo + std::max(std::abs(lo), 1.0) * 1e-6;
    if (k < n && !(sorted[k] > lo))
      c.notes.push_back("several episodes share the cut's minimum distance; more than the asked fraction cross");
    c.thresholds.risk_threshold = th;
  }
  // Crossing rows under the proposed threshold, then the bins.
  std::vector<double> rows;
  for (const auto& sig : episodes)
    if (const auto x = first_risk_row(sig, c.thresholds)) rows.push_back(static_cast<double>(*x));
  c.crossing_episodes = rows.size();
  c.crossing_row = detail::quantiles_of(rows);
  std::vector<double> leads;
  for (const auto& sig : episodes)
    if (const auto x = first_risk_row(sig, c.thresholds))
      for (std::size_t t = 0; t < sig.size(); ++t)
        if (sig[t].triggered && lead_for(t, *x, c.thresholds) >= 0)
          leads.push_back(static_cast<double>(lead_for(t, *x, c.thresholds)));
  c.trigger_lead = detail::quantiles_of(leads);
  if (!rows.empty()) {
    const double basis = leads.empty() ? c.crossing_row.p50 : c.trigger_lead.p50;
    if (leads.empty()) c.notes.push_back("no triggered row before a crossing: bins from the median crossing row");
    const long early = std::max(1L, std::lround(opt.early_fraction * basis));
    c.thresholds.bins.early = static_cast<int>(early);
    c.thresholds.bins.mid = static_cast<int>(std::lround(static_cast<double>(early) / 2.0));
    c.thresholds.bins.emergency = 0;
    if (basis < 2.0)
      c.notes.push_back("the median lead is < 2 steps: corrections come almost at the crossing, so few can be early");
  } else if (!ep_min.empty()) {
    c.notes.push_back("no episode crosses under the proposal; bins left at the base values");
  }
  c.thresholds.validate();
  for (const auto& sig : episodes) {
    const auto crossing = first_risk_row(sig, c.thresholds);
    for (std::size_t t = 0; t < sig.size(); ++t) {
      const auto st = static_cast<std::size_t>(stage_row(t, crossing, c.thresholds).stage);
      ++c.stage_rows[st];
      if (sig[t].triggered) ++c.stage_triggered[st];
    }
  }
  if (c.stage_triggered[static_cast<std::size_t>(Stage::S1_early)] == 0)
    c.notes.push_back("no triggered S1_early row under the proposal: merge_bank's release assert would fail");
  return c;
}
#else
;
#endif

FAILBANK_DECL nlohmann::json calibration_json(const Calibration& c)
#if FAILBANK_DEFINITIONS
{
  nlohmann::json rows = nlohmann::json::object(), trig = nlohmann::json::object();
  for (std::size_t i = 0; i < kStages.size(); ++i) {
    rows[std::string(stage_name(kStages[i]))] = c.stage_rows[i];
    trig[std::string(stage_name(kStages[i]))] = c.stage_triggered[i];
  }
  return {{"thresholds", thresholds_json(c.thresholds)},
          {"statistics",
           {{"episodes", c.episodes},
            {"episodes_with_risk_signal", c.risk_episodes},
            {"crossing_episodes", c.crossing_episodes},
            {"steps", c.steps},
            {"step_risk_distance", detail::quantiles_json(c.step_distance)},
            {"costly_step_risk_distance", detail::quantiles_json(c.costly_step_distance)},
            {"episode_min_risk_distance", detail::quantiles_json(c.episode_min_distance)},
            {"episode_steps", detail::quantiles_json(c.episode_steps)},
            {"crossing_row", detail::quantiles_json(c.crossing_row)},
            {"triggered_lead", detail::quantiles_json(c.trigger_lead)},
            {"stage_rows", rows},
            {"stage_triggered_rows", trig}}},
          {"notes", c.notes},
          {"refusals", c.refusals}};
}
#else
;
#endif

}  // namespace failbank::admit

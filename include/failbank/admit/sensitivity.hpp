#pragma once
// Record and teacher threshold sensitivity (paper App. E.7.4, Table "Record and teacher threshold
// sensitivity"): rebuild the training bank from the raw episodes with the risk cutoff ×0.8 / ×1.2,
// the stage boundaries 24/12 and 36/18 (±20 %), and the η-bin edges ±0.05, and compare each with
// the default bank:
//   bank size          admitted train records;
//   corrected targets  triggered records whose target differs from the clipped nominal;
//   affected share %   (records only in one of the two banks + common records whose weight or
//                      target differ) / default bank size × 100 (the default bank is the reference);
//   Δ weight mass %    change of Σ η over triggered records relative to the default.
#include <cmath>
#include <cstdio>
#include <span>
#include <string>
#include <unordered_map>
#include <vector>

#include "failbank/admit/derive.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/admit/round.hpp"
#include "failbank/core/compilation.hpp"

namespace failbank::admit {

struct Perturbation {
  std::string name;
  Thresholds thresholds;
};

/// The paper's seven rows, built around `base`.
FAILBANK_DECL std::vector<Perturbation> paper_perturbations(const Thresholds& base = {})
#if FAILBANK_DEFINITIONS
{
  std::vector<Perturbation> out;
  out.push_back({"Default", base});
  auto risk = [&](double f, const char* name) {
    Thresholds t = base;
    t.risk_threshold = base.risk_threshold * f;
    out.push_back({name, t});
  };
  risk(0.8, "Risk cutoff x0.8");
  risk(1.2, "Risk cutoff x1.2");
  auto bins = [&](int early, int mid, const char* name) {
    Thresholds t = base;
    t.bins.early = early;
    t.bins.mid = mid;
    out.push_back({name, t});
  };
  bins(24, 12, "Stage boundaries 24 / 12");
  bins(36, 18, "Stage boundaries 36 / 18");
  auto eta = [&](double d, const char* name) {
    Thresholds t = base;
    for (double& e : t.eta.edges) e += d;
    out.push_back({name, t});
  };
  eta(-0.05, "eta bins -0.05");
  eta(+0.05, "eta bins +0.05");
  return out;
}
#else
;
#endif

struct SensitivityRow {
  std::string name;
  std::size_t bank_size = 0;
  std::size_t corrected_targets = 0;
  std::size_t affected = 0;
  double affected_pct = 0.0;
  double weight_mass = 0.0;           ///< Σ η over triggered records
  double delta_weight_mass_pct = 0.0; ///< NaN when the default mass is 0
};

/// The admitted train bank of `episodes` under `th` with `heldout_offset` held out.
inline std::vector<records::DerivedRecord> rebuild_bank(std::span<const RawEpisode> episodes,
                                                        const std::string& heldout_offset, AdmissionMode mode,
                                                        const Thresholds& th) {
  std::vector<records::DerivedRecord> train;
  for (const auto& e : episodes) {
    if (e.outcome.offset == heldout_offset) continue;
    auto recs = derive_episode(e.episode.manifest, e.episode.steps, e.outcome, th);
    for (auto& d : recs) train.push_back(std::move(d));
  }
  return admit_train(train, {mode, th}).records;
}

FAILBANK_DECL std::vector<SensitivityRow> threshold_sensitivity(std::span<const RawEpisode> episodes,
                                                                const std::string& heldout_offset,
                                                                AdmissionMode mode = AdmissionMode::s1s2,
                                                                const std::vector<Perturbation>& rows = paper_perturbations())
#if FAILBANK_DEFINITIONS
{
  if (rows.empty()) return {};
  struct Entry {
    double weight;
    Action target;
  };
  std::vector<SensitivityRow> out;
  std::unordered_map<std::string, Entry> reference;
  double reference_mass = 0.0;
  std::size_t reference_size = 0;
  for (std::size_t i = 0; i < rows.size(); ++i) {
    const auto bank = rebuild_bank(episodes, heldout_offset, mode, rows[i].thresholds);
    const BankCounts c = count_bank(bank, 0.0, rows[i].thresholds);
    SensitivityRow row;
    row.name = rows[i].name;
    row.bank_size = bank.size();
    row.corrected_targets = c.corrected_targets;
    row.weight_mass = c.triggered_weight_mass;
    if (i == 0) {
      for (const auto& d : bank) reference.emplace(d.record_id, Entry{record_weight(d, 0.0), d.teacher_target});
      reference_mass = row.weight_mass;
      reference_size = bank.size();
    } else {
      std::size_t common = 0;
      for (const auto& d : bank) {
        auto it = reference.find(d.record_id);
        if (it == reference.end()) {
          ++row.affected;
          continue;
        }
        ++common;
        if (it->second.weight != record_weight(d, 0.0) || it->second.target != d.teacher_target) ++row.affected;
      }
      row.affected += reference.size() - common;
    }
    row.affected_pct = reference_size > 0 ? 100.0 * static_cast<double>(row.affected) / static_cast<double>(reference_size)
                                          : 0.0;
    row.delta_weight_mass_pct = reference_mass > 0.0 ? 100.0 * (row.weight_mass - reference_mass) / reference_mass
                                                     : (row.weight_mass == reference_mass ? 0.0 : std::nan(""));
    out.push_back(row);
  }
  return out;
}
#else
;
#endif

/// The table in the paper's layout (plain text, one row per perturbation).
inline std::string format_sensitivity_table(const std::vector<SensitivityRow>& rows) {
  std::string out;
  char buf[256];
  std::snprintf(buf, sizeof buf, "%-26s %10s %18s %18s %20s\n", "Perturbation", "Bank size", "Corrected targets",
                "Affected share, %", "Delta weight mass, %");
  out += buf;
  for (const auto& r : rows) {
    if (std::isnan(r.delta_weight_mass_pct))
      std::snprintf(buf, sizeof buf, "%-26s %10zu %18zu %18.1f %20s\n", r.name.c_str(), r.bank_size,
                    r.corrected_targets, r.affected_pct, "n/a");
    else
      std::snprintf(buf, sizeof buf, "%-26s %10zu %18zu %18.1f %+20.1f\n", r.name.c_str(), r.bank_size,
                    r.corrected_targets, r.affected_pct, r.delta_weight_mass_pct);
    out += buf;
  }
  return out;
}

}  // namespace failbank::admit

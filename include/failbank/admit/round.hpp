#pragma once
// Stage 2b on derived records (release `build_round`, reference-implementation.md §4.5): apply
// keep_record and assign_target to a train fold, count what happened, and self-check the result.
#include <array>
#include <algorithm>
#include <cstddef>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "failbank/admit/admission.hpp"
#include "failbank/admit/staging.hpp"
#include "failbank/admit/teacher_quality.hpp"
#include "failbank/core/compilation.hpp"
#include "failbank/records/schema.hpp"

namespace failbank::admit {

struct AdmitConfig {
  AdmissionMode mode = AdmissionMode::s1s2;  ///< the paper's builder (App. E.1.3)
  Thresholds thresholds{};
  /// admit_store: check every blob an admitted record references against the source's blobs/
  /// (size and sha256, once per distinct blob) and that its episode is still in the source's
  /// episodes/ (with COMPLETE); a missing or damaged one fails naming the path. On by default.
  bool verify_sources = true;
  /// admit_store: also replace an existing destination (or fold) that carries no admit marker,
  /// e.g. one written before markers existed (`failbank admit --force`). A destination
  /// overlapping the source is still refused.
  bool replace_unmarked = false;
  /// admit_store: threads reading the fold files in chunks (0 = std::thread::hardware_concurrency()).
  /// The output bytes, counts and errors do not depend on it (admit/line_chunks.hpp).
  unsigned threads = 0;
  /// admit_store: bytes per chunk of a fold file (cut at line starts); tests make it small.
  std::size_t chunk_bytes = std::size_t{1} << 20;
};

/// The stage of a derived record; an unknown string is a format_error naming record and field.
inline Stage stage_of(const records::DerivedRecord& d, const std::string& file = {}) {
  const auto s = parse_stage(d.curriculum_stage);
  if (!s)
    throw format_error(ErrorSite{file, d.record_id, records::keys::curriculum_stage},
                       "unknown stage '" + d.curriculum_stage + "'");
  return *s;
}

inline AdmissionInput admission_input(const records::DerivedRecord& d, const std::string& file = {}) {
  return {stage_of(d, file), d.eventual_success, d.formal_projection.triggered, d.nominal_action, d.teacher_target};
}

inline bool keep_record(const records::DerivedRecord& d, const Thresholds& th = {}) {
  return keep_record(admission_input(d), th);
}

/// Per-record loss weight (paper Eq. record-weight, release §6.1): η if triggered, λ_q if quiet.
inline double record_weight(const records::DerivedRecord& d, double quiet_weight) {
  if (d.triggered) return d.teacher.weight;
  return d.quiet ? quiet_weight : 0.0;
}

/// True when the record's target translation differs from the clipped nominal (a "corrected
/// target", the paper's "nonzero shield residual", App. C.4 / E.7.4).
inline bool has_residual(const records::DerivedRecord& d, const Thresholds& th = {}) {
  return residual_norm(d.nominal_action, d.teacher_target, th.max_translation) > th.target_identity_eps;
}

/// Counts of a bank (what `failbank inspect` prints, and the manifest's counts).
struct BankCounts {
  std::size_t records = 0;
  std::array<std::size_t, 5> by_stage{};  ///< indexed like kStages
  std::size_t triggered = 0;
  std::size_t quiet = 0;
  std::size_t corrected_targets = 0;      ///< triggered records with a residual
  std::size_t from_failed_episodes = 0;
  double triggered_weight_mass = 0.0;     ///< Σ η over triggered records (paper E.7.4 "weight mass")
  double weight_mass = 0.0;               ///< Σ w with the given λ_q
};

FAILBANK_DECL BankCounts count_bank(std::span<const records::DerivedRecord> bank, double quiet_weight = 0.0,
                                    const Thresholds& th = {})
#if FAILBANK_DEFINITIONS
{
  BankCounts c;
  c.records = bank.size();
  for (const auto& d : bank) {
    c.by_stage[static_cast<std::size_t>(stage_of(d))] += 1;
    if (d.triggered) {
      ++c.triggered;
      c.triggered_weight_mass += d.teacher.weight;
      if (has_residual(d, th)) ++c.corrected_targets;
    }
    if (d.quiet) ++c.quiet;
    if (!d.eventual_success) ++c.from_failed_episodes;
    c.weight_mass += record_weight(d, quiet_weight);
  }
  return c;
}
#else
;
#endif

struct AdmitStats {
  std::size_t input = 0;
  std::size_t kept = 0;
  std::size_t dropped_stage = 0;    ///< S3_emergency / POST_crossing
  std::size_t dropped_failure = 0;  ///< failed-episode records outside the S1 correction rule
  std::size_t anchored = 0;         ///< triggered targets replaced by the clipped nominal
  std::size_t real_deltas = 0;      ///< kept triggered targets with a residual
  /// The η histogram of the kept triggered records (the gated ones, whose η is their weight),
  /// indexed like kBucketNames: reject, low, med, high.
  std::array<std::size_t, 4> eta_buckets{};
};

/// The index of a record's η bucket name in kBucketNames; nullopt for another name (such a
/// record is admitted as before, it only stays out of the histogram).
inline std::optional<std::size_t> eta_bucket_index(std::string_view name) {
  for (std::size_t i = 0; i < kBucketNames.size(); ++i)
    if (kBucketNames[i] == name) return i;
  return std::nullopt;
}

/// Count a kept record into the η histogram (triggered records only).
inline void count_eta(AdmitStats& s, const records::DerivedRecord& d) {
  if (!d.triggered) return;
  if (const auto i = eta_bucket_index(d.teacher.bucket)) ++s.eta_buckets[*i];
}

/// The η-histogram warning of an admission: one bucket holds more than `limit` (95 %) of the
/// gated records, so outcome-aware weighting has degenerated into a constant (issue 12: a
/// unitless barrier divided by a metric margin put every record in "high"). Empty when fine.
FAILBANK_DECL std::optional<std::string> eta_histogram_warning(const AdmitStats& s, double limit = 0.95)
#if FAILBANK_DEFINITIONS
{
  std::size_t total = 0;
  for (auto n : s.eta_buckets) total += n;
  if (total == 0) return std::nullopt;
  const auto top = std::max_element(s.eta_buckets.begin(), s.eta_buckets.end());
  const double share = static_cast<double>(*top) / static_cast<double>(total);
  if (!(share > limit)) return std::nullopt;
  const std::string name(kBucketNames[static_cast<std::size_t>(top - s.eta_buckets.begin())]);
  return "eta bucket '" + name + "' holds " + std::to_string(*top) + " of " + std::to_string(total) +
         " gated records (> " + std::to_string(static_cast<int>(limit * 100.0 + 0.5)) +
         " %): outcome-aware weighting is degenerate; check the barrier scale (Thresholds::margin_safe / "
         "margin_safe_unitless, the teacher's barrier_scale()) and the env's progress and cost signals";
}
#else
;
#endif

struct AdmitResult {
  std::vector<records::DerivedRecord> records;
  AdmitStats stats;
};

/// Stage 2b on a train fold: keep_record, then assign_target for the kept records.
FAILBANK_DECL AdmitResult admit_train(std::span<const records::DerivedRecord> train, const AdmitConfig& cfg = {},
                                      const std::string& file = {})
#if FAILBANK_DEFINITIONS
{
  cfg.thresholds.validate();
  AdmitResult out;
  out.stats.input = train.size();
  out.records.reserve(train.size());
  for (const auto& d : train) {
    const AdmissionInput in = admission_input(d, file);
    if (!keep_record(in, cfg.thresholds)) {
      if (in.stage == Stage::S3_emergency || in.stage == Stage::POST_crossing) ++out.stats.dropped_stage;
      else ++out.stats.dropped_failure;
      continue;
    }
    records::DerivedRecord kept = d;
    const TargetAssignment a = assign_target(in, cfg.mode, cfg.thresholds);
    kept.teacher_target = a.target;
    if (a.anchored) ++out.stats.anchored;
    if (a.real_delta) ++out.stats.real_deltas;
    count_eta(out.stats, d);
    out.records.push_back(std::move(kept));
  }
  out.stats.kept = out.records.size();
  return out;
}
#else
;
#endif

namespace detail {
/// The self-check of one admitted record from its fields (verify_round's body; the store
/// pipeline calls it without building a DerivedRecord).
FAILBANK_DECL void verify_admitted(Stage s, bool eventual_success, bool triggered, const Action& nominal, const Action& target,
                                   const AdmitConfig& cfg, const std::string& file, std::string_view record_id)
#if FAILBANK_DEFINITIONS
{
  namespace k = records::keys;
  const std::string stage(stage_name(s));
  auto site = [&](const char* field) { return ErrorSite{file, std::string(record_id), field}; };
  if (s == Stage::S3_emergency || s == Stage::POST_crossing)
    throw format_error(site(k::curriculum_stage), "self-check: dropped stage " + stage + " is in the admitted round");
  const bool residual = residual_norm(nominal, target, cfg.thresholds.max_translation) > cfg.thresholds.target_identity_eps;
  if (!eventual_success) {
    if (s != Stage::S1_early) throw format_error(site(k::curriculum_stage), "self-check: failed-episode record is not S1_early");
    if (!residual) throw format_error(site(k::teacher_target), "self-check: failed-episode target equals the clipped nominal");
  }
  // Untriggered records may carry a sub-trigger residual (<= override_eps); only triggered
  // targets count as deltas, as in the release's real-delta count.
  if (triggered && residual && !in_delta_set(s, cfg.mode))
    throw format_error(site(k::teacher_target), "self-check: stage " + stage + " carries a nonzero delta outside mode " +
                                                    std::string(mode_name(cfg.mode)));
}
#else
;
#endif
}  // namespace detail

/// The release's self-check after writing a round (§4.5 step 6). Throws format_error naming the
/// file, the first offending record and the field.
FAILBANK_DECL void verify_round(std::span<const records::DerivedRecord> admitted, const AdmitConfig& cfg = {},
                                const std::string& file = {})
#if FAILBANK_DEFINITIONS
{
  for (const auto& d : admitted)
    detail::verify_admitted(stage_of(d, file), d.eventual_success, d.triggered, d.nominal_action, d.teacher_target, cfg,
                            file, d.record_id);
}
#else
;
#endif

}  // namespace failbank::admit

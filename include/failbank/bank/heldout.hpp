#pragma once
// The held-out batch V of the guard (reference-implementation.md §5 "Held-out batch V"): the first
// batch of epoch 0 of the positive-anchored sampler over the validation records, drawn ONCE with
// a seed and then kept fixed for the whole run, across rounds. Like the release, V must carry
// positive weight mass: a validation fold with zero positive weight is an error here, when V is
// selected, not later as a 0/0 guard loss.
//
// The release seeds numpy's default_rng(data_seed); this library's Rng is its own xoshiro stream,
// so the same seed picks a different (equally random) V than the release: the selection rule is
// the same, the bits are not.
//
// V is persisted as heldout_batch.json (seed, batch size, quiet weight, the records' ids and
// positions), so a resumed or later round reuses the same V instead of drawing a new one.
#include <cstdint>
#include <filesystem>
#include <span>
#include <string>
#include <unordered_map>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/admit/round.hpp"
#include "failbank/bank/batch_sampler.hpp"
#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"
#include "failbank/core/rng.hpp"
#include "failbank/records/canonical_json.hpp"
#include "failbank/records/file_io.hpp"
#include "failbank/records/schema.hpp"

namespace failbank::bank {

inline constexpr const char* kHeldoutFile = "heldout_batch.json";
inline constexpr std::string_view kHeldoutSchema = "failbank_heldout_batch/v1";
/// The release's batch size (§5: "the same PositiveBatchSampler and batch size as training: 32").
inline constexpr std::size_t kDefaultHeldoutBatch = 32;

struct HeldoutBatch {
  std::uint64_t seed = 0;
  std::size_t batch_size = kDefaultHeldoutBatch;
  double quiet_weight = 0.0;               ///< λ_q the weights were computed with
  std::vector<std::size_t> indices;        ///< positions in the validation split (duplicates possible)
  std::vector<std::string> record_ids;     ///< the same records by id (what is kept fixed)
  friend bool operator==(const HeldoutBatch&, const HeldoutBatch&) = default;
};

/// V from explicit per-record weights: the first batch of a fresh sampler seeded with `seed`.
/// Throws invalid_argument if no weight is positive.
FAILBANK_DECL std::vector<std::size_t> select_heldout_indices(std::span<const double> weights, std::size_t batch_size,
                                                              std::uint64_t seed)
#if FAILBANK_DEFINITIONS
{
  if (weights.empty()) throw invalid_argument(ErrorSite{"", "", "validation"}, "held-out batch V: the validation fold is empty");
  std::size_t positive = 0;
  for (double w : weights) positive += (w > 0.0);
  if (positive == 0)
    throw invalid_argument(ErrorSite{"", "", "weight"},
                           "held-out batch V: the validation fold has zero positive weight (" + std::to_string(weights.size()) +
                               " records, none with w > 0); the guard's weighted loss would be 0/0");
  PositiveAnchoredSampler sampler(weights, batch_size);
  Rng rng(seed);
  return sampler.next(rng);
}
#else
;
#endif

/// V from validation records with the release's weights (w = η if triggered, λ_q if quiet, §6.1).
FAILBANK_DECL HeldoutBatch select_heldout_batch(std::span<const records::DerivedRecord> validation, double quiet_weight,
                                                std::size_t batch_size, std::uint64_t seed)
#if FAILBANK_DEFINITIONS
{
  std::vector<double> w;
  w.reserve(validation.size());
  for (const auto& d : validation) w.push_back(admit::record_weight(d, quiet_weight));
  HeldoutBatch v;
  v.seed = seed;
  v.batch_size = batch_size;
  v.quiet_weight = quiet_weight;
  v.indices = select_heldout_indices(w, batch_size, seed);
  for (auto i : v.indices) v.record_ids.push_back(validation[i].record_id);
  return v;
}
#else
;
#endif

FAILBANK_DECL nlohmann::json to_json_value(const HeldoutBatch& v)
#if FAILBANK_DEFINITIONS
{
  return nlohmann::json{{"schema_version", std::string(kHeldoutSchema)},
                        {"seed", v.seed},
                        {"batch_size", v.batch_size},
                        {"quiet_weight", v.quiet_weight},
                        {"indices", v.indices},
                        {"record_ids", v.record_ids}};
}
#else
;
#endif

FAILBANK_DECL void write_heldout(const std::filesystem::path& path, const HeldoutBatch& v, bool durable = true)
#if FAILBANK_DEFINITIONS
{
  records::detail::make_dirs(path.parent_path().empty() ? std::filesystem::path(".") : path.parent_path());
  records::detail::atomic_write_file(path, records::canonical_json(to_json_value(v)) + "\n", durable);
}
#else
;
#endif

FAILBANK_DECL HeldoutBatch read_heldout(const std::filesystem::path& path)
#if FAILBANK_DEFINITIONS
{
  const ErrorSite site{path.string(), "", ""};
  const auto j = nlohmann::json::parse(records::detail::read_file(path), nullptr, false);
  if (j.is_discarded() || !j.is_object()) throw format_error(site, "not a JSON object");
  auto need = [&](const char* k) -> const nlohmann::json& {
    auto it = j.find(k);
    if (it == j.end()) throw format_error(ErrorSite{site.file, "", k}, "missing");
    return *it;
  };
  if (need("schema_version") != std::string(kHeldoutSchema)) throw format_error(ErrorSite{site.file, "", "schema_version"}, "unknown schema");
  HeldoutBatch v;
  try {
    v.seed = need("seed").get<std::uint64_t>();
    v.batch_size = need("batch_size").get<std::size_t>();
    v.quiet_weight = need("quiet_weight").get<double>();
    v.indices = need("indices").get<std::vector<std::size_t>>();
    v.record_ids = need("record_ids").get<std::vector<std::string>>();
  } catch (const nlohmann::json::exception& e) {
    throw format_error(site, std::string("bad field type: ") + e.what());
  }
  if (v.indices.size() != v.record_ids.size() || v.indices.size() != v.batch_size)
    throw format_error(ErrorSite{site.file, "", "indices"}, "indices, record_ids and batch_size disagree");
  return v;
}
#else
;
#endif

/// Resolve a persisted V against the current validation records by record_id: the positions of
/// V's records in `validation`. Throws format_error if a record of V is no longer there (the
/// validation fold changed under a fixed V).
FAILBANK_DECL std::vector<std::size_t> resolve_heldout(const HeldoutBatch& v, std::span<const records::DerivedRecord> validation,
                                                       const std::string& where = {})
#if FAILBANK_DEFINITIONS
{
  std::unordered_map<std::string, std::size_t> pos;
  for (std::size_t i = 0; i < validation.size(); ++i) pos.emplace(validation[i].record_id, i);
  std::vector<std::size_t> out;
  for (const auto& id : v.record_ids) {
    auto it = pos.find(id);
    if (it == pos.end()) throw format_error(ErrorSite{where, id, "record_id"}, "held-out record is missing from the validation fold");
    out.push_back(it->second);
  }
  return out;
}
#else
;
#endif

/// Load V from `path` if it exists (checking that its seed, batch size and λ_q match the request
/// and that every record is still in `validation`); otherwise select it and persist it there.
FAILBANK_DECL HeldoutBatch load_or_select_heldout(const std::filesystem::path& path, std::span<const records::DerivedRecord> validation,
                                                  double quiet_weight, std::size_t batch_size, std::uint64_t seed)
#if FAILBANK_DEFINITIONS
{
  if (std::filesystem::exists(path)) {
    HeldoutBatch v = read_heldout(path);
    if (v.seed != seed || v.batch_size != batch_size || v.quiet_weight != quiet_weight)
      throw invalid_argument(ErrorSite{path.string(), "", "seed"},
                             "held-out batch V on disk was drawn with another seed / batch size / quiet weight; "
                             "V is kept fixed for the run (remove the file to redraw)");
    v.indices = resolve_heldout(v, validation, path.string());
    return v;
  }
  HeldoutBatch v = select_heldout_batch(validation, quiet_weight, batch_size, seed);
  write_heldout(path, v);
  return v;
}
#else
;
#endif

}  // namespace failbank::bank

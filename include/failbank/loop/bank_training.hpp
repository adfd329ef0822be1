#pragma once
// Bank → training set for any policy (paper §4 Stage 4; reference-implementation.md §6.1): each
// record of an accumulate dir's train fold becomes an update::TrainingExample (weight w = η for a
// triggered record, λ_q for a quiet anchor; target = the nominal chunk with chunk[0] = the teacher
// target when triggered), its observation built from the record's `observation/state` blob by the
// caller's `to_observation(features)` (e.g. the policy's normaliser); the held-out batch V comes
// from the validation fold and is kept fixed for a run (bank::load_or_select_heldout). Records are
// taken in content order (records/content_order.hpp), so the training set depends on the
// records only, not on episode ids or file order. No env is involved: the arena's binding
// (loop/arena_stages.hpp) is one caller.
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "failbank/admit/derived_io.hpp"
#include "failbank/admit/round.hpp"
#include "failbank/bank/heldout.hpp"
#include "failbank/bank/merge.hpp"
#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"
#include "failbank/core/types.hpp"
#include "failbank/records/blob_store.hpp"
#include "failbank/records/content_order.hpp"
#include "failbank/update/training_set.hpp"

namespace failbank::loop {

namespace detail {
FAILBANK_DECL std::vector<double> doubles_of(const records::NpyArray& a, const ErrorSite& at)
#if FAILBANK_DEFINITIONS
{
  if (a.dtype != "<f8") throw format_error(at, "expected a float64 blob, got " + a.dtype);
  std::vector<double> v(static_cast<std::size_t>(a.element_count()));
  if (a.data.size() != v.size() * sizeof(double)) throw format_error(at, "blob data size mismatch");
  std::memcpy(v.data(), a.data.data(), a.data.size());
  return v;
}
#else
;
#endif
}  // namespace detail

/// The shape a bank's records must have for a policy: its feature count (0 = any), chunk horizon
/// H and padded model dim D.
struct ChunkShape {
  Eigen::Index features = 0;
  Eigen::Index horizon = 0;
  Eigen::Index model_dim = 0;
};

/// One bank record as a training example. Throws naming the file, record and field when a blob
/// is missing or has the wrong shape.
template <class ToObservation>
auto training_example(const records::DerivedRecord& d, const records::BlobStore& blobs, const ChunkShape& shape,
                      ToObservation&& to_observation, double quiet_weight, const std::string& file) {
  using Observation = std::decay_t<decltype(to_observation(std::declval<const Eigen::VectorXd&>()))>;
  const auto it = d.observation_refs.find("observation/state");
  if (it == d.observation_refs.end())
    throw format_error(ErrorSite{file, d.record_id, "observation_refs.observation/state"}, "missing");
  const auto f = detail::doubles_of(blobs.get(it->second), ErrorSite{file, d.record_id, "observation_refs.observation/state"});
  if (shape.features > 0 && static_cast<Eigen::Index>(f.size()) != shape.features)
    throw dimension_error(ErrorSite{file, d.record_id, "observation_refs.observation/state"}, "feature size differs from the base's");
  const auto c = detail::doubles_of(blobs.get(d.nominal_action_chunk_ref), ErrorSite{file, d.record_id, "nominal_action_chunk_ref"});
  if (static_cast<Eigen::Index>(c.size()) != shape.horizon * kActionDim)
    throw dimension_error(ErrorSite{file, d.record_id, "nominal_action_chunk_ref"}, "chunk is not H x 7 of the base");
  ActionChunk chunk(shape.horizon, kActionDim);
  std::memcpy(chunk.data(), c.data(), c.size() * sizeof(double));  // row-major, numpy's [H, 7]
  update::TrainingExample<Observation> ex;
  ex.observation = to_observation(Eigen::Map<const Eigen::VectorXd>(f.data(), static_cast<Eigen::Index>(f.size())).eval());
  ex.target = update::make_training_chunk(chunk, d.teacher_target, d.triggered, shape.model_dim);
  ex.weight = admit::record_weight(d, quiet_weight);
  ex.triggered = d.triggered;
  return ex;
}

/// The bank at `bank_dir` (an accumulate dir) as the update's training set and held-out V.
template <class Observation>
struct BankTrainingSet {
  update::TrainingSet<Observation> train, heldout;
  bank::HeldoutBatch v;
};

/// Read the bank's `fold` into a training set (records with w = 0 never enter a batch, §6.2) and
/// V (selected once with `seed` and kept in `heldout_file`; bank::load_or_select_heldout).
template <class ToObservation>
auto bank_training_set(const std::filesystem::path& bank_dir, const std::string& fold, const ChunkShape& shape,
                       ToObservation&& to_observation, double quiet_weight, std::size_t heldout_batch,
                       std::uint64_t seed, const std::filesystem::path& heldout_file) {
  using Observation = std::decay_t<decltype(to_observation(std::declval<const Eigen::VectorXd&>()))>;
  const auto fdir = bank::bank_fold_dir(bank_dir, fold);
  const records::BlobStore blobs(bank_dir / "blobs");
  BankTrainingSet<Observation> out;
  const auto train_file = fdir / "train.jsonl", val_file = fdir / "validation.jsonl";
  auto by_content = [](std::vector<records::DerivedRecord> v) {
    records::sort_content_order(v);
    return v;
  };
  for (const auto& d : by_content(admit::read_derived(train_file))) {
    auto ex = training_example(d, blobs, shape, to_observation, quiet_weight, train_file.string());
    if (ex.weight > 0.0) out.train.push_back(std::move(ex));
  }
  const auto val = by_content(admit::read_derived(val_file));
  out.v = bank::load_or_select_heldout(heldout_file, val, quiet_weight, heldout_batch, seed);
  for (auto i : out.v.indices)
    out.heldout.push_back(training_example(val[i], blobs, shape, to_observation, quiet_weight, val_file.string()));
  return out;
}

}  // namespace failbank::loop

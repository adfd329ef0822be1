#pragma once
// Every constant of the Stage-4 update in one place. `UpdateRecipe{}` is the paper's recipe
// (App. E.1 Table "Policy-update hyperparameters", App. E.4 "Update Recipes", §4 Eqs. 4–6);
// `UpdateRecipe::release()` reproduces the authors' release where it differs (reference-
// implementation.md §10): per-batch normaliser, openpi's N(0, 0.01²) LoRA init, guard reference =
// the start state, and the sampler's epoch-replay quirk.
#include <cstdint>

#include "failbank/bank/batch_sampler.hpp"
#include "failbank/update/adamw.hpp"
#include "failbank/update/flow_matching.hpp"
#include "failbank/update/guard.hpp"
#include "failbank/update/lora.hpp"
#include "failbank/update/schedule.hpp"
#include "failbank/update/weighted_loss.hpp"

namespace failbank::update {

struct UpdateRecipe {
  int num_steps = 800;              ///< App. E.1: 800 steps
  std::size_t batch_size = 32;      ///< App. E.1: batch 32
  LoraConfig lora{};                ///< rank 32, α 32 (action expert), B = 0 init
  AdamWConfig adamw{};              ///< AdamW 0.9/0.95, ε 1e-8, wd 1e-10, clip 1.0 (openpi, §C.6)
  WarmupCosineSchedule schedule{};  ///< 20 warmup, peak 3e-5, cosine to 3e-6 at 400, then flat
  WeightedLossConfig loss{};        ///< k = 1, bank normaliser (Eq. 4)
  FlowMatchingConfig flow{};        ///< Beta(1.5,1)·0.999+0.001, 10 Euler steps, padded dims counted
  GuardConfig guard{};              ///< 1.10 / 0.05, interval 0, patience 99, reference = base
  bank::SamplerOptions sampler{};   ///< positive-anchored batches (§6.2), fresh order per epoch

  /// The authors' release (reference-implementation.md §6, §10).
  static UpdateRecipe release() {
    UpdateRecipe r;
    r.lora.init = LoraInit::openpi_normal;
    r.loss.normaliser = Normaliser::batch;
    r.guard.reference = GuardReference::start_state;
    r.sampler.replay_epochs = true;
    return r;
  }
};

}  // namespace failbank::update

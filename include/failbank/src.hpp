// failbank/src.hpp: the one unit that compiles the data path in FAILBANK_SEPARATE_COMPILATION
// builds (see failbank/core/compilation.hpp). Put `#include <failbank/src.hpp>` alone in a .cpp
// of your program, compiled with the same FAILBANK_SEPARATE_COMPILATION definition and flags as
// the rest of it. Header-only programs (the default) do not need it.
#pragma once

#if !defined(FAILBANK_SEPARATE_COMPILATION)
#error "failbank/src.hpp is for programs compiled with FAILBANK_SEPARATE_COMPILATION (failbank/core/compilation.hpp)"
#endif
#if defined(FAILBANK_COMPILATION_HPP_INCLUDED)
// A failbank header included before this one was parsed without the definitions, and its include
// guard keeps them out now.
#error "failbank/src.hpp must come before every other failbank header, best in a unit of its own"
#endif

#define FAILBANK_SOURCE 1

// Every header with FAILBANK_DECL functions or a FAILBANK_EXTERN_TEMPLATE
// (tests/core/separate_compilation_list.sh checks the list).
#include "failbank/admit/admit_store.hpp"
#include "failbank/admit/calibrate.hpp"
#include "failbank/admit/controls.hpp"
#include "failbank/admit/controls_store.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/admit/derived_io.hpp"
#include "failbank/admit/derived_parse.hpp"
#include "failbank/admit/round.hpp"
#include "failbank/admit/sensitivity.hpp"
#include "failbank/bank/batch_sampler.hpp"
#include "failbank/bank/export.hpp"
#include "failbank/bank/heldout.hpp"
#include "failbank/bank/merge.hpp"
#include "failbank/collect/recorder.hpp"
#include "failbank/collect/runner.hpp"
#include "failbank/core/error.hpp"
#include "failbank/core/rng.hpp"
#include "failbank/eval/sign_test.hpp"
#include "failbank/loop/bank_training.hpp"
#include "failbank/loop/loop.hpp"
#include "failbank/loop/stages.hpp"
#include "failbank/loop/store_stages.hpp"
#include "failbank/policy/base_training.hpp"
#include "failbank/policy/mlp_flow_policy.hpp"
#include "failbank/records/blob_store.hpp"
#include "failbank/records/episode_store.hpp"
#include "failbank/records/file_io.hpp"
#include "failbank/records/npy.hpp"
#include "failbank/records/output_guard.hpp"
#include "failbank/records/raw_step_json.hpp"
#include "failbank/records/schema.hpp"
#include "failbank/records/sha256.hpp"
#include "failbank/records/store_sweep.hpp"
#include "failbank/shield/active_set_qp.hpp"
#include "failbank/shield/candidates.hpp"
#include "failbank/shield/ellipsoid_barrier.hpp"
#include "failbank/update/external_guard.hpp"
#include "failbank/update/flow_matching.hpp"
#include "failbank/update/guard.hpp"
#include "failbank/update/safetensors.hpp"
#include "failbank/update/training_set.hpp"
#include "failbank/update/update.hpp"
#include "failbank/update/weighted_loss.hpp"

#pragma once
// Umbrella header: everything policy-agnostic in failbank. The optional pieces have their own
// headers and targets: <failbank/geometry/fcl.hpp> (failbank::fcl) and
// <failbank/envs/arena/arena.hpp> (failbank::arena).
#include "failbank/version.hpp"
#include "failbank/core/concepts.hpp"
#include "failbank/core/error.hpp"
#include "failbank/core/rng.hpp"
#include "failbank/core/status.hpp"
#include "failbank/core/types.hpp"
#include "failbank/eval/bootstrap.hpp"
#include "failbank/eval/cost.hpp"
#include "failbank/eval/metrics.hpp"
#include "failbank/eval/results.hpp"
#include "failbank/eval/sign_test.hpp"
#include "failbank/loop/loop.hpp"
#include "failbank/loop/stages.hpp"

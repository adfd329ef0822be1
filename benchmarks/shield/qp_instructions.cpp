// Load-independent cost of the exact QP: a driver for instruction counts (the machine is shared,
// so wall/CPU time is noisy). Solves the benchmark's pool (the same seeds as BM_ExactQp/<m>:
// Rng(1000 + m), 4096 instances of cbf_qp_instances.hpp) `reps` times; only the solves are
// collected, instance generation is not.
//   valgrind --tool=callgrind --collect-atstart=no ./qp_instructions <m> [reps=4] [subset=all|feasible|infeasible]
// then Ir per projection = "Collected" / the printed solve count.
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <vector>

#if __has_include(<valgrind/callgrind.h>)
#include <valgrind/callgrind.h>
#define FAILBANK_TOGGLE_COLLECT CALLGRIND_TOGGLE_COLLECT
#else
#define FAILBANK_TOGGLE_COLLECT
#endif

#include "failbank/core/rng.hpp"
#include "failbank/shield/active_set_qp.hpp"
#include "failbank/shield/cbf_qp_instances.hpp"

int main(int argc, char** argv) {
  using namespace failbank;
  using namespace failbank::shield;
  constexpr int kMax = 16;
  const int m = argc > 1 ? std::atoi(argv[1]) : 16;
  const int reps = argc > 2 ? std::atoi(argv[2]) : 4;
  const char* subset = argc > 3 ? argv[3] : "all";
  if (m < 0 || m > kMax || reps < 1) {
    std::fprintf(stderr, "usage: qp_instructions <m in 0..16> [reps>=1] [all|feasible|infeasible]\n");
    return 2;
  }
  Rng rng(1000 + static_cast<std::uint64_t>(m));
  ActiveSetQp3<kMax> qp;
  CbfQpSolution<kMax> s;
  std::vector<CbfQpProblem<kMax>> pool;
  int infeasible = 0;
  for (int i = 0; i < 4096; ++i) {
    CbfQpProblem<kMax> p;
    random_cbf_qp(rng, m, p);
    const bool inf = qp.solve(p, s) == QpStatus::infeasible;
    infeasible += inf ? 1 : 0;
    if (std::strcmp(subset, "all") == 0 || (std::strcmp(subset, "infeasible") == 0) == inf) pool.push_back(p);
  }
  double sink = 0.0;
  long solves = 0;
  FAILBANK_TOGGLE_COLLECT;
  for (int r = 0; r < reps; ++r) {
    for (const auto& p : pool) {
      qp.solve(p, s);
      sink += s.v.x();
    }
  }
  FAILBANK_TOGGLE_COLLECT;
  solves = static_cast<long>(reps) * static_cast<long>(pool.size());
  std::printf("m %d subset %s solves %ld (pool infeasible %d/4096) checksum %.17g\n", m, subset, solves, infeasible, sink);
  return 0;
}

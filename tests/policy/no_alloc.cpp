// A training step and a sampled chunk of MlpFlowPolicy allocate nothing after warm-up. This
// executable replaces malloc & co. (glibc's __libc_* entry points do the real work) and counts the
// calls made while the check is armed; operator new and Eigen's aligned_malloc both end up here.
#include <catch2/catch.hpp>

#include <cstddef>
#include <vector>

#include "failbank/policy/mlp_flow_policy.hpp"
#include "failbank/update/adamw.hpp"
#include "failbank/update/flow_matching.hpp"
#include "failbank/update/recipe.hpp"
#include "failbank/update/weighted_loss.hpp"

extern "C" {
void* __libc_malloc(std::size_t);
void* __libc_calloc(std::size_t, std::size_t);
void* __libc_realloc(void*, std::size_t);
void* __libc_memalign(std::size_t, std::size_t);
}

namespace {
bool g_armed = false;
long g_allocs = 0;
}  // namespace

extern "C" {
void* malloc(std::size_t n) {
  if (g_armed) ++g_allocs;
  return __libc_malloc(n);
}
void* calloc(std::size_t a, std::size_t b) {
  if (g_armed) ++g_allocs;
  return __libc_calloc(a, b);
}
void* realloc(void* p, std::size_t n) {
  if (g_armed) ++g_allocs;
  return __libc_realloc(p, n);
}
void* aligned_alloc(std::size_t al, std::size_t n) {
  if (g_armed) ++g_allocs;
  return __libc_memalign(al, n);
}
int posix_memalign(void** out, std::size_t al, std::size_t n) {
  if (g_armed) ++g_allocs;
  *out = __libc_memalign(al, n);
  return *out ? 0 : 12;
}
}

using namespace failbank;

template <class Scalar>
long allocations_in_steps() {
  Rng rng(1);
  policy::BasicMlpFlowPolicy<Scalar> p(policy::MlpFlowConfig{}, rng);  // the default size
  update::UpdateRecipe recipe;
  p.reset_adapter(recipe.lora, rng);
  const Eigen::Index b = 32, hd = 80;
  std::vector<Eigen::VectorXd> os(32, Eigen::VectorXd::Ones(16));
  std::vector<const Eigen::VectorXd*> op;
  for (auto& o : os) op.push_back(&o);
  update::FlowMatrix a(b, hd), e(b, hd), xt(b, hd), u(b, hd), v(b, hd), dv(b, hd);
  update::fill_normal(a, rng);
  update::fill_normal(e, rng);
  Eigen::VectorXd tau = Eigen::VectorXd::Constant(b, 0.5);
  Eigen::MatrixXd losses(b, 10), coeff(b, 10);
  std::vector<double> w(32, 1.0);
  update::AdamW<Scalar> opt(p.parameters().size(), recipe.adamw);
  PaddedChunk noise = PaddedChunk::Ones(10, 8), out(10, 8);
  auto step = [&](int t) {
    update::make_xt(a, e, tau, xt);
    update::flow_target(a, e, u);
    p.velocity(op, xt, tau, v);
    update::per_step_losses(v, u, 10, 8, update::PaddedDims::count, losses);
    update::weighted_first_k_loss(losses, w, recipe.loss, 1.0, &coeff);
    update::velocity_gradient(v, u, coeff, 8, update::PaddedDims::count, dv);
    p.zero_gradient();
    p.backward(dv);
    opt.step(p.parameters(), p.gradient(), recipe.schedule(t));
    p.sample_into(os[0], noise, out);
  };
  step(0);
  step(1);
  g_allocs = 0;
  g_armed = true;
  for (int t = 2; t < 6; ++t) step(t);
  g_armed = false;
  return g_allocs;
}

TEST_CASE("a LoRA training step and a sampled chunk allocate nothing after warm-up", "[policy][alloc]") {
  // sanity: the counter sees allocations at all
  g_allocs = 0;
  g_armed = true;
  std::vector<int>* probe = new std::vector<int>(100);
  g_armed = false;
  delete probe;
  REQUIRE(g_allocs >= 1);
  REQUIRE(allocations_in_steps<double>() == 0);
  REQUIRE(allocations_in_steps<float>() == 0);
}

// An outside project: find_package(failbank) + the umbrella header, used for real.
#include <failbank/failbank.hpp>

#include <cstdio>

int main() {
  failbank::Rng rng(7);
  failbank::Action a = failbank::Action::Zero();
  a[0] = rng.uniform(-1.0, 1.0);
  std::printf("failbank %s consumer ok: %.3f\n", failbank::version_string, a[0]);
  return (a[0] >= -1.0 && a[0] <= 1.0) ? 0 : 1;
}

// An outside project: find_package(failbank) + the umbrella header, used for real; and an env and
// a policy of its own through Stages 1-2 with public headers only (own_env.cpp).
#include <failbank/failbank.hpp>

#include <cstdio>
#include <filesystem>

int run_own_env(const std::filesystem::path& dir);

int main() {
  failbank::Rng rng(7);
  failbank::Action a = failbank::Action::Zero();
  a[0] = rng.uniform(-1.0, 1.0);
  std::printf("failbank %s consumer ok: %.3f\n", failbank::version_string, a[0]);
  if (!(a[0] >= -1.0 && a[0] <= 1.0)) return 1;
  return run_own_env(std::filesystem::temp_directory_path() / "failbank_consumer_own_env");
}

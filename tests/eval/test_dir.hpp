#pragma once
// The eval tests' scratch directory: $FAILBANK_TEST_TMP (or /tmp/failbank_test_tmp)/eval/<name>,
// removed first so that every test starts from nothing. ctest runs each case in its own process,
// so each case names its own directory.
#include <cstdlib>
#include <filesystem>
#include <string>

namespace failbank::test {

inline std::filesystem::path eval_test_dir(const std::string& name, bool create = true) {
  const char* env = std::getenv("FAILBANK_TEST_TMP");
  std::filesystem::path d = std::filesystem::path(env ? env : "/tmp/failbank_test_tmp") / "eval" / name;
  std::filesystem::remove_all(d);
  if (create) std::filesystem::create_directories(d);
  return d;
}

}  // namespace failbank::test

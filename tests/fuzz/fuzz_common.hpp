#pragma once
// Shared by the libFuzzer targets (tests/fuzz/README.md). A target fails -- libFuzzer saves the
// input as a crash artifact -- on a sanitizer report, on any exception that is not a
// failbank::error (std::bad_alloc, std::length_error, nlohmann's exceptions, std::stod's ...), and
// on a broken contract checked with FUZZ_REQUIRE (fast and general parser disagree, a written
// value does not read back the same).
#include <cstdio>
#include <cstdlib>
#include <exception>
#include <string_view>

#include "failbank/core/error.hpp"

#define FUZZ_REQUIRE(cond)                                                                  \
  do {                                                                                      \
    if (!(cond)) {                                                                          \
      std::fprintf(stderr, "fuzz contract violated at %s:%d: %s\n", __FILE__, __LINE__, #cond); \
      std::abort();                                                                         \
    }                                                                                       \
  } while (0)

namespace failbank::fuzz {

inline std::string_view as_text(const unsigned char* data, std::size_t size) {
  return {reinterpret_cast<const char*>(data), size};
}

/// Run `fn`; a failbank::error is the reader's documented refusal (returns false), anything else
/// escaping is a finding: its type and message are printed and the process aborts.
template <class Fn>
bool refuses_only_with_failbank_errors(Fn&& fn) {
  try {
    fn();
    return true;
  } catch (const failbank::error&) {
    return false;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "non-failbank exception escaped the reader: %s\n", e.what());
    std::abort();
  } catch (...) {
    std::fprintf(stderr, "non-std exception escaped the reader\n");
    std::abort();
  }
}

}  // namespace failbank::fuzz

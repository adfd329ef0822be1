// The bytes of a safetensors file through update::parse_safetensors (the reader behind
// read_safetensors): failbank::format_error is the only refusal, and an accepted file is
// self-consistent (every tensor holds exactly prod(shape) values).
#include "failbank/update/safetensors.hpp"
#include "fuzz_common.hpp"

using namespace failbank;

extern "C" int LLVMFuzzerTestOneInput(const unsigned char* data, std::size_t size) {
  update::SafetensorsFile f;
  if (!fuzz::refuses_only_with_failbank_errors([&] { f = update::parse_safetensors(fuzz::as_text(data, size), "fuzz.safetensors"); }))
    return 0;
  for (const auto& entry : f.tensors) {
    const update::Tensor& t = entry.second;
    std::size_t n = 0;
    FUZZ_REQUIRE(fuzz::refuses_only_with_failbank_errors([&] { n = t.numel(); }));
    FUZZ_REQUIRE(t.values.size() == n && t.name == entry.first);
  }
  return 0;
}

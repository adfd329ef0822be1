// Policy and adapter files through policy::MlpFlowPolicy's loaders (from_safetensors, load_from,
// load_adapter_from). The first input byte picks the mode:
//   0: the rest is "key=value" lines (a line without '=' deletes the key) applied to the metadata
//      of a valid tiny base file, which then goes through from_safetensors;
//   1: the same over a valid adapter file, loaded by load_adapter_from into a tiny policy;
//   2: the rest is a whole safetensors file, through from_safetensors and load_adapter_from.
// Contract: only failbank errors leave the loaders (no std::bad_alloc from a hostile width, no
// std::stod exception), a loaded policy has the file's shapes, and a refused adapter leaves the
// policy without one.
#include <unistd.h>

#include <filesystem>
#include <string>

#include "failbank/policy/mlp_flow_policy.hpp"
#include "fuzz_common.hpp"

using namespace failbank;
namespace fs = std::filesystem;

namespace {
policy::MlpFlowConfig tiny() {
  policy::MlpFlowConfig c;
  c.observation_dim = 2;
  c.width = 4;
  c.depth = 1;
  c.horizon = 1;
  c.model_dim = 7;
  c.time_embedding_dim = 2;
  c.num_sampling_steps = 2;
  return c;
}
struct Fixture {
  update::SafetensorsFile base, adapter;
  Fixture() {
    const char* t = std::getenv("TMPDIR");
    const fs::path dir = fs::path(t ? t : "/tmp") / ("failbank_fuzz_policy_" + std::to_string(::getpid()));
    fs::create_directories(dir);
    Rng rng(1);
    policy::MlpFlowPolicy p(tiny(), rng);
    update::LoraConfig lc;
    lc.rank = 2;
    lc.alpha = 4;
    p.reset_adapter(lc, rng);
    p.save(dir / "base.safetensors");
    p.save_adapter(dir / "adapter.safetensors");
    base = update::read_safetensors(dir / "base.safetensors");
    adapter = update::read_safetensors(dir / "adapter.safetensors");
    fs::remove_all(dir);
  }
};
void apply_lines(std::string_view text, update::SafetensorsFile& f) {
  while (!text.empty()) {
    const auto nl = text.find('\n');
    const std::string_view line = text.substr(0, nl);
    text = nl == std::string_view::npos ? std::string_view{} : text.substr(nl + 1);
    const auto eq = line.find('=');
    if (eq == std::string_view::npos) f.metadata.erase(std::string(line));
    else f.metadata[std::string(line.substr(0, eq))] = std::string(line.substr(eq + 1));
  }
}
void check_loaded(const policy::MlpFlowPolicy& p, const update::SafetensorsFile& f) {
  for (int l = 0; l < p.num_layers(); ++l)
    FUZZ_REQUIRE(fuzz::refuses_only_with_failbank_errors(
        [&] { (void)f.expect("layers." + std::to_string(l) + ".weight", {p.layer_in(l), p.layer_out(l)}); }));
}
void try_adapter(const update::SafetensorsFile& f) {
  Rng rng(2);
  policy::MlpFlowPolicy p(tiny(), rng);
  if (!fuzz::refuses_only_with_failbank_errors([&] { p.load_adapter_from(f); })) FUZZ_REQUIRE(!p.has_adapter());
}
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const unsigned char* data, std::size_t size) {
  static const Fixture fx;
  if (size == 0) return 0;
  const std::string_view rest = fuzz::as_text(data + 1, size - 1);
  switch (data[0] % 3) {
    case 0: {
      update::SafetensorsFile f = fx.base;
      apply_lines(rest, f);
      std::optional<policy::MlpFlowPolicy> p;
      if (fuzz::refuses_only_with_failbank_errors([&] { p.emplace(policy::MlpFlowPolicy::from_safetensors(f)); })) check_loaded(*p, f);
      break;
    }
    case 1: {
      update::SafetensorsFile f = fx.adapter;
      apply_lines(rest, f);
      try_adapter(f);
      break;
    }
    default: {
      update::SafetensorsFile f;
      if (!fuzz::refuses_only_with_failbank_errors([&] { f = update::parse_safetensors(rest, "fuzz.safetensors"); })) break;
      std::optional<policy::MlpFlowPolicy> p;
      if (fuzz::refuses_only_with_failbank_errors([&] { p.emplace(policy::MlpFlowPolicy::from_safetensors(f)); })) check_loaded(*p, f);
      try_adapter(f);
      break;
    }
  }
  return 0;
}

// Hostile policy and adapter files: every problem is a failbank::format_error naming the file and
// the metadata key or tensor, found before anything sized by the file is allocated.
#include <catch2/catch.hpp>

#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

#include "failbank/policy/mlp_flow_policy.hpp"

using failbank::Rng;
using failbank::policy::MlpFlowConfig;
using failbank::policy::MlpFlowPolicy;
using namespace failbank::update;

namespace {
MlpFlowConfig small_cfg() {
  MlpFlowConfig c;
  c.observation_dim = 6;
  c.width = 24;
  c.depth = 3;
  c.horizon = 5;
  c.model_dim = 8;
  c.time_embedding_dim = 8;
  return c;
}
std::filesystem::path load_dir() {
  const char* t = std::getenv("FAILBANK_TEST_TMP");
  std::filesystem::path p = t ? t : std::filesystem::temp_directory_path() / "failbank_policy";
  p /= "policy_load";
  std::filesystem::create_directories(p);
  return p;
}
/// Copy `in` to `out` with one metadata key replaced.
void with_meta(const std::filesystem::path& in, const std::filesystem::path& out, const std::string& key,
               const std::string& value) {
  const SafetensorsFile f = read_safetensors(in);
  std::vector<Tensor> ts;
  for (const auto& [name, t] : f.tensors) ts.push_back(t);
  auto meta = f.metadata;
  meta[key] = value;
  write_safetensors(out, ts, meta);
}
/// `fn` throws a failbank::format_error whose message names the file and `field`.
template <class Fn>
void require_format_error(Fn&& fn, const std::string& file, const std::string& field) {
  try {
    fn();
    FAIL("expected a failbank::format_error naming " << field);
  } catch (const failbank::format_error& e) {
    INFO(e.what());
    REQUIRE_THAT(e.what(), Catch::Contains(file) && Catch::Contains(field));
  }
}
struct Files {
  std::filesystem::path dir, base, adapter;
};
Files saved() {
  Files f{load_dir(), load_dir() / "base.safetensors", load_dir() / "adapter.safetensors"};
  Rng rng(3);
  MlpFlowPolicy p(small_cfg(), rng);
  LoraConfig lc;
  lc.rank = 4;
  lc.alpha = 8;
  p.reset_adapter(lc, rng);
  p.save(f.base);
  p.save_adapter(f.adapter);
  return f;
}
}  // namespace

TEST_CASE("policy metadata sizes are bounded before allocation", "[policy][io][hostile]") {
  const Files f = saved();
  // width 1e8 made from_file allocate 1e16 weights: std::bad_alloc (the ASan build aborted).
  with_meta(f.base, f.dir / "w1e8.safetensors", "width", "100000000");
  require_format_error([&] { (void)MlpFlowPolicy::from_file(f.dir / "w1e8.safetensors"); }, "w1e8.safetensors", "width");
  // A width inside the bound whose tensors are not in the file is refused from the tensor shapes,
  // before the 2^40-weight buffer is allocated.
  with_meta(f.base, f.dir / "w2e20.safetensors", "width", "1048576");
  require_format_error([&] { (void)MlpFlowPolicy::from_file(f.dir / "w2e20.safetensors"); }, "w2e20.safetensors",
                       "layers.0.weight");
  // A hidden layer count beyond the bound, a sampling-step count beyond the bound.
  with_meta(f.base, f.dir / "depth.safetensors", "depth", "4294967298");
  require_format_error([&] { (void)MlpFlowPolicy::from_file(f.dir / "depth.safetensors"); }, "depth.safetensors", "depth");
  with_meta(f.base, f.dir / "steps.safetensors", "num_sampling_steps", "2000000000");
  require_format_error([&] { (void)MlpFlowPolicy::from_file(f.dir / "steps.safetensors"); }, "steps.safetensors",
                       "num_sampling_steps");
  // Adapter rank 1e9 made load_adapter allocate ~1e11 values (bad_alloc); now the missing
  // tensors of that rank are named first.
  with_meta(f.adapter, f.dir / "rank.safetensors", "lora_rank", "1000000000");
  Rng rng(5);
  MlpFlowPolicy p(small_cfg(), rng);
  require_format_error([&] { p.load_adapter(f.dir / "rank.safetensors"); }, "rank.safetensors", "lora_rank");
  with_meta(f.adapter, f.dir / "rank2.safetensors", "lora_rank", "1000000");
  require_format_error([&] { p.load_adapter(f.dir / "rank2.safetensors"); }, "rank2.safetensors", "lora_a");
  REQUIRE_FALSE(p.has_adapter());  // a refused adapter leaves the policy as it was
  // The unmodified files still load.
  auto q = MlpFlowPolicy::from_file(f.base);
  q.load_adapter(f.adapter);
  REQUIRE(q.lora().rank == 4);
}

TEST_CASE("policy metadata is parsed strictly and only failbank errors leave the loaders", "[policy][io][hostile]") {
  const Files f = saved();
  Rng rng(5);
  MlpFlowPolicy p(small_cfg(), rng);
  // std::stod's std::invalid_argument and std::out_of_range escaped load()'s config check.
  with_meta(f.base, f.dir / "minp.safetensors", "min_period", "abc");
  require_format_error([&] { p.load(f.dir / "minp.safetensors"); }, "minp.safetensors", "min_period");
  with_meta(f.base, f.dir / "maxp.safetensors", "max_period", "1e999");
  require_format_error([&] { p.load(f.dir / "maxp.safetensors"); }, "maxp.safetensors", "max_period");
  require_format_error([&] { (void)MlpFlowPolicy::from_file(f.dir / "maxp.safetensors"); }, "maxp.safetensors",
                       "max_period");
  // std::stoll read "24x" as 24 and the file was accepted; a trailing junk byte is an error now.
  with_meta(f.base, f.dir / "w24x.safetensors", "width", "24x");
  require_format_error([&] { (void)MlpFlowPolicy::from_file(f.dir / "w24x.safetensors"); }, "w24x.safetensors", "width");
  with_meta(f.base, f.dir / "wsp.safetensors", "width", " 24");
  require_format_error([&] { (void)MlpFlowPolicy::from_file(f.dir / "wsp.safetensors"); }, "wsp.safetensors", "width");
  // std::stoi read the layer list "1x" as layer 1 and loaded the adapter.
  with_meta(f.adapter, f.dir / "layers.safetensors", "lora_layers", "1x");
  require_format_error([&] { p.load_adapter(f.dir / "layers.safetensors"); }, "layers.safetensors", "lora_layers");
  with_meta(f.adapter, f.dir / "layers9.safetensors", "lora_layers", "0,9");
  require_format_error([&] { p.load_adapter(f.dir / "layers9.safetensors"); }, "layers9.safetensors", "lora_layers");
  with_meta(f.adapter, f.dir / "alpha.safetensors", "lora_alpha", "8 ");
  require_format_error([&] { p.load_adapter(f.dir / "alpha.safetensors"); }, "alpha.safetensors", "lora_alpha");
  with_meta(f.adapter, f.dir / "rankbig.safetensors", "lora_rank", "99999999999999999999");
  require_format_error([&] { p.load_adapter(f.dir / "rankbig.safetensors"); }, "rankbig.safetensors", "lora_rank");
  // A missing key is named too.
  {
    const SafetensorsFile src = read_safetensors(f.base);
    std::vector<Tensor> ts;
    for (const auto& [name, t] : src.tensors) ts.push_back(t);
    auto meta = src.metadata;
    meta.erase("horizon");
    write_safetensors(f.dir / "nohorizon.safetensors", ts, meta);
  }
  require_format_error([&] { (void)MlpFlowPolicy::from_file(f.dir / "nohorizon.safetensors"); }, "nohorizon.safetensors",
                       "horizon");
}

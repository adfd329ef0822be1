// Writes the seed corpus under tests/fuzz/corpus/<target>/ from the library's own writers (a
// synthetic store, its derived folds, a tiny policy): `fuzz_make_seeds <corpus dir>`. The seeds
// are committed; rerun this only when a format changes.
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <iostream>
#include <string>
#include <vector>

#include "failbank/admit/derive_store.hpp"
#include "failbank/policy/mlp_flow_policy.hpp"
#include "failbank/records/episode_store.hpp"
#include "failbank/records/file_io.hpp"
#include "failbank/records/synthetic.hpp"

using namespace failbank;
namespace fs = std::filesystem;

namespace {
void put(const fs::path& p, std::string_view bytes) {
  fs::create_directories(p.parent_path());
  std::ofstream out(p, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}
std::vector<std::string> lines_of(const std::string& text, std::size_t max) {
  std::vector<std::string> out;
  std::size_t pos = 0;
  while (pos < text.size() && out.size() < max) {
    const auto nl = text.find('\n', pos);
    out.push_back(text.substr(pos, nl - pos));
    pos = nl == std::string::npos ? text.size() : nl + 1;
  }
  return out;
}
}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    std::cerr << "usage: fuzz_make_seeds <corpus dir>\n";
    return 2;
  }
  const fs::path corpus = argv[1];
  const fs::path tmp = fs::temp_directory_path() / ("failbank_make_seeds_" + std::to_string(::getpid()));
  fs::remove_all(tmp);
  records::synthetic::StoreSpec spec;
  spec.episodes = 4;
  spec.steps_per_episode = 40;
  spec.distinct_blobs_per_episode = 1;
  spec.image_side = 2;
  spec.chunk_horizon = 2;
  spec.offsets = 2;
  records::synthetic::write_store(tmp / "store", spec);
  records::StoreReader reader(tmp / "store");
  const fs::path ep = reader.episode_dirs().at(0);

  // raw steps: canonical lines as the writer makes them, and one re-spaced (general parser only).
  const auto steps = lines_of(records::detail::read_file(ep / "raw_steps.jsonl"), 3);
  for (std::size_t i = 0; i < steps.size(); ++i) put(corpus / "raw_step" / ("canonical_" + std::to_string(i)), steps[i]);
  put(corpus / "raw_step" / "spaced", records::Json::parse(steps.at(1)).dump(1));

  // episode files: mode byte 0 = COMPLETE, 1 = episode.json.
  put(corpus / "episode_files" / "complete", std::string(1, '\0') + records::detail::read_file(ep / "COMPLETE"));
  put(corpus / "episode_files" / "manifest", std::string(1, '\1') + records::detail::read_file(ep / "episode.json"));

  // derived records: a few lines of every fold file.
  admit::DeriveOptions opt;
  opt.threads = 1;
  (void)admit::derive_store(tmp / "store", opt, tmp / "derived_root");
  int n = 0;
  std::vector<fs::path> files;
  for (const auto& e : fs::recursive_directory_iterator(tmp / "derived_root"))
    if (e.is_regular_file() && e.path().extension() == ".jsonl") files.push_back(e.path());
  std::sort(files.begin(), files.end());
  for (const auto& f : files)
    for (const auto& l : lines_of(records::detail::read_file(f), 2)) put(corpus / "derived_record" / ("line_" + std::to_string(n++)), l);

  // safetensors and policy metadata: a tiny policy (the fuzz_policy_metadata fixture's shape).
  policy::MlpFlowConfig c;
  c.observation_dim = 2;
  c.width = 4;
  c.depth = 1;
  c.horizon = 1;
  c.model_dim = 7;
  c.time_embedding_dim = 2;
  c.num_sampling_steps = 2;
  Rng rng(1);
  policy::MlpFlowPolicy p(c, rng);
  update::LoraConfig lc;
  lc.rank = 2;
  lc.alpha = 4;
  p.reset_adapter(lc, rng);
  p.save(tmp / "base.safetensors");
  p.save_adapter(tmp / "adapter.safetensors");
  update::write_safetensors(tmp / "mixed.safetensors",
                            {update::Tensor{"a", update::Dtype::f32, {2, 2}, {1, -2, 0.5, 4}},
                             update::Tensor{"b", update::Dtype::f64, {3}, {1e-300, -0.0, 7}},
                             update::Tensor{"empty", update::Dtype::f64, {0, 5}, {}}},
                            {{"format", "seed"}});
  for (const char* name : {"base", "adapter", "mixed"})
    put(corpus / "safetensors" / name, records::detail::read_file(tmp / (std::string(name) + ".safetensors")));
  put(corpus / "policy_metadata" / "base_width", std::string(1, '\0') + "width=4\n");
  put(corpus / "policy_metadata" / "base_periods", std::string(1, '\0') + "min_period=0.004\nmax_period=4\n");
  put(corpus / "policy_metadata" / "adapter_rank", std::string(1, '\1') + "lora_rank=2\nlora_layers=0,1\n");
  put(corpus / "policy_metadata" / "adapter_alpha", std::string(1, '\1') + "lora_alpha=4\n");
  put(corpus / "policy_metadata" / "file_base", std::string(1, '\2') + records::detail::read_file(tmp / "base.safetensors"));
  put(corpus / "policy_metadata" / "file_adapter", std::string(1, '\2') + records::detail::read_file(tmp / "adapter.safetensors"));
  fs::remove_all(tmp);
  std::cout << "seeds written under " << corpus << "\n";
  return 0;
}

// Write a small synthetic schema-v1 episode store (records::synthetic) for trying the CLI and for
// the ctest smoke test: make_synthetic_store ROOT [--episodes N] [--steps N] [--seed S] [--offsets K]
#include <CLI/CLI.hpp>

#include <cstdio>
#include <exception>

#include "failbank/records/synthetic.hpp"

int main(int argc, char** argv) {
  CLI::App app{"write a synthetic FailBank episode store"};
  std::string root;
  failbank::records::synthetic::StoreSpec spec;
  spec.image_side = 4;
  spec.distinct_blobs_per_episode = 1;
  app.add_option("root", root, "store root (created)")->required();
  app.add_option("--episodes", spec.episodes, "episodes");
  app.add_option("--steps", spec.steps_per_episode, "steps per episode");
  app.add_option("--seed", spec.seed, "seed");
  app.add_option("--offsets", spec.offsets, "initial-state offsets (episode i gets i mod offsets)");
  app.add_option("--label", spec.label, "run label (changes the episode ids)");
  CLI11_PARSE(app, argc, argv);
  try {
    failbank::records::synthetic::write_store(root, spec);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "make_synthetic_store: %s\n", e.what());
    return 1;
  }
  std::printf("wrote %zu episodes x %zu steps to %s\n", spec.episodes, spec.steps_per_episode, root.c_str());
  return 0;
}

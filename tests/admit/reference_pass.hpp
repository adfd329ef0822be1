#pragma once
// The reference Stage 2 pass the pipeline's fast paths are checked against, byte for byte:
// StoreReader::load_all, derive_episode, canonical_json(to_json_value(d)) and admit_train, one
// episode after another. Shared by fast_path.test.cpp and step_view.test.cpp.
#include <filesystem>
#include <fstream>
#include <map>
#include <string>
#include <vector>

#include "failbank/admit/derive_store.hpp"

namespace failbank::test {

/// A whole file's bytes; throws naming the path if it cannot be read, so a comparison of two
/// missing files never passes as two empty ones.
inline std::string slurp(const std::filesystem::path& p) { return records::detail::read_file(p); }

/// The files the old sequential path writes, built with the reference pieces only:
/// StoreReader::load_all, derive_episode, canonical_json(to_json_value(d)) and admit_train.
struct Expected {
  std::map<std::string, std::string> derived_train, derived_validation, round_train;
  std::vector<std::string> refusals;
  std::size_t episodes = 0;
};

inline Expected reference_pass(const std::filesystem::path& root, const std::vector<std::string>& folds,
                               const admit::AdmitConfig& cfg, const records::ReaderOptions& reader_options = {}) {
  Expected e;
  records::StoreReader reader(root, reader_options);
  auto [eps, scan] = reader.load_all();
  std::map<std::string, std::vector<records::DerivedRecord>> train;
  for (const auto& ep : eps) {
    admit::EpisodeOutcome o;
    try {
      o = admit::resolve_outcome(ep);
    } catch (const failbank::error& err) {
      e.refusals.push_back(ep.dir.string() + ": " + err.what());
      continue;
    }
    ++e.episodes;
    for (const auto& d : admit::derive_episode(ep.manifest, ep.steps, o)) {
      const std::string line = records::canonical_json(records::to_json_value(d)) + "\n";
      for (const auto& f : folds) {
        if (d.offset == f) {
          e.derived_validation[f] += line;
        } else {
          e.derived_train[f] += line;
          train[f].push_back(d);
        }
      }
    }
  }
  for (const auto& r : scan.refusals) e.refusals.push_back(r.message());
  for (const auto& f : folds) {
    const auto admitted = admit::admit_train(train[f], cfg);
    admit::verify_round(admitted.records, cfg);
    for (const auto& d : admitted.records) e.round_train[f] += records::canonical_json(records::to_json_value(d)) + "\n";
  }
  return e;
}

}  // namespace failbank::test

#pragma once
// Outcome attachment of Stage 2a (reference-implementation.md §3.3): the episode's eventual
// success and its initial-state offset (the fold key) come from the cell's result.json, found via
// episode.json's result_ref.path (absolute in the release's normal path, relative when its rollout
// was given a relative output path, "result.json" for its inline results) or an inline
// result.json in the episode directory. Fields: episodes[0].success (bool) and init_state_offset (top level, or in
// episodes[0]); the offset is stored as a string. episodes[0].policy_induced_cost is not used.
#include <filesystem>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/admit/derive.hpp"
#include "failbank/core/error.hpp"
#include "failbank/records/episode_store.hpp"
#include "failbank/records/file_io.hpp"
#include "failbank/records/sha256.hpp"

namespace failbank::admit {

/// Parse a result.json document. Throws format_error naming `file` and the field.
inline EpisodeOutcome parse_result_json(const nlohmann::json& j, const std::string& file) {
  auto bad = [&](const char* field, const std::string& what) -> EpisodeOutcome {
    throw format_error(ErrorSite{file, "", field}, what);
  };
  if (!j.is_object()) return bad("$", "result.json is not a JSON object");
  auto eps = j.find("episodes");
  if (eps == j.end() || !eps->is_array() || eps->empty() || !(*eps)[0].is_object())
    return bad("episodes", "expected a non-empty array of episode objects");
  const auto& e0 = (*eps)[0];
  auto succ = e0.find("success");
  if (succ == e0.end() || !succ->is_boolean()) return bad("episodes[0].success", "expected true/false");
  EpisodeOutcome out;
  out.eventual_success = succ->get<bool>();
  const nlohmann::json* off = nullptr;
  if (auto it = j.find("init_state_offset"); it != j.end()) off = &*it;
  else if (auto it0 = e0.find("init_state_offset"); it0 != e0.end()) off = &*it0;
  if (!off) return bad("init_state_offset", "missing (needed as the fold key)");
  if (off->is_number_integer()) out.offset = std::to_string(off->get<long long>());
  else if (off->is_string()) out.offset = off->get<std::string>();
  else return bad("init_state_offset", "expected an integer or a string");
  return out;
}

/// Resolve one loaded episode's outcome. Candidates, in order: result_ref.path as the release
/// resolves it (absolute, or relative to the working directory: pipeline/build_derived.py opens
/// `Path(rp)`), a relative result_ref.path against the episode directory, then the episode's own
/// result.json. When result_ref carries a sha256, the first candidate whose bytes match it is the
/// result (a file that exists but does not match is skipped, and if none matches the episode is
/// refused naming the file and result_ref.sha256: fail-closed); without a checksum the first
/// existing candidate is.
inline EpisodeOutcome resolve_outcome(const std::filesystem::path& dir, const records::EpisodeRaw& manifest) {
  namespace fs = std::filesystem;
  std::vector<fs::path> candidates;
  if (manifest.result_ref && !manifest.result_ref->path.empty()) {
    const fs::path p = manifest.result_ref->path;
    candidates.push_back(p);
    if (p.is_relative()) candidates.push_back(dir / p);
  }
  candidates.push_back(dir / records::kInlineResultFile);
  const std::string want = manifest.result_ref ? manifest.result_ref->sha256 : std::string();
  std::error_code ec;
  std::string mismatch;
  for (const fs::path& file : candidates) {
    if (!fs::is_regular_file(file, ec)) continue;
    const std::string text = records::detail::read_file(file);
    if (!want.empty() && records::sha256_hex(text) != want) {
      if (mismatch.empty()) mismatch = file.string();
      continue;
    }
    const nlohmann::json j = nlohmann::json::parse(text, nullptr, false);
    if (j.is_discarded()) throw format_error(ErrorSite{file.string(), manifest.episode_id, ""}, "not valid JSON");
    return parse_result_json(j, file.string());
  }
  if (!mismatch.empty())
    throw format_error(ErrorSite{mismatch, manifest.episode_id, "result_ref.sha256"},
                       "result.json does not match the checksum in episode.json");
  if (!manifest.result_ref)
    throw format_error(ErrorSite{(dir / records::kEpisodeManifestFile).string(), manifest.episode_id,
                                 records::keys::result_ref},
                       "no result_ref and no inline result.json: the episode outcome is unknown");
  throw format_error(ErrorSite{(dir / records::kEpisodeManifestFile).string(), manifest.episode_id, "result_ref.path"},
                     "result file '" + manifest.result_ref->path +
                         "' not found (as given, against the episode directory, or inline)");
}

inline EpisodeOutcome resolve_outcome(const records::LoadedEpisode& ep) { return resolve_outcome(ep.dir, ep.manifest); }
inline EpisodeOutcome resolve_outcome(const records::EpisodeView& ep) { return resolve_outcome(ep.dir, ep.manifest); }

}  // namespace failbank::admit

#pragma once
// Where a derived record's episode lives under a root that derived, admitted or merged it: a
// store-like root has episodes/<id[:2]>/<id>/ (records/episode_store.hpp's layout, often a
// symlink to the store's episodes/); a merged bank has episodes/<bank_round>/ -> that round's
// episodes/ (bank/merge.hpp). Used by admit and merge to fail closed on an episode that a fold
// still lists but that is gone.
#include <filesystem>
#include <optional>
#include <string>

namespace failbank::records {

/// The episode directory of `episode_id` under `root`, or nothing when `root` has no episodes/
/// (a bare derived root: nothing to check against). `bank_round` selects a merged bank's round.
inline std::optional<std::filesystem::path> source_episode_dir(const std::filesystem::path& root,
                                                               const std::string& episode_id,
                                                               const std::optional<std::string>& bank_round) {
  std::error_code ec;
  const std::filesystem::path episodes = root / "episodes";
  if (episode_id.size() < 2 || !std::filesystem::is_directory(episodes, ec)) return std::nullopt;
  std::filesystem::path base = episodes;
  if (bank_round && !bank_round->empty() && bank_round->find('/') == std::string::npos &&
      std::filesystem::is_directory(episodes / *bank_round, ec))
    base = episodes / *bank_round;
  return base / episode_id.substr(0, 2) / episode_id;
}

}  // namespace failbank::records

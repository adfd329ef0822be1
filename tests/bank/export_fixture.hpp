#pragma once
// A small derived, merged and admitted synthetic bank (two rounds) for the export tests.
#include <filesystem>

#include "failbank/admit/admit_store.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/bank/merge.hpp"
#include "failbank/records/synthetic.hpp"

namespace failbank::test {
namespace fs = std::filesystem;
inline fs::path make_export_bank(const fs::path& base) {
  records::synthetic::StoreSpec s1;
  s1.episodes = 12;  // as merge.test's round trip: enough for a triggered S1_early record
  s1.steps_per_episode = 70;
  s1.distinct_blobs_per_episode = 2;
  s1.seed = 11;
  s1.label = "export_r1";
  auto s2 = s1;
  s2.seed = 12;
  s2.label = "export_r2";
  records::synthetic::write_store(base / "r1", s1);
  records::synthetic::write_store(base / "r2", s2);
  admit::derive_store(base / "r1");
  admit::derive_store(base / "r2");
  bank::merge_bank({{"r1", base / "r1"}, {"r2", base / "r2"}}, base / "merged");
  admit::admit_store(base / "merged", base / "bank");
  return base / "bank";
}

}  // namespace failbank::test

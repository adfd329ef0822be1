#pragma once
// Write the four attribution banks (admit/controls.hpp) of one admitted fold next to each other:
//   <dst>/<control>/derived/folds/<fold>/{train.jsonl, validation.jsonl, manifest.json, control.json}
// train.jsonl is the control bank; validation and the fold manifest are copied byte for byte (the
// guard's held-out data is the same for every arm); control.json records the control, the seed,
// the λ_q to train with and how many records were changed.
//
// The whole <dst> is built in a sibling work directory and published with one rename
// (records/output_guard.hpp publish_dir), so a kill leaves the old four banks or the new four,
// never SFT0 of one run beside SHAM of another. The other folds of an existing <dst> (written by
// an earlier `controls --fold`) are carried into the new tree (hard links: every file here is
// written whole and renamed into place, never changed in place).
#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/admit/controls.hpp"
#include "failbank/admit/derived_io.hpp"
#include "failbank/core/compilation.hpp"
#include "failbank/records/output_guard.hpp"

namespace failbank::admit {

namespace detail {
/// Place `from` at `to` (neither existing yet): hard links for files, copies where links fail,
/// symlinks as symlinks, directories recursively, leaving out every path in `skip`.
inline void carry_tree(const fs::path& from, const fs::path& to, const std::vector<fs::path>& skip) {
  std::error_code ec;
  records::detail::make_dirs(to);
  for (const auto& e : fs::directory_iterator(from)) {
    const fs::path& p = e.path();
    bool skipped = false, around = false;
    for (const auto& s : skip) {
      skipped = skipped || p == s;
      around = around || (s != p && records::detail::path_within(s, p));
    }
    if (skipped) continue;
    const fs::path dest = to / p.filename();
    if (around && e.is_directory(ec) && !e.is_symlink(ec)) {
      carry_tree(p, dest, skip);
      continue;
    }
    const auto opts = fs::copy_options::recursive | fs::copy_options::copy_symlinks;
    fs::copy(p, dest, opts | fs::copy_options::create_hard_links, ec);
    if (ec) {
      ec.clear();
      fs::remove_all(dest, ec);
      fs::copy(p, dest, opts, ec);
      if (ec) throw io_error(ErrorSite{p.string(), "", ""}, "cannot carry it into the new output: " + ec.message());
    }
  }
}

/// Everything of an existing controls output `dst` except the four banks' `fold` (which this run
/// replaces) and the marker, carried into the work tree `work`, so publishing `work` keeps the
/// other folds and anything else that lives there (e.g. the blobs links of examples/paper).
inline void carry_other_control_folds(const fs::path& dst, const fs::path& work, const std::string& fold) {
  std::error_code ec;
  if (!fs::is_directory(dst, ec) || fs::is_empty(dst, ec)) return;
  std::vector<fs::path> skip{dst / records::kWriterMarkerFile};
  for (const Control c : {Control::sft0, Control::sham, Control::sftpos, Control::correction_only})
    skip.push_back(dst / std::string(control_name(c)) / "derived" / "folds" / fold);
  carry_tree(dst, work, skip);
}
}  // namespace detail

struct ControlsSummary {
  std::vector<ControlBank> banks;  ///< records cleared after writing; counts kept
};

/// `replace_unmarked` (`failbank controls --force`): replace an existing `dst` that carries no
/// controls marker (written before markers existed); overlaps with `src` are still refused.
FAILBANK_DECL ControlsSummary write_controls(const fs::path& src, const fs::path& dst, const std::string& fold,
                                             std::uint64_t seed, double quiet_weight, const Thresholds& th = {},
                                             bool replace_unmarked = false)
#if FAILBANK_DEFINITIONS
{
  records::require_plain_name("fold", fold);
  // Fail closed on the output (records/output_guard.hpp): not the source, not inside or around
  // it, and an existing destination only if write_controls wrote it.
  {
    std::vector<fs::path> inputs{src};
    for (const char* sub : {"blobs", "episodes"})
      if (fs::exists(src / sub)) inputs.push_back(src / sub);
    records::refuse_overlap("controls", dst, inputs);
    records::check_output_dir("controls", dst, replace_unmarked);
  }
  const fs::path in_dir = src / "derived" / "folds" / fold;
  const auto bank = read_derived(in_dir / "train.jsonl");
  Rng rng(seed);
  ControlsSummary out;
  out.banks.push_back(sft0_bank(bank, quiet_weight, th));
  out.banks.push_back(sham_bank(bank, rng, quiet_weight, th));
  out.banks.push_back(sftpos_bank(bank, quiet_weight));
  out.banks.push_back(correction_only_bank(bank));
  records::WorkDirGuard work{records::make_work_dir(dst)};
  detail::carry_other_control_folds(dst, work.path, fold);
  for (auto& b : out.banks) {
    const fs::path dir = work.path / std::string(control_name(b.control)) / "derived" / "folds" / fold;
    write_derived(dir / "train.jsonl", b.records);
    for (const char* f : {"validation.jsonl", "manifest.json"})
      if (fs::is_regular_file(in_dir / f)) copy_file_atomic(in_dir / f, dir / f);
    write_json_file(dir / "control.json", nlohmann::json{{"control", control_name(b.control)},
                                                          {"source", fs::absolute(in_dir / "train.jsonl").string()},
                                                          {"seed", seed},
                                                          {"quiet_weight", b.quiet_weight},
                                                          {"train_records", b.records.size()},
                                                          {"changed", b.changed}});
    b.records.clear();
  }
  records::write_marker(work.path, "controls");
  records::publish_dir(work.path, dst);
  work.armed = false;
  return out;
}
#else
;
#endif

}  // namespace failbank::admit

#pragma once
// Write the four attribution banks (admit/controls.hpp) of one admitted fold next to each other:
//   <dst>/<control>/derived/folds/<fold>/{train.jsonl, validation.jsonl, manifest.json, control.json}
// train.jsonl is the control bank; validation and the fold manifest are copied byte for byte (the
// guard's held-out data is the same for every arm); control.json records the control, the seed,
// the λ_q to train with and how many records were changed.
#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/admit/controls.hpp"
#include "failbank/admit/derived_io.hpp"
#include "failbank/records/output_guard.hpp"

namespace failbank::admit {

struct ControlsSummary {
  std::vector<ControlBank> banks;  ///< records cleared after writing; counts kept
};

inline ControlsSummary write_controls(const fs::path& src, const fs::path& dst, const std::string& fold,
                                      std::uint64_t seed, double quiet_weight, const Thresholds& th = {}) {
  records::require_plain_name("fold", fold);
  // Fail closed on the output (records/output_guard.hpp): not the source, not inside or around
  // it, and an existing destination only if write_controls wrote it.
  {
    std::vector<fs::path> inputs{src};
    for (const char* sub : {"blobs", "episodes"})
      if (fs::exists(src / sub)) inputs.push_back(src / sub);
    records::refuse_overlap("controls", dst, inputs);
    records::check_output_dir("controls", dst);
  }
  const fs::path in_dir = src / "derived" / "folds" / fold;
  const auto bank = read_derived(in_dir / "train.jsonl");
  Rng rng(seed);
  ControlsSummary out;
  out.banks.push_back(sft0_bank(bank, quiet_weight, th));
  out.banks.push_back(sham_bank(bank, rng, quiet_weight, th));
  out.banks.push_back(sftpos_bank(bank, quiet_weight));
  out.banks.push_back(correction_only_bank(bank));
  records::detail::make_dirs(dst);
  records::write_marker(dst, "controls");
  for (auto& b : out.banks) {
    const fs::path dir = dst / std::string(control_name(b.control)) / "derived" / "folds" / fold;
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
  return out;
}

}  // namespace failbank::admit

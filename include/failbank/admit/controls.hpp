#pragma once
// The attribution banks of paper App. C.4 ("Attribution Controls"): built from an admitted bank,
// with every field other than the one under test left unchanged.
//   SFT0            corrected targets (a nonzero residual over the clipped nominal) replaced by
//                   the clipped nominal: the residual becomes zero;
//   SHAM            the residual's direction randomised (uniform on the sphere, seeded
//                   failbank::Rng), its magnitude kept;
//   SFTPOS          only records of successful episodes;
//   correction-only the bank unchanged, trained with quiet weight λ_q = 0 (quiet anchors carry
//                   no weight; they still sit in the bank and fill batches).
#include <algorithm>
#include <cmath>
#include <functional>
#include <tuple>
#include <span>
#include <string_view>
#include <vector>

#include "failbank/admit/admission.hpp"
#include "failbank/admit/round.hpp"
#include "failbank/core/compilation.hpp"
#include "failbank/core/rng.hpp"
#include "failbank/records/content_order.hpp"
#include "failbank/records/schema.hpp"

namespace failbank::admit {

enum class Control { sft0, sham, sftpos, correction_only };

inline constexpr std::string_view control_name(Control c) {
  switch (c) {
    case Control::sft0: return "sft0";
    case Control::sham: return "sham";
    case Control::sftpos: return "sftpos";
    case Control::correction_only: return "correction_only";
  }
  return "sft0";
}

struct ControlBank {
  Control control = Control::sft0;
  std::vector<records::DerivedRecord> records;
  double quiet_weight = 0.0;  ///< λ_q the control is meant to be trained with
  std::size_t changed = 0;    ///< records whose target changed / records removed
};

/// A record the controls act on: triggered, with a target off the clipped nominal.
inline bool is_corrected_target(const records::DerivedRecord& d, const Thresholds& th = {}) {
  return d.triggered && has_residual(d, th);
}

inline ControlBank sft0_bank(std::span<const records::DerivedRecord> bank, double quiet_weight,
                             const Thresholds& th = {}) {
  ControlBank out{Control::sft0, {bank.begin(), bank.end()}, quiet_weight, 0};
  for (auto& d : out.records)
    if (is_corrected_target(d, th)) {
      d.teacher_target.head<3>() = clipped_nominal_translation(d.nominal_action, th.max_translation);
      ++out.changed;
    }
  return out;
}

/// A direction uniform on the unit sphere (normalised standard normal; redrawn if degenerate).
inline Vec3 random_direction(Rng& rng) {
  for (;;) {
    // z, y, x: the order GCC's right-to-left argument evaluation gave when the controls were
    // fixed, written out for every compiler (argument evaluation order is unspecified).
    const double z = rng.normal(), y = rng.normal(), x = rng.normal();
    const Vec3 v(x, y, z);
    const double n = v.norm();
    if (n > 1e-12) return v / n;
  }
}

/// One direction per corrected target, drawn in content order (bank round, offset, step, infer
/// call, record id) rather than file order: a bank's file order follows its episode ids, which
/// carry a pid and a timestamp, so drawing in file order gave different SHAM banks from the same
/// seed and the same records. Same seed, same records → same bank, whatever their order.
FAILBANK_DECL ControlBank sham_bank(std::span<const records::DerivedRecord> bank, Rng& rng, double quiet_weight,
                                    const Thresholds& th = {})
#if FAILBANK_DEFINITIONS
{
  ControlBank out{Control::sham, {bank.begin(), bank.end()}, quiet_weight, 0};
  std::vector<std::size_t> order;
  for (std::size_t i = 0; i < out.records.size(); ++i)
    if (is_corrected_target(out.records[i], th)) order.push_back(i);
  auto key = [&](std::size_t i) { return records::content_order_key(out.records[i]); };
  std::stable_sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) { return key(a) < key(b); });
  for (std::size_t i : order) {
    records::DerivedRecord& d = out.records[i];
    const Vec3 base = clipped_nominal_translation(d.nominal_action, th.max_translation);
    const double magnitude = (d.teacher_target.head<3>() - base).norm();
    d.teacher_target.head<3>() = base + magnitude * random_direction(rng);
    ++out.changed;
  }
  return out;
}
#else
;
#endif

inline ControlBank sftpos_bank(std::span<const records::DerivedRecord> bank, double quiet_weight) {
  ControlBank out{Control::sftpos, {}, quiet_weight, 0};
  for (const auto& d : bank) {
    if (d.eventual_success) out.records.push_back(d);
    else ++out.changed;
  }
  return out;
}

inline ControlBank correction_only_bank(std::span<const records::DerivedRecord> bank) {
  ControlBank out{Control::correction_only, {bank.begin(), bank.end()}, 0.0, 0};
  for (const auto& d : bank)
    if (!d.triggered && d.quiet) ++out.changed;  // quiet anchors whose weight drops to 0
  return out;
}

}  // namespace failbank::admit

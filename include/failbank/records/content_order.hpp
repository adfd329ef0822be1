#pragma once
// The content order of derived records: (bank round, offset, step, infer call, record id).
//
// Why: a bank's file order follows its episode ids, and an episode id carries the collecting
// process's pid and a timestamp (records/episode_store.hpp), so two otherwise identical runs write
// the same records in different orders. Everything that consumes a bank in sequence (the update's
// training set and held-out V, loop/arena_stages.hpp; the bank-variant arms,
// loop/bank_ablations.hpp; SHAM's direction draws, admit/controls.hpp) sorts by this key first, so
// a run depends on the records only: same seed, same records -> same bits, whatever the file order.
//
// The offset compares by length first, then lexicographically, so "9" comes before "10" (offsets
// are decimal strings). The record id (sha256 of episode id and row) breaks the remaining ties,
// which arise only when one round holds several episodes of one offset at the same step (the loop
// collects one episode per offset and round); that tie-break does depend on the episode ids. Use a
// stable sort: records with equal keys (duplicates) keep their input order.
#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <string_view>
#include <tuple>
#include <vector>

#include "failbank/records/schema.hpp"

namespace failbank::records {

/// The sort key; views into `d`, so `d` must outlive it. A record without a bank round (not yet
/// merged) sorts as round "".
inline auto content_order_key(const DerivedRecord& d) {
  return std::make_tuple(d.bank_round ? std::string_view(*d.bank_round) : std::string_view(), d.offset.size(),
                         std::string_view(d.offset), d.step_index, d.infer_call_index, std::string_view(d.record_id));
}

/// Strict weak order on content_order_key.
struct ContentOrderLess {
  bool operator()(const DerivedRecord& a, const DerivedRecord& b) const { return content_order_key(a) < content_order_key(b); }
};

/// Stable-sorts `v` into content order.
inline void sort_content_order(std::vector<DerivedRecord>& v) { std::stable_sort(v.begin(), v.end(), ContentOrderLess{}); }

}  // namespace failbank::records

#pragma once
// A small memo of byte strings the parsers have already accepted, looked up by exact bytes at the
// parse position: the storage and lookup under records::StepSpanMemo (derive's raw step views)
// and admit::detail::BlobSpanMemo (admit's derived-line scan), which differ only in what an
// entry carries besides its bytes.
#include <array>
#include <cstddef>
#include <cstring>
#include <string_view>

namespace failbank::records::detail {

/// `Members` independent rings of `Ways` entries. An entry's bytes are its member `Bytes` (a
/// std::string or a std::string_view, named by a pointer to member). find()
/// tries the most recently found or kept entry first (steps repeat one member for a run of lines),
/// then the others; slot() hands out the next entry to overwrite, in turn once all are used.
template <class Entry, auto Bytes, std::size_t Members, std::size_t Ways>
class ByteMemoRings {
 public:
  /// The entry of `member` whose bytes start at p (`end`: the end of what may be read), or null.
  Entry* find(std::size_t member, const char* p, const char* end) {
    Ring& r = rings_[member];
    const auto avail = static_cast<std::size_t>(end - p);
    for (std::size_t k = 0; k < r.used; ++k) {
      const std::size_t i = (r.last + k) % r.used;
      Entry& e = r.entries[i];
      const std::string_view b = e.*Bytes;
      if (b.size() <= avail && std::memcmp(b.data(), p, b.size()) == 0) {
        r.last = i;
        return &e;
      }
    }
    return nullptr;
  }
  /// The entry a new member value of `member` goes into (its old contents are the caller's to
  /// overwrite); it is tried first by the next find().
  Entry& slot(std::size_t member) {
    Ring& r = rings_[member];
    const std::size_t at = r.used < Ways ? r.used++ : r.next;
    r.next = (at + 1) % Ways;
    r.last = at;
    return r.entries[at];
  }
  /// Forget every entry (their storage is kept for reuse).
  void clear() {
    for (auto& r : rings_) r.used = r.next = r.last = 0;
  }

 private:
  struct Ring {
    std::array<Entry, Ways> entries{};
    std::size_t used = 0, next = 0, last = 0;
  };
  std::array<Ring, Members> rings_{};
};

}  // namespace failbank::records::detail

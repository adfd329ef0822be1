#pragma once
// The failbank::error family. Algorithmic outcomes (QP infeasible, guard rejected, episode
// refused by a fail-closed reader) are statuses in result structs; exceptions are for misuse and
// bad data, and their message names the file, record and field involved.
#include <stdexcept>
#include <string>
#include <string_view>

#include "failbank/core/compilation.hpp"

namespace failbank {

/// Where a problem was found. Any part may be empty; the message prints the non-empty ones.
struct ErrorSite {
  std::string file;    ///< path on disk, if any
  std::string record;  ///< record id / row / episode id, if any
  std::string field;   ///< field or key name, if any
};

namespace detail {
FAILBANK_DECL std::string format_site(const ErrorSite& site, std::string_view what)
#if FAILBANK_DEFINITIONS
{
  std::string msg;
  if (!site.file.empty()) msg += site.file;
  if (!site.record.empty()) msg += (msg.empty() ? "" : ": ") + std::string("record ") + site.record;
  if (!site.field.empty()) msg += (msg.empty() ? "" : ": ") + std::string("field '") + site.field + "'";
  if (!msg.empty()) msg += ": ";
  msg += what;
  return msg;
}
#else
;
#endif
}  // namespace detail

/// Base of every exception failbank throws.
class error : public std::runtime_error {
 public:
  explicit error(const std::string& what) : std::runtime_error(what) {}
  error(const ErrorSite& site, std::string_view what)
      : std::runtime_error(detail::format_site(site, what)), site_(site) {}
  const ErrorSite& site() const noexcept { return site_; }

 private:
  ErrorSite site_{};
};

/// A caller passed something invalid: NaN/Inf, a non-PD shape, a wrong dimension.
class invalid_argument : public error {
 public:
  using error::error;
};

/// Dimensions of two inputs disagree.
class dimension_error : public invalid_argument {
 public:
  using invalid_argument::invalid_argument;
};

/// A file is truncated, corrupt, fails its checksum or does not follow the schema.
class format_error : public error {
 public:
  using error::error;
};

/// The operating system refused a read or write.
class io_error : public error {
 public:
  using error::error;
};

namespace detail {
/// Cold path for argument checks: `if (!ok) detail::throw_invalid(site, "...")`.
[[noreturn]] inline void throw_invalid(const ErrorSite& site, std::string_view what) {
  throw invalid_argument(site, what);
}
}  // namespace detail

}  // namespace failbank

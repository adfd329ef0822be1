#pragma once
// SHA-256 through OpenSSL's EVP interface, lowercase hex, and the two ids the schema derives from
// it (reference-implementation.md §3.1, §3.4).
#include <openssl/evp.h>

#include <array>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <memory>
#include <string>
#include <string_view>

#include "failbank/core/error.hpp"

namespace failbank::records {

/// Incremental SHA-256 (one EVP context; feed bytes with update, read the hex digest once).
class Sha256 {
 public:
  Sha256() : ctx_(EVP_MD_CTX_new()) {
    if (!ctx_ || EVP_DigestInit_ex(ctx_.get(), EVP_sha256(), nullptr) != 1)
      throw error("Sha256: OpenSSL EVP_DigestInit_ex failed");
  }

  void update(const void* data, std::size_t size) {
    if (size != 0 && EVP_DigestUpdate(ctx_.get(), data, size) != 1) throw error("Sha256: EVP_DigestUpdate failed");
  }
  void update(std::string_view s) { update(s.data(), s.size()); }

  /// The 32 raw digest bytes; the object cannot be updated afterwards.
  std::array<unsigned char, 32> digest() {
    std::array<unsigned char, 32> out{};
    unsigned int len = 0;
    if (EVP_DigestFinal_ex(ctx_.get(), out.data(), &len) != 1 || len != 32) throw error("Sha256: EVP_DigestFinal_ex failed");
    return out;
  }

  /// The 64-char lowercase hex digest.
  std::string hex_digest() {
    static constexpr char hex[] = "0123456789abcdef";
    const auto d = digest();
    std::string out(64, '0');
    for (std::size_t i = 0; i < 32; ++i) {
      out[2 * i] = hex[d[i] >> 4];
      out[2 * i + 1] = hex[d[i] & 0xF];
    }
    return out;
  }

 private:
  struct Free {
    void operator()(EVP_MD_CTX* c) const noexcept { EVP_MD_CTX_free(c); }
  };
  std::unique_ptr<EVP_MD_CTX, Free> ctx_;
};

inline std::string sha256_hex(std::string_view bytes) {
  Sha256 h;
  h.update(bytes);
  return h.hex_digest();
}

/// record_id = sha256("{episode_id}|{row}")[:24], row the 0-based line of raw_steps.jsonl (§3.4).
inline std::string record_id(std::string_view episode_id, std::size_t row) {
  std::string key;
  key.reserve(episode_id.size() + 24);
  key.append(episode_id);
  key += '|';
  key += std::to_string(row);
  return sha256_hex(key).substr(0, 24);
}

/// episode_id = sha256("{label}|{pid}|{utc_now}")[:24] (§3.1): random per run in the release.
inline std::string episode_id(std::string_view label, long pid, std::string_view utc_now) {
  std::string key(label);
  key += '|';
  key += std::to_string(pid);
  key += '|';
  key.append(utc_now);
  return sha256_hex(key).substr(0, 24);
}

/// True iff `s` is `n` lowercase hex characters (the form every id and digest here has).
inline bool is_lower_hex(std::string_view s, std::size_t n) {
  if (s.size() != n) return false;
  for (char c : s)
    if (!((c >= '0' && c <= '9') || (c >= 'a' && c <= 'f'))) return false;
  return true;
}

}  // namespace failbank::records

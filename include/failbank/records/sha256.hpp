#pragma once
// SHA-256 through OpenSSL's EVP interface, lowercase hex, and the two ids the schema derives from
// it (reference-implementation.md §3.1, §3.4).
#include <openssl/evp.h>

#include <array>
#include <charconv>
#include <cstddef>
#include <cstring>
#include <cstdint>
#include <cstdio>
#include <memory>
#include <string>
#include <string_view>

#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"

namespace failbank::records {

namespace detail {

/// The SHA-256 implementation, fetched once: in OpenSSL 3, EVP_sha256() makes every
/// EVP_DigestInit_ex do an implicit provider fetch (a locked lookup), which dominates the cost of
/// hashing the short keys of record_id. The fetched object lives until exit on purpose.
inline const EVP_MD* sha256_md() {
  static const EVP_MD* md = [] {
    const EVP_MD* m = EVP_MD_fetch(nullptr, "SHA256", nullptr);
    return m ? m : EVP_sha256();
  }();
  return md;
}

/// One-shot SHA-256 of `size` bytes into `out` (32 bytes), reusing one EVP context per thread.
/// OpenSSL picks the SHA-NI / AVX2 code path at run time.
inline void sha256_raw(const void* data, std::size_t size, unsigned char* out) {
  struct Ctx {
    EVP_MD_CTX* c = EVP_MD_CTX_new();
    ~Ctx() { EVP_MD_CTX_free(c); }
  };
  thread_local Ctx ctx;
  unsigned int len = 0;
  if (!ctx.c || EVP_DigestInit_ex2(ctx.c, sha256_md(), nullptr) != 1 || (size != 0 && EVP_DigestUpdate(ctx.c, data, size) != 1) ||
      EVP_DigestFinal_ex(ctx.c, out, &len) != 1 || len != 32)
    throw error("sha256: OpenSSL EVP digest failed");
}

/// Lowercase hex of `n` digest bytes into `out` (2n characters).
inline void to_hex(const unsigned char* d, std::size_t n, char* out) {
  static constexpr char hex[] = "0123456789abcdef";
  for (std::size_t i = 0; i < n; ++i) {
    out[2 * i] = hex[d[i] >> 4];
    out[2 * i + 1] = hex[d[i] & 0xF];
  }
}

}  // namespace detail

/// Incremental SHA-256 (one EVP context; feed bytes with update, read the hex digest once).
class Sha256 {
 public:
  Sha256() : ctx_(EVP_MD_CTX_new()) {
    if (!ctx_ || EVP_DigestInit_ex(ctx_.get(), detail::sha256_md(), nullptr) != 1)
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
    const auto d = digest();
    std::string out(64, '0');
    detail::to_hex(d.data(), 32, out.data());
    return out;
  }

 private:
  struct Free {
    void operator()(EVP_MD_CTX* c) const noexcept { EVP_MD_CTX_free(c); }
  };
  std::unique_ptr<EVP_MD_CTX, Free> ctx_;
};

/// SHA-256 of a whole buffer, lowercase hex (one-shot: no incremental context to set up).
inline std::string sha256_hex(std::string_view bytes) {
  unsigned char d[32];
  detail::sha256_raw(bytes.data(), bytes.size(), d);
  std::string out(64, '0');
  detail::to_hex(d, 32, out.data());
  return out;
}

/// record_id = sha256("{episode_id}|{row}")[:24], row the 0-based line of raw_steps.jsonl (§3.4).
inline std::string record_id(std::string_view episode_id, std::size_t row) {
  char stack[96];
  std::string heap;
  char* key = stack;
  const std::size_t n = episode_id.size() + 1 + 20;
  if (n > sizeof(stack)) {
    heap.resize(n);
    key = heap.data();
  }
  std::memcpy(key, episode_id.data(), episode_id.size());
  key[episode_id.size()] = '|';
  const auto r = std::to_chars(key + episode_id.size() + 1, key + n, row);
  unsigned char d[32];
  detail::sha256_raw(key, static_cast<std::size_t>(r.ptr - key), d);
  std::string out(24, '0');
  detail::to_hex(d, 12, out.data());
  return out;
}

/// episode_id = sha256("{label}|{pid}|{utc_now}")[:24] (§3.1): random per run in the release.
FAILBANK_DECL std::string episode_id(std::string_view label, long pid, std::string_view utc_now)
#if FAILBANK_DEFINITIONS
{
  std::string key(label);
  key += '|';
  key += std::to_string(pid);
  key += '|';
  key.append(utc_now);
  return sha256_hex(key).substr(0, 24);
}
#else
;
#endif

/// True iff `s` is `n` lowercase hex characters (the form every id and digest here has).
inline bool is_lower_hex(std::string_view s, std::size_t n) {
  if (s.size() != n) return false;
  for (char c : s)
    if (!((c >= '0' && c <= '9') || (c >= 'a' && c <= 'f'))) return false;
  return true;
}

}  // namespace failbank::records

#pragma once
// record_id = sha256("{episode_id}|{row}")[:24] (reference-implementation.md §3.4), row = the
// 0-based line index in raw_steps.jsonl. SHA-256 via OpenSSL's one-shot EVP digest.
#include <openssl/evp.h>

#include <array>
#include <cstddef>
#include <string>
#include <string_view>

#include "failbank/core/error.hpp"

namespace failbank::admit {

namespace detail {
inline std::string sha256_hex(std::string_view bytes) {
  std::array<unsigned char, EVP_MAX_MD_SIZE> md{};
  unsigned int len = 0;
  if (EVP_Digest(bytes.data(), bytes.size(), md.data(), &len, EVP_sha256(), nullptr) != 1)
    throw error("admit: OpenSSL SHA-256 failed");
  static constexpr char hex[] = "0123456789abcdef";
  std::string out(2 * static_cast<std::size_t>(len), '0');
  for (unsigned int i = 0; i < len; ++i) {
    out[2 * i] = hex[md[i] >> 4];
    out[2 * i + 1] = hex[md[i] & 0x0F];
  }
  return out;
}
}  // namespace detail

inline std::string record_id(std::string_view episode_id, std::size_t row) {
  std::string key(episode_id);
  key += '|';
  key += std::to_string(row);
  return detail::sha256_hex(key).substr(0, 24);
}

}  // namespace failbank::admit

// SHA-256 through OpenSSL's EVP interface (libssl-dev): uploads are hashed while they are spooled,
// and the Idempotency-Key's request hash is the digest of the input's digest and the options.
#pragma once

#include <memory>
#include <string>
#include <string_view>

namespace quadcloud::server {

class Sha256Stream {
 public:
  Sha256Stream();
  ~Sha256Stream();
  Sha256Stream(const Sha256Stream&) = delete;
  Sha256Stream& operator=(const Sha256Stream&) = delete;

  void update(const void* data, size_t size);
  void update(std::string_view text) { update(text.data(), text.size()); }
  // Lowercase hex digest; the stream must not be updated afterwards.
  std::string hex_digest();

 private:
  struct Ctx;
  std::unique_ptr<Ctx> ctx_;
};

// Digest of `text` in one call.
std::string sha256_hex(std::string_view text);

}  // namespace quadcloud::server

// SHA-256 (FIPS 180-4), for the description's integrity check: no dependency beyond the C++
// standard library, so the controller carries no crypto library to qualify.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>

namespace exo {

class Sha256 {
 public:
  Sha256();
  void update(const void* data, std::size_t size);
  std::string hex_digest();  // lower-case hex; the object is spent afterwards

 private:
  void block(const std::uint8_t* p);
  std::uint32_t h_[8];
  std::uint8_t buf_[64];
  std::size_t used_ = 0;
  std::uint64_t bytes_ = 0;
};

std::string sha256_hex(const std::string& bytes);

}  // namespace exo

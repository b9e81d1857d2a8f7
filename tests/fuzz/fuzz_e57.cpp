// libFuzzer target: the E57 reader on arbitrary bytes. Each whole 1024-byte page gets its CRC-32C
// written before reading, so that mutations reach the XML and the binary sections instead of
// stopping at the checksum (the checksum failures are tested in tests/io).
#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

#include "io/e57.h"
#include "quadcloud/engine/io.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  std::vector<uint8_t> bytes(data, data + size);
  for (std::size_t page = 0; page + 1024 <= bytes.size(); page += 1024) {
    const uint32_t crc = quadcloud::io::crc32c(std::span<const uint8_t>(bytes.data() + page, 1020));
    for (int k = 0; k < 4; ++k) bytes[page + 1020 + k] = static_cast<uint8_t>(crc >> (24 - 8 * k));
  }
  quadcloud::ReadLimits limits;
  limits.max_points = 1 << 20;
  (void)quadcloud::read_point_cloud(bytes, quadcloud::FileFormat::kE57, limits);
  return 0;
}

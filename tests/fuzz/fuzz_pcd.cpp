// libFuzzer target: the PCD reader on arbitrary bytes.
#include <cstddef>
#include <cstdint>
#include <span>

#include "quadcloud/engine/io.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  quadcloud::ReadLimits limits;
  limits.max_points = 1 << 20;
  limits.max_decoder_bytes = 64 << 20;
  (void)quadcloud::read_point_cloud(std::span<const uint8_t>(data, size), quadcloud::FileFormat::kPcd, limits);
  return 0;
}

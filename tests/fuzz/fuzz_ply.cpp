// libFuzzer target: the PLY reader on arbitrary bytes, as a point cloud and as a mesh.
#include <cstddef>
#include <cstdint>
#include <span>

#include "quadcloud/engine/io.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::span<const uint8_t> bytes(data, size);
  quadcloud::ReadLimits limits;
  limits.max_points = 1 << 20;
  limits.max_faces = 1 << 21;
  (void)quadcloud::read_point_cloud(bytes, quadcloud::FileFormat::kPly, limits);
  (void)quadcloud::read_mesh(bytes, quadcloud::FileFormat::kPly, limits);
  return 0;
}

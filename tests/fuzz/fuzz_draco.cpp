// libFuzzer target: the Draco decoder (our preflight, libdraco, quad restoration) on arbitrary
// bytes, as a point cloud and as a mesh. libdraco is Debian's prebuilt library, so coverage guides
// the fuzzer through our code only; the seed corpus of real streams carries it into libdraco.
#include <cstddef>
#include <cstdint>
#include <span>

#include "quadcloud/engine/io.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::span<const uint8_t> bytes(data, size);
  quadcloud::ReadLimits limits;
  limits.max_points = 1 << 20;
  limits.max_faces = 1 << 21;
  (void)quadcloud::read_point_cloud(bytes, quadcloud::FileFormat::kDraco, limits);
  (void)quadcloud::read_mesh(bytes, quadcloud::FileFormat::kDraco, limits);
  return 0;
}

// The engine is deterministic: the same input and options give the same bytes whatever the number
// of threads (the service gives a job cores / running jobs threads, so this is what makes a job's
// result independent of the load it ran under).
#include <gtest/gtest.h>

#include "quadcloud/engine/io.h"
#include "quadcloud/engine/quadrangulate.h"
#include "support/shapes.h"

namespace quadcloud {
namespace {

std::vector<uint8_t> mesh_bytes(const PointCloud& cloud, int threads) {
  QuadrangulateOptions options;
  options.target_faces = 400;
  options.threads = threads;
  StatusOr<QuadrangulateResult> r = quadrangulate(cloud, options, nullptr);
  EXPECT_TRUE(r.is_ok()) << r.status().to_string();
  if (!r.is_ok()) return {};
  StatusOr<std::vector<uint8_t>> quads = encode_mesh(r->quads, FileFormat::kPly);
  StatusOr<std::vector<uint8_t>> tris = encode_mesh(r->triangles, FileFormat::kPly);
  EXPECT_TRUE(quads.is_ok() && tris.is_ok());
  std::vector<uint8_t> out = *quads;
  out.insert(out.end(), tris->begin(), tris->end());
  return out;
}

TEST(Determinism, SameBytesAtOneAndTwoThreads) {
  for (const PointCloud& cloud : {testing::sample_sphere(4000, 1.0, 3), testing::sample_torus(4000, 1.0, 0.35, 4)}) {
    const std::vector<uint8_t> one = mesh_bytes(cloud, 1);
    const std::vector<uint8_t> two = mesh_bytes(cloud, 2);
    ASSERT_FALSE(one.empty());
    EXPECT_TRUE(one == two) << "meshes differ between 1 and 2 threads (" << one.size() << " vs " << two.size() << " bytes)";
    EXPECT_TRUE(one == mesh_bytes(cloud, 1)) << "not even the same at 1 thread";
  }
}

}  // namespace
}  // namespace quadcloud

#include "stages/mesh_field.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <map>

#include "engine/param_test_meshes.h"
#include "support/shapes.h"

namespace quadcloud::param {
namespace {

TEST(MeshField, IcosphereSmoothestFieldObeysPoincareHopf) {
  const Mesh tri = testing::make_icosphere(3, 1.0);
  auto topo = build_tri_topology(tri);
  ASSERT_TRUE(topo.is_ok()) << topo.status().to_string();
  EXPECT_EQ(topo->euler(), 2);
  auto field = solve_mesh_field(tri, *topo, {}, {}, MeshFieldOptions{}, nullptr);
  ASSERT_TRUE(field.is_ok()) << field.status().to_string();
  std::map<int, int> hist;
  int sum = 0;
  for (int i : field->index4) {
    hist[i]++;
    sum += i;
  }
  for (auto [k, n] : hist) std::printf("index4 %d: %d\n", k, n);
  EXPECT_EQ(sum, 8);
}

}  // namespace
}  // namespace quadcloud::param

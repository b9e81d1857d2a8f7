#include "stages/extract_quads.h"

#include <gtest/gtest.h>

#include <cmath>

#include "engine/param_test_meshes.h"
#include "quadcloud/engine/metrics.h"
#include "stages/mesh_field.h"

namespace quadcloud::param {
namespace {

// An exact parameterization u = x / h, v = y / h of a planar mesh (no cut).
ExactParam planar_param(const Mesh& tri, const TriTopology& topo, double h) {
  ExactParam p;
  p.corner_uv.resize(3 * topo.num_faces);
  p.transition.assign(3 * topo.num_faces, Transition{});
  for (int c = 0; c < 3 * topo.num_faces; ++c) {
    const Vec3& x = tri.vertices[topo.faces[c / 3][c % 3]];
    p.corner_uv[c] = {std::llround(x.x() / h * ExactParam::kUvScale), std::llround(x.y() / h * ExactParam::kUvScale)};
  }
  p.face_valid.assign(topo.num_faces, 1);
  return p;
}

TEST(ExtractQuads, GridPointsOnVerticesEdgesAndFaces) {
  // 2 x 2 squares of size 1 split by diagonals, grid step 0.5: the 25 grid points lie on mesh
  // vertices (9), edge midpoints (12 + 4 diagonals), no face interiors; then step 0.25 adds interiors.
  const Mesh tri = testing::make_plane_grid(2, 2, 2.0, 2.0);
  auto topo = build_tri_topology(tri);
  ASSERT_TRUE(topo.is_ok());
  for (double h : {0.5, 0.25, 1.0 / 3.0}) {
    ExtractStats stats;
    auto quads = extract_quads(tri, *topo, planar_param(tri, *topo, h), &stats, nullptr);
    ASSERT_TRUE(quads.is_ok()) << quads.status().to_string();
    const int n = static_cast<int>(std::lround(2.0 / h));
    EXPECT_EQ(stats.grid_vertices, (n + 1) * (n + 1)) << "h " << h;
    EXPECT_EQ(stats.traces_failed, 0);
    EXPECT_EQ(stats.faces_dropped, 0);
    const MeshMetrics m = compute_metrics(*quads);
    EXPECT_EQ(m.topology.faces, n * n);
    EXPECT_EQ(m.quad_fraction, 1.0);
    EXPECT_EQ(m.topology.boundary_loops, 1);
    EXPECT_EQ(m.topology.euler, 1);
    EXPECT_TRUE(m.topology.consistently_oriented);
    EXPECT_NEAR(m.edge_length_mean, h, 1e-9);
    // Oriented like the input: normals +z.
    const auto f0 = quads->face(0);
    const Vec3 nrm = (quads->vertices[f0[1]] - quads->vertices[f0[0]])
                         .cross(quads->vertices[f0[2]] - quads->vertices[f0[1]]);
    EXPECT_GT(nrm.z(), 0);
  }
}

TEST(ExtractQuads, SkewedParameterizationStillGivesAllQuads) {
  // A sheared, rotated chart: iso-lines cross the triangles at generic angles.
  const Mesh tri = testing::make_plane_grid(10, 10, 1.0, 1.0);
  auto topo = build_tri_topology(tri);
  ASSERT_TRUE(topo.is_ok());
  ExactParam p = planar_param(tri, *topo, 1.0);
  for (int c = 0; c < 3 * topo->num_faces; ++c) {
    const Vec3& x = tri.vertices[topo->faces[c / 3][c % 3]];
    const double u = 7.3 * x.x() + 1.1 * x.y() + 0.123, v = -0.9 * x.x() + 6.2 * x.y() + 0.377;
    p.corner_uv[c] = {std::llround(u * ExactParam::kUvScale), std::llround(v * ExactParam::kUvScale)};
  }
  ExtractStats stats;
  auto quads = extract_quads(tri, *topo, p, &stats, nullptr);
  ASSERT_TRUE(quads.is_ok());
  EXPECT_GT(stats.traces_failed, 0);  // iso-lines that leave through the (unaligned) boundary
  const MeshMetrics m = compute_metrics(*quads);
  EXPECT_GT(m.topology.faces, 30);
  // Interior cells are quads; along the unaligned boundary a few cut-off cells merge into polygons.
  EXPECT_GE(m.quad_fraction, 0.9);
  EXPECT_TRUE(m.topology.manifold());
  EXPECT_EQ(m.topology.components, 1);
}

TEST(ExtractQuads, SplitIntoQuadsAndTriangulate) {
  Mesh pent;
  for (int i = 0; i < 5; ++i) {
    const double a = 2 * testing::kParamPi * i / 5;
    pent.vertices.emplace_back(std::cos(a), std::sin(a), 0.0);
  }
  pent.add_face({0, 1, 2, 3, 4});
  const Mesh q = split_into_quads(pent);
  EXPECT_EQ(q.face_count(), 5u);
  EXPECT_EQ(q.vertex_count(), 11u);  // 5 corners, 5 edge midpoints, 1 centroid
  for (std::size_t f = 0; f < q.face_count(); ++f) EXPECT_EQ(q.face_size(f), 4);
  const MeshMetrics m = compute_metrics(q);
  EXPECT_TRUE(m.topology.consistently_oriented);
  EXPECT_EQ(m.topology.euler, 1);
  const Mesh t = triangulate_polygons(q);
  EXPECT_EQ(t.face_count(), 10u);
  EXPECT_EQ(compute_metrics(t).topology.euler, 1);
}

}  // namespace
}  // namespace quadcloud::param

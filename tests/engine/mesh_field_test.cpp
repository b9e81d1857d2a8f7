#include "stages/mesh_field.h"

#include <gtest/gtest.h>

#include <cmath>
#include <numbers>

#include "engine/param_test_meshes.h"
#include "support/shapes.h"

namespace quadcloud::param {
namespace {

int sum_index4(const CrossField& field) {
  int sum = 0;
  for (int i : field.index4) sum += i;
  return sum;
}

TEST(MeshField, TopologyOfGeneratedMeshes) {
  auto torus = build_tri_topology(testing::make_torus_mesh(24, 12, 1.0, 0.4));
  ASSERT_TRUE(torus.is_ok()) << torus.status().to_string();
  EXPECT_EQ(torus->euler(), 0);
  EXPECT_EQ(torus->boundary_loops, 0);
  EXPECT_EQ(torus->num_edges, 3 * 24 * 12);
  auto cylinder = build_tri_topology(testing::make_open_cylinder(20, 5, 1.0, 1.0));
  ASSERT_TRUE(cylinder.is_ok()) << cylinder.status().to_string();
  EXPECT_EQ(cylinder->euler(), 0);
  EXPECT_EQ(cylinder->boundary_loops, 2);
  auto g2 = build_tri_topology(testing::make_genus2_mesh(24, 12, 1.0, 0.4, 0.3));
  ASSERT_TRUE(g2.is_ok()) << g2.status().to_string();
  EXPECT_EQ(g2->euler(), -2);
  EXPECT_EQ(g2->boundary_loops, 0);
  // Boundary fans start at the outgoing boundary halfedge.
  for (int v = 0; v < cylinder->num_vertices; ++v) {
    if (cylinder->boundary_vertex[v]) {
      EXPECT_LT(cylinder->twin[cylinder->vertex_halfedge[v]], 0);
    }
  }
}

TEST(MeshField, RejectsNonManifoldAndFlippedMeshes) {
  Mesh m = testing::make_plane_grid(2, 2, 1, 1);
  Mesh flipped = m;
  std::swap(flipped.face_indices[0], flipped.face_indices[1]);  // one face turned over
  auto a = build_tri_topology(flipped);
  ASSERT_FALSE(a.is_ok());
  EXPECT_EQ(a.status().code(), StatusCode::kDegenerateInput);
  Mesh fin = m;  // a third face on the edge 0-4
  fin.vertices.emplace_back(0.5, 0.5, 1.0);
  fin.add_face({4, 0, static_cast<int32_t>(fin.vertices.size() - 1)});
  auto b = build_tri_topology(fin);
  ASSERT_FALSE(b.is_ok());
  EXPECT_EQ(b.status().code(), StatusCode::kDegenerateInput) << b.status().to_string();
  Mesh quad;
  quad.vertices = {Vec3(0, 0, 0), Vec3(1, 0, 0), Vec3(1, 1, 0), Vec3(0, 1, 0)};
  quad.add_face({0, 1, 2, 3});
  EXPECT_FALSE(build_tri_topology(quad).is_ok());
}

TEST(MeshField, GuidedTorusFieldIsRegularAndFollowsTheGuide) {
  const Mesh tri = testing::make_torus_mesh(60, 24, 1.0, 0.4);
  auto topo = build_tri_topology(tri);
  ASSERT_TRUE(topo.is_ok());
  std::vector<Vec3> dirs;
  for (const Vec3& p : tri.vertices) dirs.push_back(Vec3(-p.y(), p.x(), 0).normalized());
  const std::vector<double> weights(tri.vertex_count(), 1.0);
  auto field = solve_mesh_field(tri, *topo, dirs, weights, MeshFieldOptions{}, nullptr);
  ASSERT_TRUE(field.is_ok()) << field.status().to_string();
  for (int i : field->index4) EXPECT_EQ(i, 0);
  double worst = 0;
  for (int f = 0; f < topo->num_faces; ++f) {
    Vec3 c = Vec3::Zero();
    for (int k = 0; k < 3; ++k) c += tri.vertices[topo->faces[f][k]] / 3;
    const Vec3 ring = Vec3(-c.y(), c.x(), 0).normalized();
    const Vec3 d = field_direction(*field, f);
    // Deviation from the nearest cross arm: |cos| or |sin| near 1.
    const double a = std::max(std::abs(d.dot(ring)), std::abs(d.dot(field->normal[f].cross(ring))));
    worst = std::max(worst, std::acos(std::min(1.0, a)));
  }
  EXPECT_LT(worst * 180 / std::numbers::pi, 5.0);
}

TEST(MeshField, SmoothestFieldsObeyPoincareHopf) {
  const Mesh sphere = testing::make_icosphere(3, 1.0);
  auto ts = build_tri_topology(sphere);
  ASSERT_TRUE(ts.is_ok());
  auto fs = solve_mesh_field(sphere, *ts, {}, {}, MeshFieldOptions{}, nullptr);
  ASSERT_TRUE(fs.is_ok()) << fs.status().to_string();
  EXPECT_EQ(sum_index4(*fs), 8);
  int corners = 0;
  for (int i : fs->index4) corners += i == 1;
  EXPECT_EQ(corners, 8);  // the smoothest sphere field: eight +1/4 singularities
  const Mesh g2 = testing::make_genus2_mesh(36, 16, 1.0, 0.4, 0.3);
  auto tg = build_tri_topology(g2);
  ASSERT_TRUE(tg.is_ok());
  auto fg = solve_mesh_field(g2, *tg, {}, {}, MeshFieldOptions{}, nullptr);
  ASSERT_TRUE(fg.is_ok()) << fg.status().to_string();
  EXPECT_EQ(sum_index4(*fg), -8);
}

TEST(MeshField, MatchingsAreOppositeAcrossEachEdge) {
  const Mesh tri = testing::make_icosphere(2, 1.0);
  auto topo = build_tri_topology(tri);
  ASSERT_TRUE(topo.is_ok());
  auto field = solve_mesh_field(tri, *topo, {}, {}, MeshFieldOptions{}, nullptr);
  ASSERT_TRUE(field.is_ok());
  for (int h = 0; h < 3 * topo->num_faces; ++h) {
    const int t = topo->twin[h];
    ASSERT_GE(t, 0);
    EXPECT_EQ((field->matching[h] + field->matching[t]) % 4, 0) << "halfedge " << h;
  }
}

TEST(MeshField, BoundaryFacesAlignWithTheBoundary) {
  const Mesh tri = testing::make_plane_grid(12, 8, 3, 2);
  auto topo = build_tri_topology(tri);
  ASSERT_TRUE(topo.is_ok());
  auto field = solve_mesh_field(tri, *topo, {}, {}, MeshFieldOptions{}, nullptr);
  ASSERT_TRUE(field.is_ok());
  for (int f = 0; f < topo->num_faces; ++f) {
    const Vec3 d = field_direction(*field, f);
    EXPECT_NEAR(std::max(std::abs(d.x()), std::abs(d.y())), 1.0, 1e-6);  // axis-aligned crosses
  }
}

TEST(MeshField, IterativeSolveMatchesTheFactorization) {
  // A genus-2 mesh with a rough guide (ring directions turned by a pseudo-random angle per vertex,
  // some vertices unguided): conjugate gradients and the factorization give the same field.
  const Mesh tri = testing::make_genus2_mesh(48, 20, 1.0, 0.4, 0.3);
  auto topo = build_tri_topology(tri);
  ASSERT_TRUE(topo.is_ok());
  std::vector<Vec3> dirs;
  std::vector<double> weights;
  uint64_t state = 12345;
  for (const Vec3& p : tri.vertices) {
    state = state * 6364136223846793005ull + 1442695040888963407ull;
    const double turn = 0.8 * (static_cast<double>(state >> 11) / 9007199254740992.0 - 0.5);
    const Vec3 ring = Vec3(-p.y(), p.x(), 0).normalized();
    dirs.push_back(std::cos(turn) * ring + std::sin(turn) * Vec3(0, 0, 1));
    weights.push_back((state >> 60) == 0 ? 0.0 : 1.0);  // one in 16 unguided
  }
  MeshFieldOptions direct_options;
  direct_options.iterative_min_guided_share = 2;  // never iterative
  auto iterative = solve_mesh_field(tri, *topo, dirs, weights, MeshFieldOptions{}, nullptr);
  auto direct = solve_mesh_field(tri, *topo, dirs, weights, direct_options, nullptr);
  ASSERT_TRUE(iterative.is_ok()) << iterative.status().to_string();
  ASSERT_TRUE(direct.is_ok()) << direct.status().to_string();
  double worst = 0;
  for (int f = 0; f < topo->num_faces; ++f) {
    const double d = std::remainder(iterative->angle[f] - direct->angle[f], std::numbers::pi / 2);
    worst = std::max(worst, std::abs(d));
  }
  EXPECT_LT(worst, 1e-4);
  EXPECT_EQ(iterative->index4, direct->index4);
  EXPECT_EQ(iterative->matching, direct->matching);
  int singular = 0;
  for (int i : iterative->index4) singular += i != 0;
  EXPECT_GT(singular, 0);  // the rough guide makes a field with singularities: not a trivial case
}

}  // namespace
}  // namespace quadcloud::param

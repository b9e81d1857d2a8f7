#include "stages/cut.h"

#include <gtest/gtest.h>

#include "engine/param_test_meshes.h"
#include "stages/mesh_field.h"
#include "support/shapes.h"

namespace quadcloud::param {
namespace {

struct CutCase {
  TriTopology topo;
  CrossField field;
  CutMesh cut;
};

CutCase cut_mesh(const Mesh& tri) {
  CutCase c;
  auto topo = build_tri_topology(tri);
  EXPECT_TRUE(topo.is_ok()) << topo.status().to_string();
  c.topo = *topo;
  auto field = solve_mesh_field(tri, c.topo, {}, {}, MeshFieldOptions{}, nullptr);
  EXPECT_TRUE(field.is_ok()) << field.status().to_string();
  c.field = *field;
  auto cut = cut_to_disk(tri, c.topo, c.field, nullptr);
  EXPECT_TRUE(cut.is_ok()) << cut.status().to_string();
  if (cut.is_ok()) c.cut = *cut;
  return c;
}

// Cut degree of each vertex (interior cut edges only).
std::vector<int> cut_degree(const CutCase& c) {
  std::vector<int> degree(c.topo.num_vertices, 0);
  for (int e = 0; e < c.topo.num_edges; ++e) {
    if (!c.cut.edge_cut[e]) continue;
    const int h = c.topo.edge_halfedge[e];
    ++degree[c.topo.from(h)];
    ++degree[c.topo.to(h)];
  }
  return degree;
}

void expect_disk_and_combed(const CutCase& c) {
  EXPECT_EQ(c.cut.cut_chi, 1);
  EXPECT_EQ(c.cut.num_wedges - (c.topo.num_edges + c.cut.cut_edges) + c.topo.num_faces, 1);
  for (int e = 0; e < c.topo.num_edges; ++e) {
    if (!c.cut.edge_cut[e]) {
      EXPECT_EQ(c.field.matching[c.topo.edge_halfedge[e]], 0) << "edge " << e;
    }
  }
  const std::vector<int> degree = cut_degree(c);
  for (int v = 0; v < c.topo.num_vertices; ++v) {
    if (c.field.index4[v] != 0) {
      EXPECT_GE(degree[v], 1) << "singular vertex " << v << " off the cut";
    }
    // No dangling branch ends at a regular interior vertex.
    if (degree[v] == 1 && !c.topo.boundary_vertex[v]) {
      EXPECT_NE(c.field.index4[v], 0);
    }
  }
  EXPECT_EQ(static_cast<int>(c.cut.seams.size()), c.cut.cut_edges);
}

TEST(Cut, TorusOpensIntoADiskAlongTwoLoops) {
  const CutCase c = cut_mesh(testing::make_torus_mesh(30, 12, 1.0, 0.4));
  expect_disk_and_combed(c);
  EXPECT_GT(c.cut.cut_edges, 0);
}

TEST(Cut, SphereCutJoinsTheSingularities) {
  const CutCase c = cut_mesh(testing::make_icosphere(3, 1.0));
  expect_disk_and_combed(c);
  // The cut is a tree: V_cut - E_cut = 1 on the cut graph.
  const std::vector<int> degree = cut_degree(c);
  int vertices = 0;
  for (int d : degree) vertices += d > 0;
  EXPECT_EQ(vertices - c.cut.cut_edges, 1);
}

TEST(Cut, Genus2AndOpenCylinder) {
  const CutCase g = cut_mesh(testing::make_genus2_mesh(36, 16, 1.0, 0.4, 0.3));
  expect_disk_and_combed(g);
  const CutCase cyl = cut_mesh(testing::make_open_cylinder(24, 6, 1.0, 1.0));
  expect_disk_and_combed(cyl);
  EXPECT_GE(cyl.cut.cut_edges, 6);  // at least one path from rim to rim
}

TEST(Cut, SeamWedgesBelongToTheEdgeEndpoints) {
  const CutCase c = cut_mesh(testing::make_icosphere(2, 1.0));
  for (const CutMesh::Seam& s : c.cut.seams) {
    const int a = c.topo.from(s.halfedge), b = c.topo.to(s.halfedge);
    EXPECT_EQ(c.cut.wedge_vertex[s.wedge_f[0]], a);
    EXPECT_EQ(c.cut.wedge_vertex[s.wedge_g[0]], a);
    EXPECT_EQ(c.cut.wedge_vertex[s.wedge_f[1]], b);
    EXPECT_EQ(c.cut.wedge_vertex[s.wedge_g[1]], b);
    // Two sides of the seam are two wedges, except at a singular leaf, whose one wedge meets
    // itself (its seam constraint then pins the singularity: (I - R^k) x = t).
    if (c.field.index4[a] == 0) {
      EXPECT_NE(s.wedge_f[0], s.wedge_g[0]);
    }
  }
}

}  // namespace
}  // namespace quadcloud::param

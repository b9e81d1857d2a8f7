#include "stages/clean_mesh.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "quadcloud/engine/metrics.h"
#include "support/shapes.h"

namespace quadcloud {
namespace {

// An nu x nv quad grid on a torus (closed, chi 0), optionally without some faces.
Mesh torus_quads(int nu, int nv, const std::vector<int>& skip = {}) {
  Mesh tri = testing::make_torus_mesh(nu, nv, 1.0, 0.4);
  Mesh m;
  m.vertices = tri.vertices;
  auto id = [&](int i, int j) { return static_cast<int32_t>(((i + nu) % nu) * nv + (j + nv) % nv); };
  for (int i = 0; i < nu; ++i) {
    for (int j = 0; j < nv; ++j) {
      if (std::find(skip.begin(), skip.end(), i * nv + j) != skip.end()) continue;
      m.add_face({id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1)});
    }
  }
  return m;
}

TEST(CleanMesh, FillsASmallHoleWithAQuadAndKeepsLargeOnes) {
  Mesh m = torus_quads(24, 12, {5});
  ASSERT_EQ(compute_topology(m).boundary_loops, 1);
  CleanMeshReport r = clean_polygon_mesh(m);
  EXPECT_EQ(r.holes_filled, 1);
  TopologyReport t = compute_topology(m);
  EXPECT_TRUE(t.closed());
  EXPECT_TRUE(t.consistently_oriented);
  EXPECT_EQ(t.euler, 0);
  EXPECT_DOUBLE_EQ(compute_metrics(m).quad_fraction, 1.0);

  // A hole of 5 x 5 missing quads has 20 edges: above the default limit (16), it stays.
  std::vector<int> block;
  for (int i = 0; i < 5; ++i)
    for (int j = 0; j < 5; ++j) block.push_back(i * 12 + j);
  Mesh big = torus_quads(24, 12, block);
  clean_polygon_mesh(big);
  EXPECT_EQ(compute_topology(big).boundary_loops, 1);
}

TEST(CleanMesh, FillsALargeHoleWhenTheCallerSaysItIsOne) {
  // 5 x 5 missing quads (a 20-edge loop) and 7 x 7 (28 edges) elsewhere; the caller names the first.
  std::vector<int> blocks;
  for (int i = 0; i < 5; ++i)
    for (int j = 0; j < 5; ++j) blocks.push_back(i * 12 + j);
  for (int i = 10; i < 17; ++i)
    for (int j = 0; j < 7; ++j) blocks.push_back(i * 12 + j);
  Mesh m = torus_quads(24, 12, blocks);
  ASSERT_EQ(compute_topology(m).boundary_loops, 2);
  CleanMeshOptions options;
  std::vector<std::size_t> asked;
  options.fill_large_hole = [&](const std::vector<int32_t>& loop) {
    asked.push_back(loop.size());
    return loop.size() == 20;
  };
  CleanMeshReport r = clean_polygon_mesh(m, options);
  EXPECT_EQ(r.large_holes_filled, 1);
  EXPECT_EQ(r.holes_filled, 0);
  EXPECT_EQ(asked.size(), 2u);
  TopologyReport t = compute_topology(m);
  EXPECT_EQ(t.boundary_loops, 1);  // the 28-edge loop stays
  EXPECT_TRUE(t.manifold());
  EXPECT_TRUE(t.consistently_oriented);
  EXPECT_EQ(t.euler, -1);  // torus (0) with one disk removed
  EXPECT_DOUBLE_EQ(compute_metrics(m).quad_fraction, 1.0);  // an even loop gets quads only
  // Both filled: closed again, chi 0.
  options.fill_large_hole = [](const std::vector<int32_t>&) { return true; };
  clean_polygon_mesh(m, options);
  t = compute_topology(m);
  EXPECT_TRUE(t.closed());
  EXPECT_EQ(t.euler, 0);
  EXPECT_TRUE(t.consistently_oriented);
}

TEST(CleanMesh, ALargeHoleGetsAGridNotAFan) {
  // 5 x 5 missing quads of a torus grid: a 20-edge loop with four right-angled corners. A fan
  // around one centre vertex gives it valence 10; the grid fill gives the 25 quads back, every
  // vertex of valence 4.
  std::vector<int> block;
  for (int i = 0; i < 5; ++i)
    for (int j = 0; j < 5; ++j) block.push_back(i * 12 + j);
  Mesh m = torus_quads(24, 12, block);
  CleanMeshOptions options;
  options.fill_large_hole = [](const std::vector<int32_t>&) { return true; };
  const CleanMeshReport r = clean_polygon_mesh(m, options);
  EXPECT_EQ(r.large_holes_filled, 1);
  EXPECT_EQ(r.hole_faces_added, 25);
  const TopologyReport t = compute_topology(m);
  EXPECT_TRUE(t.closed());
  EXPECT_TRUE(t.consistently_oriented);
  EXPECT_EQ(t.euler, 0);
  const MeshMetrics metrics = compute_metrics(m);
  EXPECT_DOUBLE_EQ(metrics.quad_fraction, 1.0);
  EXPECT_EQ(metrics.irregular_vertices, 0);
}

// Fills every boundary loop of `m` (the caller says each is a hole).
CleanMeshReport fill_every_hole(Mesh& m) {
  CleanMeshOptions options;
  options.fill_large_hole = [](const std::vector<int32_t>&) { return true; };
  return clean_polygon_mesh(m, options);
}

void expect_closed_torus_of_quads(const Mesh& m) {
  const TopologyReport t = compute_topology(m);
  EXPECT_TRUE(t.closed());
  EXPECT_TRUE(t.consistently_oriented);
  EXPECT_EQ(t.euler, 0);
  EXPECT_DOUBLE_EQ(compute_metrics(m).quad_fraction, 1.0);
}

TEST(CleanMesh, ARaggedHoleGetsQuadsNotAFan) {
  // A plus-shaped hole, arms one quad wide and three long around a missing centre quad: a 28-edge
  // loop with four notches, no four clear sides for a grid. A fan around one centre vertex gives it
  // valence 14; quads clipped off the notches give back the missing quads' layout.
  std::vector<int> cross;
  const int ci = 8, cj = 6;
  cross.push_back(ci * 12 + cj);
  for (int d = 1; d <= 3; ++d) {
    cross.push_back((ci + d) * 12 + cj);
    cross.push_back((ci - d) * 12 + cj);
    cross.push_back(ci * 12 + cj + d);
    cross.push_back(ci * 12 + cj - d);
  }
  Mesh m = torus_quads(24, 12, cross);
  ASSERT_EQ(compute_topology(m).boundary_loops, 1);
  const CleanMeshReport r = fill_every_hole(m);
  EXPECT_EQ(r.large_holes_filled, 1);
  EXPECT_EQ(r.hole_chord_splits, 0);  // the notches' quads close it
  expect_closed_torus_of_quads(m);
  const MeshMetrics metrics = compute_metrics(m);
  EXPECT_EQ(r.hole_faces_added, 13);
  EXPECT_LE(metrics.irregular_vertices, 4);
}

TEST(CleanMesh, ListsTheFilledHolesVertices) {
  // One missing quad, a small hole: not listed. The plus-shaped hole, a large one: its 28 loop
  // vertices and every vertex the fill added, each face that has one of them wholly in the list.
  Mesh one = torus_quads(24, 12, {5});
  const CleanMeshReport r1 = fill_every_hole(one);
  EXPECT_EQ(r1.holes_filled, 1);
  EXPECT_TRUE(r1.filled_vertices.empty());

  std::vector<int> cross;
  const int ci = 8, cj = 6;
  cross.push_back(ci * 12 + cj);
  for (int d = 1; d <= 3; ++d) {
    for (int k : {(ci + d) * 12 + cj, (ci - d) * 12 + cj, ci * 12 + cj + d, ci * 12 + cj - d}) cross.push_back(k);
  }
  Mesh m = torus_quads(24, 12, cross);
  const std::size_t original = m.vertices.size();
  const CleanMeshReport r = fill_every_hole(m);
  ASSERT_EQ(r.large_holes_filled, 1);
  const std::vector<int32_t>& f = r.filled_vertices;
  EXPECT_TRUE(std::is_sorted(f.begin(), f.end()));
  const auto added = static_cast<std::size_t>(std::count_if(f.begin(), f.end(), [&](int32_t v) {
    return static_cast<std::size_t>(v) >= original;
  }));
  EXPECT_EQ(added, m.vertices.size() - original);
  EXPECT_EQ(f.size() - added, 28u);
  int fill_faces = 0;
  for (std::size_t k = 0; k < m.face_count(); ++k) {
    const auto face = m.face(k);
    const bool all = std::all_of(face.begin(), face.end(), [&](int32_t v) { return std::binary_search(f.begin(), f.end(), v); });
    fill_faces += all ? 1 : 0;
    if (std::any_of(face.begin(), face.end(), [&](int32_t v) { return static_cast<std::size_t>(v) >= original; })) {
      EXPECT_TRUE(all) << "face " << k;
    }
  }
  EXPECT_GE(fill_faces, static_cast<int>(r.hole_faces_added));
}

TEST(CleanMesh, ABlobHoleIsSplitAlongChordsIntoQuads) {
  // A ragged blob of 53 missing quads (an ellipse with a wavy rim): no four clear sides for a grid,
  // and quads clipped off its notches leave a loop still too ragged for one, so it is split along
  // short chords and each part filled; all quads, no fan (whose centre would have a valence of half
  // the loop).
  std::vector<int> blob;
  for (int i = 3; i <= 12; ++i) {
    for (int j = 2; j <= 9; ++j) {
      const double di = (i - 7.5) / 4.6, dj = (j - 5.5) / 3.6;
      if (di * di + dj * dj + 0.25 * std::sin(3.0 * i + 5.0 * j) < 1) blob.push_back(i * 12 + j);
    }
  }
  ASSERT_EQ(blob.size(), 53u);
  Mesh m = torus_quads(24, 12, blob);
  ASSERT_EQ(compute_topology(m).boundary_loops, 1);
  const CleanMeshReport r = fill_every_hole(m);
  EXPECT_EQ(r.large_holes_filled, 1);
  EXPECT_GE(r.hole_chord_splits, 1);
  expect_closed_torus_of_quads(m);
  std::vector<int> valence(m.vertex_count(), 0);
  for (int32_t v : m.face_indices) ++valence[v];
  EXPECT_LE(*std::max_element(valence.begin(), valence.end()), 6);
}

TEST(CleanMesh, OddHoleGetsATriangleUnlessQuadsOnly) {
  // Quad 5 missing, half of it given back as a triangle: a hole of 3 edges.
  Mesh full = torus_quads(24, 12);
  auto q = full.face(5);
  const int32_t a = q[0], b = q[1], c = q[2];
  Mesh odd = torus_quads(24, 12, {5});
  odd.add_face({a, b, c});
  CleanMeshOptions quads_only;
  quads_only.quads_only = true;
  Mesh kept = odd;
  EXPECT_EQ(clean_polygon_mesh(kept, quads_only).holes_filled, 0);
  EXPECT_EQ(compute_topology(kept).boundary_loops, 1);
  EXPECT_EQ(clean_polygon_mesh(odd).holes_filled, 1);
  EXPECT_TRUE(compute_topology(odd).closed());
  EXPECT_TRUE(compute_topology(odd).consistently_oriented);

  Mesh six = torus_quads(24, 12, {5, 6});  // a loop of 6 edges: two quads
  clean_polygon_mesh(six, quads_only);
  EXPECT_TRUE(compute_topology(six).closed());
  EXPECT_DOUBLE_EQ(compute_metrics(six).quad_fraction, 1.0);
}

TEST(CleanMesh, RemovesFinFacesAndSplitsBowties) {
  Mesh m = torus_quads(24, 12);
  m.vertices.push_back(Vec3(5, 5, 5));
  const int32_t extra = static_cast<int32_t>(m.vertices.size() - 1);
  auto f0 = m.face(0);
  m.add_face({f0[0], f0[1], extra});  // a third face on edge (f0[0], f0[1])
  ASSERT_EQ(compute_topology(m).nonmanifold_edges, 1);
  CleanMeshReport r = clean_polygon_mesh(m);
  EXPECT_GE(r.faces_removed, 1);
  TopologyReport t = compute_topology(m);
  EXPECT_TRUE(t.manifold());
  EXPECT_EQ(t.unreferenced_vertices, 0);

  Mesh bowtie;
  bowtie.vertices = {Vec3(0, 0, 0), Vec3(1, 0, 0), Vec3(1, 1, 0), Vec3(-1, 0, 0), Vec3(-1, -1, 0)};
  bowtie.add_face({0, 1, 2});
  bowtie.add_face({0, 3, 4});
  CleanMeshOptions no_fill;
  no_fill.max_hole_edges = 0;
  CleanMeshReport b = clean_polygon_mesh(bowtie, no_fill);
  EXPECT_EQ(b.vertices_split, 1);
  EXPECT_EQ(compute_topology(bowtie).nonmanifold_vertices, 0);
  EXPECT_EQ(bowtie.vertices.size(), 6u);
}

}  // namespace
}  // namespace quadcloud

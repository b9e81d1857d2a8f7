#include "quadcloud/engine/metrics.h"

#include <gtest/gtest.h>

#include <cmath>

#include "support/shapes.h"

namespace quadcloud {
namespace {

// An nu x nv quad grid on the torus (R, r): closed, chi 0, every vertex of valence 4.
Mesh torus_quads(int nu, int nv, double R, double r) {
  Mesh tri = testing::make_torus_mesh(nu, nv, R, r);
  Mesh m;
  m.vertices = tri.vertices;
  auto id = [&](int i, int j) { return static_cast<int32_t>(((i + nu) % nu) * nv + (j + nv) % nv); };
  for (int i = 0; i < nu; ++i)
    for (int j = 0; j < nv; ++j) m.add_face({id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1)});
  return m;
}

// A unit square grid of n x n quads in the plane z = 0.
Mesh plane_quads(int n) {
  Mesh m;
  for (int j = 0; j <= n; ++j)
    for (int i = 0; i <= n; ++i) m.vertices.push_back(Vec3(double(i) / n, double(j) / n, 0));
  auto id = [&](int i, int j) { return static_cast<int32_t>(j * (n + 1) + i); };
  for (int j = 0; j < n; ++j)
    for (int i = 0; i < n; ++i) m.add_face({id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1)});
  return m;
}

double signed_volume(const Mesh& m) {
  double v = 0;
  for (std::size_t f = 0; f < m.face_count(); ++f) {
    auto vs = m.face(f);
    for (std::size_t i = 1; i + 1 < vs.size(); ++i)
      v += m.vertices[vs[0]].dot(m.vertices[vs[i]].cross(m.vertices[vs[i + 1]])) / 6.0;
  }
  return v;
}

TEST(Topology, TorusTriangleMeshIsClosedGenusOne) {
  TopologyReport t = compute_topology(testing::make_torus_mesh(24, 12, 1.0, 0.4));
  EXPECT_EQ(t.euler, 0);
  EXPECT_EQ(t.genus, 1);
  EXPECT_EQ(t.boundary_edges, 0);
  EXPECT_EQ(t.components, 1);
  EXPECT_TRUE(t.manifold());
  EXPECT_TRUE(t.consistently_oriented);
}

TEST(Topology, IcosphereIsClosedGenusZeroAndOutward) {
  Mesh m = testing::make_icosphere(3, 2.0);
  TopologyReport t = compute_topology(m);
  EXPECT_EQ(t.euler, 2);
  EXPECT_EQ(t.genus, 0);
  EXPECT_TRUE(t.closed());
  EXPECT_TRUE(t.manifold());
  EXPECT_TRUE(t.consistently_oriented);
  EXPECT_GT(signed_volume(m), 0.9 * 4.0 / 3.0 * M_PI * 8.0);
}

TEST(Topology, PlaneGridHasOneBoundaryLoop) {
  TopologyReport t = compute_topology(plane_quads(5));
  EXPECT_EQ(t.euler, 1);
  EXPECT_EQ(t.boundary_loops, 1);
  EXPECT_EQ(t.boundary_edges, 20);
  EXPECT_EQ(t.genus, 0);
}

TEST(Topology, DetectsNonManifoldEdgeVertexAndFlippedFace) {
  Mesh fin = plane_quads(1);  // one quad, then a third face on edge (0, 1)
  fin.vertices.push_back(Vec3(0.5, 0, 1));
  fin.vertices.push_back(Vec3(0.5, 0, -1));
  fin.add_face({0, 1, 4});
  fin.add_face({1, 0, 5});
  EXPECT_EQ(compute_topology(fin).nonmanifold_edges, 1);

  Mesh bowtie;  // two triangles sharing only vertex 0
  bowtie.vertices = {Vec3(0, 0, 0), Vec3(1, 0, 0), Vec3(1, 1, 0), Vec3(-1, 0, 0), Vec3(-1, -1, 0)};
  bowtie.add_face({0, 1, 2});
  bowtie.add_face({0, 3, 4});
  TopologyReport b = compute_topology(bowtie);
  EXPECT_EQ(b.nonmanifold_vertices, 1);
  EXPECT_EQ(b.nonmanifold_edges, 0);

  Mesh flipped = plane_quads(2);
  Mesh reversed;
  reversed.vertices = flipped.vertices;
  for (std::size_t f = 0; f < flipped.face_count(); ++f) {
    auto vs = flipped.face(f);
    if (f == 0) reversed.add_face({vs[3], vs[2], vs[1], vs[0]});
    else reversed.add_face(vs);
  }
  EXPECT_FALSE(compute_topology(reversed).consistently_oriented);
  EXPECT_TRUE(compute_topology(flipped).consistently_oriented);
}

TEST(Topology, OutOfRangeIndexIsDegenerateNotACrash) {
  Mesh m;
  m.vertices = {Vec3(0, 0, 0), Vec3(1, 0, 0), Vec3(0, 1, 0)};
  m.add_face({0, 1, 7});
  EXPECT_EQ(compute_topology(m).degenerate_faces, 1);
  EXPECT_FALSE(compute_topology(m).manifold());
}

TEST(Metrics, RegularTorusQuadsAreAllValenceFour) {
  MeshMetrics m = compute_metrics(torus_quads(40, 16, 1.0, 0.4));
  EXPECT_DOUBLE_EQ(m.quad_fraction, 1.0);
  EXPECT_EQ(m.irregular_vertices, 0);
  EXPECT_EQ(m.valence_defect_sum, 0);
  // Parallels differ in length from one ring to the next: isosceles trapezoids, a few degrees off.
  EXPECT_LT(m.angle_rms_deviation_deg, 5.0);
  EXPECT_GT(m.angle_rms_deviation_deg, 0.5);
  EXPECT_GT(m.scaled_jacobian_mean, 0.98);
}

TEST(Metrics, SquareGridAnglesJacobianAndEdges) {
  MeshMetrics m = compute_metrics(plane_quads(4));
  EXPECT_NEAR(m.angle_rms_deviation_deg, 0.0, 1e-9);
  EXPECT_NEAR(m.angle_min_deg, 90.0, 1e-9);
  EXPECT_NEAR(m.scaled_jacobian_min, 1.0, 1e-12);
  EXPECT_NEAR(m.edge_length_mean, 0.25, 1e-12);
  EXPECT_NEAR(m.edge_length_cv, 0.0, 1e-12);
  EXPECT_EQ(m.irregular_vertices, 4);  // the corners have valence 2 on the boundary
}

TEST(Metrics, ShearedQuadHasKnownAngleDeviation) {
  Mesh m;  // a rhombus with 60 and 120 degree corners
  m.vertices = {Vec3(0, 0, 0), Vec3(1, 0, 0), Vec3(1.5, std::sqrt(3.0) / 2, 0), Vec3(0.5, std::sqrt(3.0) / 2, 0)};
  m.add_face({0, 1, 2, 3});
  MeshMetrics r = compute_metrics(m);
  EXPECT_NEAR(r.angle_rms_deviation_deg, 30.0, 1e-9);
  EXPECT_NEAR(r.scaled_jacobian_min, std::sqrt(3.0) / 2, 1e-9);
}

TEST(Metrics, DistancesToTheSampledSurfaceAreSmall) {
  Mesh sphere = testing::make_icosphere(4, 1.0);
  PointCloud cloud = testing::sample_sphere(5000, 1.0, 7);
  MeshMetrics m = compute_metrics(sphere, &cloud);
  ASSERT_TRUE(m.points_to_mesh_rms.has_value());
  // Chord error of a level-4 icosphere is about 0.3% of the radius; the diagonal is 2 sqrt(3).
  EXPECT_LT(*m.points_to_mesh_rms, 0.002);
  EXPECT_LT(*m.mesh_to_points_max, 0.03);
  // A sphere of radius 1.1 is 0.1 away: 0.1 / (2 sqrt 3) of the diagonal.
  for (Vec3& v : sphere.vertices) v *= 1.1;
  MeshMetrics far = compute_metrics(sphere, &cloud);
  EXPECT_NEAR(*far.points_to_mesh_rms, 0.1 / (2 * std::sqrt(3.0)), 0.004);
}

TEST(Shapes, SamplersLieOnTheirSurfaces) {
  PointCloud torus = testing::sample_torus(2000, 1.0, 0.4, 3);
  for (std::size_t i = 0; i < torus.size(); ++i) {
    const Vec3& p = torus.positions[i];
    double ring = std::hypot(p.x(), p.y()) - 1.0;
    ASSERT_NEAR(std::hypot(ring, p.z()), 0.4, 1e-9);
    ASSERT_NEAR(torus.normals[i].norm(), 1.0, 1e-9);
  }
  PointCloud dt = testing::sample_double_torus(3000, 5);
  EXPECT_EQ(dt.size(), 3000u);
  BoundingBox box = bounding_box(dt.positions);
  EXPECT_NEAR(box.max.x(), 2.35, 0.01);
  // The smooth union bulges by at most a quarter of its blend width (0.1) where the tubes meet.
  EXPECT_GE(box.max.z(), 0.349);
  EXPECT_LE(box.max.z(), 0.376);
}

}  // namespace
}  // namespace quadcloud

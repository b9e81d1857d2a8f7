#include "stages/surrogate_mesh.h"

#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <string>

#include "quadcloud/engine/metrics.h"
#include "stages/subsample.h"
#include "support/shapes.h"

namespace quadcloud {
namespace {

struct ShapeCase {
  std::string name;
  std::function<PointCloud()> make;
  double spacing;
  int euler;           // expected chi
  int boundary_loops;  // expected loops
};

std::ostream& operator<<(std::ostream& os, const ShapeCase& c) { return os << c.name << " s=" << c.spacing; }

// Mean edge length of a mesh.
double mean_edge_length(const Mesh& mesh) {
  double total = 0;
  int count = 0;
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    auto v = mesh.face(f);
    for (std::size_t k = 0; k < v.size(); ++k) {
      total += (mesh.vertices[v[k]] - mesh.vertices[v[(k + 1) % v.size()]]).norm();
      ++count;
    }
  }
  return total / count;
}

// Share of faces whose geometric normal points along the cloud normals of their vertices.
double share_along_normals(const SurrogateMesh& s, const PointCloud& cloud) {
  int agree = 0;
  for (std::size_t f = 0; f < s.mesh.face_count(); ++f) {
    auto v = s.mesh.face(f);
    const Vec3 fn = (s.mesh.vertices[v[1]] - s.mesh.vertices[v[0]]).cross(s.mesh.vertices[v[2]] - s.mesh.vertices[v[0]]);
    const Vec3 vn = cloud.normals[s.source[v[0]]] + cloud.normals[s.source[v[1]]] + cloud.normals[s.source[v[2]]];
    agree += fn.dot(vn) > 0;
  }
  return static_cast<double>(agree) / s.mesh.face_count();
}

// Share of triangles with a corner below 15 degrees.
double sliver_share(const Mesh& mesh) {
  int slivers = 0;
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    auto v = mesh.face(f);
    for (int k = 0; k < 3; ++k) {
      const Vec3 a = mesh.vertices[v[(k + 1) % 3]] - mesh.vertices[v[k]];
      const Vec3 b = mesh.vertices[v[(k + 2) % 3]] - mesh.vertices[v[k]];
      if (std::atan2(a.cross(b).norm(), a.dot(b)) < 15 * M_PI / 180) {
        ++slivers;
        break;
      }
    }
  }
  return static_cast<double>(slivers) / mesh.face_count();
}

class SurrogateMeshTest : public ::testing::TestWithParam<std::tuple<ShapeCase, double>> {};

TEST_P(SurrogateMeshTest, ManifoldOrientedWithTheInputsTopology) {
  const auto& [shape, noise] = GetParam();
  PointCloud cloud = shape.make();
  if (noise > 0) testing::add_noise(cloud, noise, 11);
  StatusOr<std::vector<int32_t>> samples = subsample_poisson(cloud, {.spacing = shape.spacing});
  ASSERT_TRUE(samples.is_ok()) << samples.status().to_string();
  StatusOr<SurrogateMesh> built = build_surrogate_mesh(cloud, *samples, {.spacing = shape.spacing});
  ASSERT_TRUE(built.is_ok()) << built.status().to_string();
  const SurrogateMesh& s = *built;
  const TopologyReport topo = compute_topology(s.mesh);
  const std::string what = "proposed " + std::to_string(s.faces_proposed) + " voted " +
                           std::to_string(s.faces_voted_in) + " dropped " + std::to_string(s.faces_dropped) +
                           " nm-fixes " + std::to_string(s.nonmanifold_fixes) + " holes " +
                           std::to_string(s.holes_filled) + " unfillable " + std::to_string(s.holes_unfillable) +
                           " comps-dropped " + std::to_string(s.components_dropped) + " flips " +
                           std::to_string(s.edge_flips);
  EXPECT_TRUE(topo.manifold()) << what << " nm-edges " << topo.nonmanifold_edges << " nm-verts "
                               << topo.nonmanifold_vertices << " degenerate " << topo.degenerate_faces;
  EXPECT_TRUE(topo.consistently_oriented) << what;
  EXPECT_EQ(topo.euler, shape.euler) << what;
  EXPECT_EQ(topo.boundary_loops, shape.boundary_loops) << what;
  EXPECT_EQ(topo.components, 1) << what;
  EXPECT_EQ(topo.unreferenced_vertices, 0);
  EXPECT_EQ(s.boundary_loops, topo.boundary_loops);
  EXPECT_EQ(s.components, topo.components);
  ASSERT_EQ(s.source.size(), s.mesh.vertex_count());
  for (std::size_t i = 0; i < s.source.size(); ++i) {
    ASSERT_EQ(s.mesh.vertices[i], cloud.positions[s.source[i]]);
  }
  EXPECT_GT(share_along_normals(s, cloud), 0.999) << what;
  // F = 2V - 2 chi - (boundary vertices): about 2 on closed shapes, a bit less with a boundary.
  const double ratio = static_cast<double>(topo.faces) / topo.vertices;
  EXPECT_NEAR(ratio, 2.0, shape.boundary_loops == 0 ? 0.1 : 0.4) << what;
  const double edge = mean_edge_length(s.mesh) / shape.spacing;
  EXPECT_GT(edge, 1.0) << what;
  EXPECT_LT(edge, 1.6) << what;
  EXPECT_LT(sliver_share(s.mesh), 0.03) << what;
  // Small repairs only.
  EXPECT_LT(s.hole_faces_added, s.faces_voted_in / 20) << what;
  EXPECT_EQ(s.holes_unfillable, 0) << what;
}

const ShapeCase kShapes[] = {
    {"sphere", [] { return testing::sample_sphere(20000, 1.0, 1); }, 0.1, 2, 0},
    {"sphere", [] { return testing::sample_sphere(20000, 1.0, 2); }, 0.25, 2, 0},
    {"torus", [] { return testing::sample_torus(30000, 1.0, 0.4, 3); }, 0.06, 0, 0},
    {"torus", [] { return testing::sample_torus(30000, 1.0, 0.4, 4); }, 0.12, 0, 0},
    {"double_torus", [] { return testing::sample_double_torus(60000, 5); }, 0.06, -2, 0},
    {"double_torus", [] { return testing::sample_double_torus(60000, 6); }, 0.1, -2, 0},
    {"cylinder", [] { return testing::sample_cylinder(20000, 1.0, 2.0, 7); }, 0.1, 0, 2},
    {"cylinder", [] { return testing::sample_cylinder(20000, 1.0, 2.0, 8); }, 0.2, 0, 2},
    {"plane", [] { return testing::sample_plane(10000, 2.0, 2.0, 9); }, 0.08, 1, 1},
    {"plane", [] { return testing::sample_plane(10000, 2.0, 2.0, 10); }, 0.2, 1, 1},
};

INSTANTIATE_TEST_SUITE_P(Shapes, SurrogateMeshTest,
                         ::testing::Combine(::testing::ValuesIn(kShapes), ::testing::Values(0.0, 0.002)),
                         [](const auto& info) {
                           const ShapeCase& c = std::get<0>(info.param);
                           return c.name + "_s" + std::to_string(static_cast<int>(std::lround(c.spacing * 100))) +
                                  (std::get<1>(info.param) > 0 ? "_noisy" : "");
                         });

TEST(SurrogateMeshBasics, IsDeterministic) {
  const PointCloud cloud = testing::sample_torus(20000, 1.0, 0.4, 21);
  StatusOr<std::vector<int32_t>> samples = subsample_poisson(cloud, {.spacing = 0.08});
  ASSERT_TRUE(samples.is_ok());
  StatusOr<SurrogateMesh> a = build_surrogate_mesh(cloud, *samples, {.spacing = 0.08});
  StatusOr<SurrogateMesh> b = build_surrogate_mesh(cloud, *samples, {.spacing = 0.08});
  ASSERT_TRUE(a.is_ok() && b.is_ok());
  EXPECT_EQ(a->mesh.face_indices, b->mesh.face_indices);
  EXPECT_EQ(a->source, b->source);
}

TEST(SurrogateMeshBasics, KeepsARealHoleOpen) {
  // A sphere with a polar cap of radius ~0.5 removed: one boundary loop of length ~3, about 30 s.
  PointCloud full = testing::sample_sphere(20000, 1.0, 22);
  PointCloud cloud;
  for (std::size_t i = 0; i < full.size(); ++i) {
    if (full.positions[i].z() > 0.87) continue;
    cloud.positions.push_back(full.positions[i]);
    cloud.normals.push_back(full.normals[i]);
  }
  StatusOr<std::vector<int32_t>> samples = subsample_poisson(cloud, {.spacing = 0.1});
  ASSERT_TRUE(samples.is_ok());
  StatusOr<SurrogateMesh> built = build_surrogate_mesh(cloud, *samples, {.spacing = 0.1});
  ASSERT_TRUE(built.is_ok()) << built.status().to_string();
  const TopologyReport topo = compute_topology(built->mesh);
  EXPECT_TRUE(topo.manifold());
  EXPECT_EQ(topo.boundary_loops, 1);
  EXPECT_EQ(topo.euler, 1);
}

TEST(SurrogateMeshBasics, DoesNotBridgeAThinGap) {
  // Two parallel sheets 0.03 apart (a third of the spacing), opposite normals: two components,
  // never a face across.
  PointCloud top = testing::sample_plane(8000, 1.0, 1.0, 23);
  PointCloud cloud = top;
  for (std::size_t i = 0; i < top.size(); ++i) {
    cloud.positions.push_back(top.positions[i] - Vec3(0, 0, 0.03));
    cloud.normals.push_back(-top.normals[i]);
  }
  StatusOr<std::vector<int32_t>> samples = subsample_poisson(cloud, {.spacing = 0.1});
  ASSERT_TRUE(samples.is_ok());
  StatusOr<SurrogateMesh> built = build_surrogate_mesh(cloud, *samples, {.spacing = 0.1});
  ASSERT_TRUE(built.is_ok()) << built.status().to_string();
  const Mesh& mesh = built->mesh;
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    auto v = mesh.face(f);
    const bool up0 = mesh.vertices[v[0]].z() > -0.015;
    ASSERT_EQ(up0, mesh.vertices[v[1]].z() > -0.015);
    ASSERT_EQ(up0, mesh.vertices[v[2]].z() > -0.015);
  }
  const TopologyReport topo = compute_topology(mesh);
  EXPECT_EQ(topo.components, 2);
  EXPECT_TRUE(topo.manifold());
  EXPECT_EQ(topo.boundary_loops, 2);
}

TEST(SurrogateMeshBasics, RejectsBadInput) {
  PointCloud cloud = testing::sample_sphere(500, 1.0, 24);
  std::vector<int32_t> samples{0, 1, 2};
  EXPECT_EQ(build_surrogate_mesh(cloud, samples, {.spacing = 0}).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(build_surrogate_mesh(cloud, {0, 1, 500}, {.spacing = 0.1}).status().code(),
            StatusCode::kInvalidArgument);
  cloud.normals.clear();
  EXPECT_EQ(build_surrogate_mesh(cloud, samples, {.spacing = 0.1}).status().code(), StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace quadcloud

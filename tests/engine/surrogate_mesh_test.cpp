#include "stages/surrogate_mesh.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <optional>
#include <sstream>
#include <string>

#include "quadcloud/engine/metrics.h"
#include "stages/knn_graph.h"
#include "stages/normals.h"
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

// Largest angle between the normals of two faces sharing an edge, degrees (a fold shows as ~180).
double max_dihedral_deg(const Mesh& mesh) {
  std::map<std::pair<int32_t, int32_t>, Vec3> first;
  double worst = 0;
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    auto v = mesh.face(f);
    const Vec3 n = (mesh.vertices[v[1]] - mesh.vertices[v[0]]).cross(mesh.vertices[v[2]] - mesh.vertices[v[0]]).normalized();
    for (int k = 0; k < 3; ++k) {
      const auto key = std::minmax(v[k], v[(k + 1) % 3]);
      auto [it, inserted] = first.emplace(key, n);
      if (!inserted) worst = std::max(worst, std::acos(std::clamp(it->second.dot(n), -1.0, 1.0)) * 180 / M_PI);
    }
  }
  return worst;
}

// Oriented normals by the engine's own stages 2-3 (PCA, MST propagation), or the file's.
StatusOr<std::vector<Vec3>> oriented_normals(const PointCloud& cloud, std::vector<double>& spacing) {
  QC_ASSIGN_OR_RETURN(const KnnIndex index, KnnIndex::build(cloud.positions));
  QC_ASSIGN_OR_RETURN(const Neighborhoods nb, compute_neighborhoods(index, 16));
  spacing = local_spacing(nb);
  QC_ASSIGN_OR_RETURN(std::vector<Vec3> normals, estimate_normals(cloud.positions, nb, {}));
  QC_ASSIGN_OR_RETURN(const KnnGraph graph, build_knn_graph(cloud.positions, nb, normals, spacing, {}));
  QC_RETURN_IF_ERROR(orient_normals(cloud.positions, graph, spacing, cloud.normals, {}, normals));
  return normals;
}

class SurrogateMeshTest : public ::testing::TestWithParam<std::tuple<ShapeCase, double>> {};

TEST_P(SurrogateMeshTest, ManifoldOrientedWithTheInputsTopology) {
  const auto& [shape, noise] = GetParam();
  PointCloud cloud = shape.make();
  if (noise > 0) testing::add_noise(cloud, noise, 11);
  const double noise_sigma = noise * bounding_box(cloud.positions).diagonal();
  StatusOr<std::vector<int32_t>> samples = subsample_poisson(cloud, {.spacing = shape.spacing});
  ASSERT_TRUE(samples.is_ok()) << samples.status().to_string();
  StatusOr<SurrogateMesh> built = build_surrogate_mesh(cloud, *samples, {.spacing = shape.spacing});
  ASSERT_TRUE(built.is_ok()) << built.status().to_string();
  const SurrogateMesh& s = *built;
  const TopologyReport topo = compute_topology(s.mesh);
  const std::string what = "proposed " + std::to_string(s.faces_proposed) + " voted " +
                           std::to_string(s.faces_voted_in) + " dropped " + std::to_string(s.faces_dropped) +
                           " nm-fixes " + std::to_string(s.nonmanifold_fixes) + " holes " +
                           std::to_string(s.holes_filled) + " uncovered " + std::to_string(s.holes_uncovered) + " unfillable " + std::to_string(s.holes_unfillable) +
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
  // boundary_vertices: exactly the ends of the edges one face uses.
  std::map<std::pair<int32_t, int32_t>, int> edge_uses;
  for (std::size_t f = 0; f < s.mesh.face_count(); ++f) {
    auto v = s.mesh.face(f);
    for (std::size_t k = 0; k < v.size(); ++k) ++edge_uses[std::minmax(v[k], v[(k + 1) % v.size()])];
  }
  std::vector<int32_t> on_boundary;
  for (const auto& [e, uses] : edge_uses) {
    if (uses == 1) on_boundary.insert(on_boundary.end(), {e.first, e.second});
  }
  std::sort(on_boundary.begin(), on_boundary.end());
  on_boundary.erase(std::unique(on_boundary.begin(), on_boundary.end()), on_boundary.end());
  EXPECT_EQ(s.boundary_vertices, on_boundary) << what;
  EXPECT_EQ(on_boundary.empty(), shape.boundary_loops == 0) << what;
  ASSERT_EQ(s.source.size(), s.mesh.vertex_count());
  for (std::size_t i = 0; i < s.source.size(); ++i) {
    ASSERT_LT((s.mesh.vertices[i] - cloud.positions[s.source[i]]).norm(), 0.3 * shape.spacing + 5 * noise_sigma);
  }
  EXPECT_GT(share_along_normals(s, cloud), 0.999) << what;
  // F = 2V - 2 chi - (boundary vertices): about 2 on closed shapes, a bit less with a boundary.
  const double ratio = static_cast<double>(topo.faces) / topo.vertices;
  EXPECT_NEAR(ratio, 2.0, shape.boundary_loops == 0 ? 0.1 : 0.4) << what;
  const double edge = mean_edge_length(s.mesh) / shape.spacing;
  EXPECT_GT(edge, 1.0) << what;
  EXPECT_LT(edge, 1.6) << what;
  EXPECT_LT(sliver_share(s.mesh), 0.03) << what;
  EXPECT_LT(max_dihedral_deg(s.mesh), 90) << what;
  // Small repairs only.
  EXPECT_LT(s.hole_faces_added, s.faces_voted_in / 20) << what;
  EXPECT_LE(s.holes_uncovered + s.holes_unfillable, shape.boundary_loops) << what;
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

// The same shapes with normals estimated by the engine (PCA, MST orientation) instead of exact ones.
TEST(SurrogateMeshBasics, WorksWithEstimatedNormals) {
  const ShapeCase cases[] = {kShapes[0], kShapes[3], kShapes[5], kShapes[6], kShapes[8]};
  for (const ShapeCase& shape : cases) {
    PointCloud cloud = shape.make();
    testing::add_noise(cloud, 0.001, 12);
    const std::vector<Vec3> truth = cloud.normals;
    cloud.normals.clear();
    std::vector<double> spacing;
    StatusOr<std::vector<Vec3>> normals = oriented_normals(cloud, spacing);
    ASSERT_TRUE(normals.is_ok()) << normals.status().to_string();
    cloud.normals = *normals;
    StatusOr<std::vector<int32_t>> samples = subsample_poisson(cloud, {.spacing = shape.spacing});
    ASSERT_TRUE(samples.is_ok());
    StatusOr<SurrogateMesh> built = build_surrogate_mesh(cloud, *samples, {.spacing = shape.spacing});
    ASSERT_TRUE(built.is_ok()) << shape << ": " << built.status().to_string();
    const TopologyReport topo = compute_topology(built->mesh);
    EXPECT_TRUE(topo.manifold()) << shape;
    EXPECT_TRUE(topo.consistently_oriented) << shape;
    EXPECT_EQ(topo.euler, shape.euler) << shape;
    EXPECT_EQ(topo.boundary_loops, shape.boundary_loops) << shape;
    EXPECT_EQ(topo.components, 1) << shape;
    // Against the true normals: outward on closed shapes, one consistent side on open ones.
    PointCloud reference = cloud;
    reference.normals = truth;
    const double along = share_along_normals(*built, reference);
    if (shape.boundary_loops == 0) {
      EXPECT_GT(along, 0.999) << shape;
    } else {
      EXPECT_TRUE(along > 0.999 || along < 0.001) << shape << " " << along;
    }
  }
}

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
  // A sphere with a polar cap of radius ~0.5 removed: one boundary loop of length ~3, that is 30 s
  // and 15 s, both within max_hole_perimeter: the cloud's absence keeps it open.
  PointCloud full = testing::sample_sphere(20000, 1.0, 22);
  PointCloud cloud;
  for (std::size_t i = 0; i < full.size(); ++i) {
    if (full.positions[i].z() > 0.87) continue;
    cloud.positions.push_back(full.positions[i]);
    cloud.normals.push_back(full.normals[i]);
  }
  for (double s : {0.1, 0.2}) {
    StatusOr<std::vector<int32_t>> samples = subsample_poisson(cloud, {.spacing = s});
    ASSERT_TRUE(samples.is_ok());
    StatusOr<SurrogateMesh> built = build_surrogate_mesh(cloud, *samples, {.spacing = s});
    ASSERT_TRUE(built.is_ok()) << built.status().to_string();
    const TopologyReport topo = compute_topology(built->mesh);
    EXPECT_TRUE(topo.manifold()) << s;
    EXPECT_EQ(topo.boundary_loops, 1) << s;
    EXPECT_EQ(topo.euler, 1) << s;
    EXPECT_EQ(built->holes_uncovered, 1) << s;
  }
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

// The benchmark clouds of ../shared/data with estimated normals (or the file's), at spacings of
// 3 and 6 times their median point spacing. Slow (all models: about a minute), so it runs only when
// QUADCLOUD_SURROGATE_MODELS names a directory for its OBJs and its summary, e.g.
//   QUADCLOUD_SURROGATE_MODELS=/tmp/surr ./surrogate_test --gtest_filter='SurrogateMeshModels.*'
namespace quadcloud::models {

struct Model {
  const char* name;
  const char* path;  // under QUADCLOUD_SHARED_DATA
  int euler;         // expected chi of the closed or open surface; 99 = unknown (raw scans)
  int loops;
};

// A binary little-endian PLY of float vertex properties (the derived clouds: x y z [nx ny nz]).
// Kept here so this test does not depend on the I/O library.
std::optional<PointCloud> read_float_ply(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::string line;
  std::vector<std::string> props;
  std::size_t count = 0;
  bool binary_le = false;
  while (std::getline(in, line) && line != "end_header") {
    std::istringstream words(line);
    std::string a, b, c;
    words >> a >> b >> c;
    if (a == "format") binary_le = b == "binary_little_endian";
    if (a == "element" && b == "vertex") count = std::stoul(c);
    if (a == "property") {
      if (b != "float") return std::nullopt;
      props.push_back(c);
    }
  }
  if (!binary_le || props.size() < 3) return std::nullopt;
  PointCloud cloud;
  const bool normals = props.size() >= 6 && props[3] == "nx";
  std::vector<float> row(props.size());
  for (std::size_t i = 0; i < count; ++i) {
    if (!in.read(reinterpret_cast<char*>(row.data()), static_cast<std::streamsize>(row.size() * 4))) {
      return std::nullopt;
    }
    cloud.positions.emplace_back(row[0], row[1], row[2]);
    if (normals) cloud.normals.push_back(Vec3(row[3], row[4], row[5]).normalized());
  }
  return cloud;
}

void write_obj(const Mesh& mesh, const std::string& path) {
  std::ofstream out(path);
  for (const Vec3& v : mesh.vertices) out << "v " << v.x() << ' ' << v.y() << ' ' << v.z() << '\n';
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    out << 'f';
    for (int32_t v : mesh.face(f)) out << ' ' << v + 1;
    out << '\n';
  }
}

// Benchmark clouds of known genus where the surrogate is known to come out right (see the report of
// BenchmarkClouds for the others), at 3 point spacings, with estimated normals. Skips without data.
TEST(SurrogateMeshModels, KnownGenusClouds) {
  const std::string data = QUADCLOUD_SHARED_DATA;
  if (!std::filesystem::exists(data)) GTEST_SKIP() << "no benchmark data at " << data;
  const Model kModels[] = {
      {"spot", "spot/derived/spot_20k.ply", 2, 0},
      {"rocker-arm", "rocker-arm/derived/rocker-arm_30k.ply", 0, 0},
      {"fertility", "fertility/derived/fertility_50k.ply", -6, 0},
  };
  for (const Model& model : kModels) {
    std::optional<PointCloud> loaded = read_float_ply(data + "/" + model.path);
    if (!loaded) GTEST_SKIP() << "cannot read " << model.path;
    PointCloud cloud = std::move(*loaded);
    std::vector<double> spacing;
    StatusOr<std::vector<Vec3>> normals = oriented_normals(cloud, spacing);
    ASSERT_TRUE(normals.is_ok()) << model.name << ": " << normals.status().to_string();
    cloud.normals = *normals;
    std::nth_element(spacing.begin(), spacing.begin() + spacing.size() / 2, spacing.end());
    const double s = 3 * spacing[spacing.size() / 2];
    StatusOr<std::vector<int32_t>> samples = subsample_poisson(cloud, {.spacing = s});
    ASSERT_TRUE(samples.is_ok());
    StatusOr<SurrogateMesh> built = build_surrogate_mesh(cloud, *samples, {.spacing = s});
    ASSERT_TRUE(built.is_ok()) << model.name << ": " << built.status().to_string();
    const TopologyReport topo = compute_topology(built->mesh);
    EXPECT_TRUE(topo.manifold()) << model.name;
    EXPECT_TRUE(topo.consistently_oriented) << model.name;
    EXPECT_EQ(topo.euler, model.euler) << model.name;
    EXPECT_EQ(topo.boundary_loops, model.loops) << model.name;
    EXPECT_EQ(topo.components, 1) << model.name;
  }
}

TEST(SurrogateMeshModels, BenchmarkClouds) {
  const char* out_dir = std::getenv("QUADCLOUD_SURROGATE_MODELS");
  if (out_dir == nullptr) GTEST_SKIP() << "set QUADCLOUD_SURROGATE_MODELS=<dir> to run on the benchmark clouds";
  const std::string data = QUADCLOUD_SHARED_DATA;
  if (!std::filesystem::exists(data)) GTEST_SKIP() << "no benchmark data at " << data;
  const Model kModels[] = {
      {"spot", "spot/derived/spot_20k.ply", 2, 0},
      {"rocker-arm", "rocker-arm/derived/rocker-arm_30k.ply", 0, 0},
      {"kitten", "kitten/derived/kitten.ply", 0, 0},
      {"fertility", "fertility/derived/fertility_50k.ply", -6, 0},
      {"anchor", "anchor/derived/anchor_30k.ply", -6, 0},
      {"fandisk", "fandisk/derived/fandisk_30k.ply", 2, 0},
      {"camelhead", "camelhead/derived/camelhead_30k.ply", 1, 1},
      {"armadillo_100k", "armadillo/derived/armadillo_100k.ply", 2, 0},
      {"sphere_20k_noisy", "sphere-20k-noisy/derived/sphere_20k.ply", 2, 0},
      {"bunny_merged", "bunny-scans/derived/bunny_merged.ply", 99, 99},
  };
  std::ofstream summary(std::string(out_dir) + "/summary.txt");
  const char* only = std::getenv("QUADCLOUD_SURROGATE_ONLY");  // a model name part, to run just those
  for (const Model& model : kModels) {
    if (only != nullptr && std::string(model.name).find(only) == std::string::npos) continue;
    std::optional<PointCloud> loaded = read_float_ply(data + "/" + model.path);
    ASSERT_TRUE(loaded.has_value()) << model.name << ": cannot read " << model.path;
    PointCloud cloud = std::move(*loaded);
    const auto t0 = std::chrono::steady_clock::now();
    std::vector<double> spacing;
    StatusOr<std::vector<Vec3>> normals = oriented_normals(cloud, spacing);
    ASSERT_TRUE(normals.is_ok()) << model.name << ": " << normals.status().to_string();
    cloud.normals = *normals;
    std::nth_element(spacing.begin(), spacing.begin() + spacing.size() / 2, spacing.end());
    const double h = spacing[spacing.size() / 2];
    const auto t1 = std::chrono::steady_clock::now();
    for (double factor : {3.0, 6.0}) {
      const double s = factor * h;
      const auto t2 = std::chrono::steady_clock::now();
      StatusOr<std::vector<int32_t>> samples = subsample_poisson(cloud, {.spacing = s});
      ASSERT_TRUE(samples.is_ok()) << samples.status().to_string();
      const auto t3 = std::chrono::steady_clock::now();
      const SurrogateOptions options{.spacing = s};
      StatusOr<SurrogateMesh> built = build_surrogate_mesh(cloud, *samples, options);
      ASSERT_TRUE(built.is_ok()) << model.name << ": " << built.status().to_string();
      const auto t4 = std::chrono::steady_clock::now();
      const TopologyReport topo = compute_topology(built->mesh);
      const std::string tag = std::string(model.name) + "_s" + std::to_string(static_cast<int>(factor));
      write_obj(built->mesh, std::string(out_dir) + "/" + tag + ".obj");
      auto secs = [](auto a, auto b) { return std::chrono::duration<double>(b - a).count(); };
      const SurrogateMesh& m = *built;
      summary << tag << ": points " << cloud.size() << " h " << h << " s " << s << " samples " << samples->size()
              << " V " << topo.vertices << " F " << topo.faces << " chi " << topo.euler << " (want "
              << model.euler << ") loops " << topo.boundary_loops << " (want " << model.loops << ") comps "
              << topo.components << " manifold " << topo.manifold() << " oriented " << topo.consistently_oriented
              << " | voted " << m.faces_voted_in << " dropped " << m.faces_dropped << " nm-fixes "
              << m.nonmanifold_fixes << " holes " << m.holes_filled << " (+" << m.hole_faces_added
              << " faces) uncovered " << m.holes_uncovered << " unfillable " << m.holes_unfillable << " comps-dropped " << m.components_dropped << " ("
              << m.faces_in_dropped_components << " faces) flips " << m.edge_flips << " unused "
              << m.samples_unused << " sliver " << sliver_share(m.mesh) << " | normals " << secs(t0, t1)
              << " s, subsample " << secs(t2, t3) << " s, surrogate " << secs(t3, t4) << " s\n";
      EXPECT_TRUE(topo.manifold()) << tag;
      EXPECT_TRUE(topo.consistently_oriented) << tag;
    }
  }
}

}  // namespace quadcloud::models

namespace quadcloud {
namespace {

// Records when each progress fraction was reported.
class StageClock : public Progress {
 public:
  void report(std::string_view stage, double fraction) override {
    std::printf("  %s %.2f at %.3f s\n", std::string(stage).c_str(), fraction,
                std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count());
  }
  std::chrono::steady_clock::time_point start_ = std::chrono::steady_clock::now();
};

// Timing at scale (not run by default: --gtest_also_run_disabled_tests): a 1M-point sphere with
// exact normals at spacing 0.02 (about 22k samples) and 0.01 (about 90k).
TEST(SurrogateMeshScale, DISABLED_MillionPointSphere) {
  const PointCloud cloud = testing::sample_sphere(1000000, 1.0, 31);
  for (double s : {0.02, 0.01}) {
    const auto t0 = std::chrono::steady_clock::now();
    StatusOr<std::vector<int32_t>> samples = subsample_poisson(cloud, {.spacing = s});
    ASSERT_TRUE(samples.is_ok());
    const auto t1 = std::chrono::steady_clock::now();
    StatusOr<KnnIndex> index = KnnIndex::build(cloud.positions);
    ASSERT_TRUE(index.is_ok());
    const auto t2 = std::chrono::steady_clock::now();
    StageClock clock;
    StatusOr<SurrogateMesh> built = build_surrogate_mesh(cloud, *index, *samples, {.spacing = s}, &clock);
    ASSERT_TRUE(built.is_ok()) << built.status().to_string();
    const auto t3 = std::chrono::steady_clock::now();
    const TopologyReport topo = compute_topology(built->mesh);
    EXPECT_TRUE(topo.manifold());
    EXPECT_EQ(topo.euler, 2);
    auto secs = [](auto a, auto b) { return std::chrono::duration<double>(b - a).count(); };
    std::printf("s=%g samples %zu faces %zu: subsample %.3f s, cloud index %.3f s, surrogate %.3f s\n", s,
                samples->size(), built->mesh.face_count(), secs(t0, t1), secs(t1, t2), secs(t2, t3));
  }
}

}  // namespace
}  // namespace quadcloud

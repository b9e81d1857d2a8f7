// Issue 13, acute sharp edges: closed solids whose faces meet at 45 degrees or less (a triangular
// prism's apex edge, a cone's rim on its base disc). Hoppe's orientation rule makes neighbouring
// normals agree, so across such an edge (outward normals more than 90 degrees apart) it turned one
// face inward (the cone's whole base), the reference surrogate came out with dozens of bridges and
// the mesh in pieces, refused with advice to sample more densely that did not help.
#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <cstdlib>
#include <random>
#include <string>
#include <vector>

#include "knn_index.h"
#include "quadcloud/engine/io.h"
#include "quadcloud/engine/quadrangulate.h"
#include "stages/field_pipeline.h"
#include "stages/normals.h"

namespace quadcloud {
namespace {

constexpr double kPi = 3.14159265358979323846;

// n points uniform by area on triangles (a, b, c).
PointCloud sample_triangles(const std::vector<std::array<Vec3, 3>>& tris, int n, uint64_t seed) {
  std::vector<double> cumulative;
  double total = 0;
  for (const auto& t : tris) cumulative.push_back(total += 0.5 * (t[1] - t[0]).cross(t[2] - t[0]).norm());
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  PointCloud cloud;
  for (int i = 0; i < n; ++i) {
    const double pick = u(rng) * total;
    std::size_t f = 0;
    while (f + 1 < tris.size() && cumulative[f] < pick) ++f;
    double r = u(rng), s = u(rng);
    if (r + s > 1) r = 1 - r, s = 1 - s;
    const auto& t = tris[f];
    cloud.positions.push_back(t[0] + r * (t[1] - t[0]) + s * (t[2] - t[0]));
  }
  return cloud;
}

// A triangular prism 2 long whose apex edge (along z through the origin) has interior angle
// `angle_deg` between legs of length 1.
PointCloud sample_prism(double angle_deg, int n, uint64_t seed) {
  const double t = angle_deg * kPi / 360;
  const Vec3 a(0, 0, 0), b(std::cos(t), std::sin(t), 0), c(std::cos(t), -std::sin(t), 0), z(0, 0, 2);
  return sample_triangles({{a, b, c}, {a + z, b + z, c + z}, {a, b, b + z}, {a, b + z, a + z}, {a, c, c + z},
                           {a, c + z, a + z}, {b, c, c + z}, {b, c + z, b + z}},
                          n, seed);
}

// A cone of radius 1 and height h on its base disc (z = 0): uniform by area.
PointCloud sample_closed_cone(double h, int n, uint64_t seed) {
  const double side = kPi * std::sqrt(1 + h * h), base = kPi;
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  PointCloud cloud;
  for (int i = 0; i < n; ++i) {
    const double r = std::sqrt(u(rng)), phi = 2 * kPi * u(rng);
    const bool on_side = u(rng) * (side + base) < side;
    cloud.positions.emplace_back(r * std::cos(phi), r * std::sin(phi), on_side ? h * (1 - r) : 0.0);
  }
  return cloud;
}

std::string describe(const QuadrangulateResult& r) {
  const TopologyReport& t = r.diagnostics.quad_metrics.topology;
  std::string s = "faces " + std::to_string(t.faces) + ", chi " + std::to_string(t.euler) + ", loops " +
                  std::to_string(t.boundary_loops) + ", components " + std::to_string(t.components);
  for (const std::string& w : r.diagnostics.warnings) s += "\n  warning: " + w;
  return s;
}

void expect_sphere_topology(const PointCloud& cloud, int faces) {
  QuadrangulateOptions options;
  options.target_faces = faces;
  StatusOr<QuadrangulateResult> r = quadrangulate(cloud, options);
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  const TopologyReport& t = r->diagnostics.quad_metrics.topology;
  EXPECT_TRUE(t.manifold()) << describe(*r);
  EXPECT_EQ(t.components, 1) << describe(*r);
  EXPECT_EQ(t.boundary_loops, 0) << describe(*r);
  EXPECT_EQ(t.euler, 2) << describe(*r);
}

// The field stages orient the cone's normals outward on both faces, the base included (it came out
// facing inward: its only way to the side crosses the 45 degree rim).
TEST(AcuteEdges, ConeNormalsPointOutwardOnBothFaces) {
  const PointCloud cloud = sample_closed_cone(1.0, 6000, 3);
  StatusOr<KnnIndex> dense = KnnIndex::build(cloud.positions);
  ASSERT_TRUE(dense.is_ok());
  FieldOptions options;
  options.dense = &*dense;  // a clean cloud, as quadrangulate() gives it
  options.thin.radius = 0.1;
  options.thin.min_offset = 0.03;
  StatusOr<FieldResult> field = compute_field(cloud, options);
  ASSERT_TRUE(field.is_ok()) << field.status().to_string();
  int base = 0, base_out = 0, side = 0, side_out = 0;
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    const Vec3& p = cloud.positions[i];
    const double r = std::hypot(p.x(), p.y());
    if (r > 0.85 || r < 0.1) continue;  // away from the rim and the apex
    const Vec3& n = field->normals[i];
    if (p.z() < 1e-9) {
      ++base;
      base_out += n.z() < 0;
    } else {
      ++side;
      side_out += n.dot(Vec3(p.x() / r, p.y() / r, 1).normalized()) > 0;
    }
  }
  EXPECT_EQ(base_out, base);
  EXPECT_EQ(side_out, side);
}

TEST(AcuteEdges, PrismOf45DegreesMeshesClosed) { expect_sphere_topology(sample_prism(45, 20000, 1), 1000); }

TEST(AcuteEdges, ConeOnItsBaseMeshesClosed) { expect_sphere_topology(sample_closed_cone(1.0, 20000, 2), 1000); }

// Nor is it read as a non-orientable band: points just inside its rim, their neighbours all on one
// side in their tangent planes, looked like the cloud's boundary, and a seam of flipped pairs along
// the rim like one across a Moebius strip (refused at 1000 quads, 20000 points, seeds 19 and 34, as
// 6 more of seeds 3-39).
TEST(AcuteEdges, ConeOnItsBaseIsNotReadAsNonOrientable) {
  for (uint64_t seed : {19, 34}) {
    SCOPED_TRACE("seed " + std::to_string(seed));
    expect_sphere_topology(sample_closed_cone(1.0, 20000, seed), 1000);
  }
}

// Over samplings the cone's base and side came apart along the rim in some: seed 14 of 3-39 (20000
// points, 1000 quads) was returned with exit 0 as chi 4 in 2 closed pieces, the base and the side,
// both references reading 2 pieces. Two pieces that meet along an acute crease are the edge torn
// apart, not two surfaces: the result is the sphere's topology or a refusal, never two pieces.
TEST(AcuteEdges, ConeOnItsBaseIsNotTornIntoTwoPieces) {
  for (uint64_t seed : {14, 11, 24, 5}) {
    SCOPED_TRACE("seed " + std::to_string(seed));
    QuadrangulateOptions options;
    options.target_faces = 1000;
    const PointCloud cloud = sample_closed_cone(1.0, 20000, seed);
    if (std::getenv("ACUTE_DUMP") != nullptr) {
      (void)write_point_cloud_file(cloud, "/tmp/acute2-cone-" + std::to_string(seed) + ".xyz");
    }
    StatusOr<QuadrangulateResult> r = quadrangulate(cloud, options);
    if (!r.is_ok()) {
      EXPECT_NE(r.status().to_string().find("sharp edges"), std::string::npos) << r.status().to_string();
      continue;
    }
    const TopologyReport& t = r->diagnostics.quad_metrics.topology;
    EXPECT_TRUE(t.manifold()) << describe(*r);
    EXPECT_EQ(t.components, 1) << describe(*r);
    EXPECT_EQ(t.boundary_loops, 0) << describe(*r);
    EXPECT_EQ(t.euler, 2) << describe(*r);
  }
}

// Near the crease the surrogate's samples took their local quadric fits (kept unless the normal
// turned over 60 degrees): over both faces those lie across the wedge, tilted and off the faces, and
// the surface tore where such samples met ones left as they were. Seeds 11, 17, 30 and 35 of 3-39 were
// refused at 1000 quads ("does not keep the cloud's topology", references reading 2-3 pieces).
TEST(AcuteEdges, ConeOnItsBaseMeshesOverSamplings) {
  for (uint64_t seed : {11, 17}) {
    SCOPED_TRACE("seed " + std::to_string(seed));
    expect_sphere_topology(sample_closed_cone(1.0, 20000, seed), 1000);
  }
}

// The prism of 60 degrees at 3000 quads was refused for the same tears (its 1000 quads meshed).
TEST(AcuteEdges, PrismOf60DegreesMeshesClosedAt3000Quads) { expect_sphere_topology(sample_prism(60, 20000, 1), 3000); }

}  // namespace
}  // namespace quadcloud

// Issue 13: several depth scans of one object merged with a registration error of a point spacing
// are one surface seen twice, not two sheets: the engine registers the scans to each other
// (stages/register_scans.h) and meshes one surface. Main refused such clouds as "two sheets ...
// sample them more densely" (bench/sweep_unseen.py scan2_terrain_reg1, scan8_torus_reg1).
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <random>
#include <string>
#include <vector>

#include "quadcloud/engine/quadrangulate.h"
#include "stages/register_scans.h"

namespace quadcloud {
namespace {

double terrain_height(double x, double y) { return 0.15 * std::sin(2 * x) * std::cos(3 * y); }

// A scan of the terrain z = terrain_height over [-1, 1]^2: n random points, noise along z of
// `noise`.
std::vector<Vec3> terrain_scan(int n, double noise, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-1, 1);
  std::normal_distribution<double> g(0, noise);
  std::vector<Vec3> p(n);
  for (Vec3& x : p) {
    const double a = u(rng), b = u(rng);
    x = Vec3(a, b, terrain_height(a, b) + g(rng));
  }
  return p;
}

// A depth scan of the unit sphere from `view`: n random points of the cap it sees under 75 degrees
// of incidence.
std::vector<Vec3> sphere_scan(const Vec3& view, int n, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> g(0, 1);
  std::vector<Vec3> p;
  while (static_cast<int>(p.size()) < n) {
    Vec3 x(g(rng), g(rng), g(rng));
    x.normalize();
    if (x.dot(view.normalized()) > std::cos(75 * M_PI / 180)) p.push_back(x);
  }
  return p;
}

// Scans moved by a rigid error each and merged, each point numbered with its scan.
PointCloud merge_scans(const std::vector<std::vector<Vec3>>& scans, const std::vector<Eigen::Isometry3d>& error) {
  PointCloud cloud;
  for (std::size_t s = 0; s < scans.size(); ++s) {
    for (const Vec3& p : scans[s]) {
      cloud.positions.push_back(error[s] * p);
      cloud.scan_index.push_back(static_cast<uint32_t>(s));
    }
  }
  return cloud;
}

Eigen::Isometry3d shift(const Vec3& t, double degrees = 0, const Vec3& axis = Vec3::UnitX()) {
  Eigen::Isometry3d m = Eigen::Isometry3d::Identity();
  m.rotate(Eigen::AngleAxisd(degrees * M_PI / 180, axis.normalized()));
  m.pretranslate(t);
  return m;
}

std::string describe(const StatusOr<QuadrangulateResult>& r) {
  if (!r.is_ok()) return r.status().to_string();
  const TopologyReport& t = r->diagnostics.quad_metrics.topology;
  std::string s = "faces " + std::to_string(t.faces) + ", chi " + std::to_string(t.euler) + ", loops " +
                  std::to_string(t.boundary_loops) + ", components " + std::to_string(t.components);
  for (const auto& [k, v] : r->diagnostics.counts) {
    if (k.rfind("registration_", 0) == 0 && k.find("scan_") == std::string::npos) s += ", " + k + " " + std::to_string(v);
  }
  for (const std::string& w : r->diagnostics.warnings) s += "\n  warning: " + w;
  return s;
}

// One manifold piece of Euler characteristic `chi` with `loops` boundary loops.
void expect_one_piece(const QuadrangulateResult& r, int chi, int loops) {
  const TopologyReport& t = r.diagnostics.quad_metrics.topology;
  EXPECT_TRUE(t.manifold()) << describe(r);
  EXPECT_EQ(t.components, 1) << describe(r);
  EXPECT_EQ(t.boundary_loops, loops) << describe(r);
  EXPECT_EQ(t.euler, chi) << describe(r);
}

// Two scans of a terrain (6000 points each, spacing about 0.026), the second 1 spacing off along z,
// half a spacing along x and turned 0.3 degrees: refused as two sheets without the registration
// (main's behaviour), one surface with it.
PointCloud terrain_scans_one_spacing_off() {
  const double spacing = std::sqrt(4.0 / 6000);
  return merge_scans({terrain_scan(6000, 0.05 * spacing, 1), terrain_scan(6000, 0.05 * spacing, 2)},
                     {Eigen::Isometry3d::Identity(), shift(Vec3(0.5 * spacing, 0, spacing), 0.3, Vec3::UnitY())});
}

TEST(RegisterScans, TerrainScansOneSpacingOffMeshAsOneSurface) {
  const PointCloud cloud = terrain_scans_one_spacing_off();
  QuadrangulateOptions options;
  options.target_faces = 400;
  const StatusOr<QuadrangulateResult> r = quadrangulate(cloud, options);
  ASSERT_TRUE(r.is_ok()) << describe(r);
  expect_one_piece(*r, 1, 1);
  const auto& counts = r->diagnostics.counts;
  EXPECT_EQ(counts.at("registration_applied"), 1) << describe(r);
  EXPECT_EQ(counts.at("registration_scans"), 2) << describe(r);
  EXPECT_LT(counts.at("registration_residual_after"), 0.3 * counts.at("registration_residual_before")) << describe(r);
}

TEST(RegisterScans, TerrainScansOneSpacingOffUnregisteredAreRefusedWithAdviceThatHelps) {
  QuadrangulateOptions options;
  options.target_faces = 400;
  options.register_scans = false;
  const StatusOr<QuadrangulateResult> r = quadrangulate(terrain_scans_one_spacing_off(), options);
  ASSERT_FALSE(r.is_ok()) << describe(r);
  EXPECT_NE(r.status().message().find("register the scans: they disagree by"), std::string::npos) << describe(r);
  EXPECT_NE(r.status().message().find("fine registration was turned off"), std::string::npos) << describe(r);
}

// Six axis views of the unit sphere (2500 points each), each off by a spacing in its own direction
// and turned half a degree.
TEST(RegisterScans, SphereScansOneSpacingOffMeshAsOneSphere) {
  const double spacing = std::sqrt(2 * M_PI * (1 - std::cos(75 * M_PI / 180)) / 2500);
  std::vector<std::vector<Vec3>> scans;
  std::vector<Eigen::Isometry3d> error;
  const Vec3 views[6] = {Vec3::UnitX(), -Vec3::UnitX(), Vec3::UnitY(), -Vec3::UnitY(), Vec3::UnitZ(), -Vec3::UnitZ()};
  const Vec3 offsets[6] = {Vec3(0, 1, 1), Vec3(1, -1, 0), Vec3(-1, 0, 1), Vec3(1, 1, -1), Vec3(0, -1, 1), Vec3(-1, 1, 1)};
  for (int s = 0; s < 6; ++s) {
    scans.push_back(sphere_scan(views[s], 2500, 10 + s));
    error.push_back(shift(spacing * offsets[s].normalized(), 0.5, offsets[(s + 1) % 6]));
  }
  const PointCloud cloud = merge_scans(scans, error);
  QuadrangulateOptions options;
  options.target_faces = 400;
  const StatusOr<QuadrangulateResult> r = quadrangulate(cloud, options);
  ASSERT_TRUE(r.is_ok()) << describe(r);
  expect_one_piece(*r, 2, 0);
  EXPECT_EQ(r->diagnostics.counts.at("registration_applied"), 1) << describe(r);
}

// Scans that already lie on each other are left as they are (the correction would not bring them
// closer), and so are a thin plate's two faces seen from either side, 3 scan spacings apart: their
// normals face apart, no pair joins them.
TEST(RegisterScans, RegisteredScansAndAThinPlatesTwoFacesAreLeftAsGiven) {
  const double spacing = std::sqrt(4.0 / 6000);
  {
    PointCloud cloud = merge_scans({terrain_scan(6000, 0.05 * spacing, 1), terrain_scan(6000, 0.05 * spacing, 2)},
                                   {Eigen::Isometry3d::Identity(), Eigen::Isometry3d::Identity()});
    const std::vector<Vec3> given = cloud.positions;
    const StatusOr<ScanRegistration> reg = register_scans(cloud.positions, cloud.normals, cloud.scan_index, nullptr);
    ASSERT_TRUE(reg.is_ok());
    EXPECT_FALSE(reg->applied) << reg->residual_before << " -> " << reg->residual_after;
    EXPECT_GT(reg->pairs_before, 1000u);
    EXPECT_EQ(cloud.positions, given);
  }
  {
    // The plate z in [-t/2, t/2] over [-1, 1]^2: its top from above, its bottom from below.
    const double t = 3 * spacing;
    std::vector<Vec3> top = terrain_scan(6000, 0, 3), bottom = terrain_scan(6000, 0, 4);
    for (Vec3& p : top) p.z() = t / 2;
    for (Vec3& p : bottom) p.z() = -t / 2;
    PointCloud cloud = merge_scans({top, bottom}, {Eigen::Isometry3d::Identity(), Eigen::Isometry3d::Identity()});
    const std::vector<Vec3> given = cloud.positions;
    const StatusOr<ScanRegistration> reg = register_scans(cloud.positions, cloud.normals, cloud.scan_index, nullptr);
    ASSERT_TRUE(reg.is_ok());
    EXPECT_FALSE(reg->applied) << reg->residual_before << " -> " << reg->residual_after;
    EXPECT_EQ(cloud.positions, given);
  }
}

}  // namespace
}  // namespace quadcloud

// Issue 13: the failure-class shapes (thin handles, many small holes, close sheets, a sparse noisy
// cloud) come out with the topology of the sampled surface, or fail with a reason; never a silent
// bad mesh. And the angle relaxation: flip-free, valences kept, angles better.
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <map>
#include <random>
#include <filesystem>
#include <string>
#include <utility>

#include "quadcloud/engine/io.h"
#include "quadcloud/engine/metrics.h"
#include "quadcloud/engine/quadrangulate.h"
#include "stages/relax_quads.h"
#include "stages/size_field.h"
#include "stages/subsample.h"
#include "stages/surrogate_mesh.h"
#include "topology_guard.h"
#include "support/shapes.h"

namespace quadcloud {
namespace {

using testing::SurfaceTopology;

std::string describe_result(const QuadrangulateResult& r) {
  const TopologyReport& t = r.diagnostics.quad_metrics.topology;
  std::string s = "faces " + std::to_string(t.faces) + ", chi " + std::to_string(t.euler) + ", loops " +
                  std::to_string(t.boundary_loops) + ", components " + std::to_string(t.components);
  for (const auto& [k, v] : r.diagnostics.counts) {
    if (k.rfind("cloud_", 0) == 0 || k == "topology_attempts" || k == "smallest_edge_used") {
      s += ", " + k + " " + std::to_string(v);
    }
  }
  for (const std::string& w : r.diagnostics.warnings) s += "\n  warning: " + w;
  return s;
}

// A manifold mesh with `want`'s chi, loops and components.
void expect_surface(const QuadrangulateResult& r, const SurfaceTopology& want) {
  const TopologyReport& t = r.diagnostics.quad_metrics.topology;
  EXPECT_TRUE(t.manifold()) << describe_result(r);
  EXPECT_EQ(t.components, want.components) << describe_result(r);
  EXPECT_EQ(t.boundary_loops, want.boundary_loops) << describe_result(r);
  EXPECT_EQ(t.euler, want.euler) << describe_result(r);
}

// Either a manifold mesh with the surface's topology and enough faces, or kDegenerateInput with a
// reason that says what was tried. Returns whether it meshed.
bool expect_topology_or_clear_failure(const PointCloud& cloud, int faces, const SurfaceTopology& want,
                                      bool must_mesh) {
  QuadrangulateOptions options;
  options.target_faces = faces;
  StatusOr<QuadrangulateResult> r = quadrangulate(cloud, options);
  if (!r.is_ok()) {
    EXPECT_FALSE(must_mesh) << r.status().to_string();
    EXPECT_EQ(r.status().code(), StatusCode::kDegenerateInput) << r.status().to_string();
    EXPECT_TRUE(r.status().message().find("tried") != std::string::npos ||
                r.status().message().find("two sheets") != std::string::npos)
        << r.status().to_string();
    return false;
  }
  expect_surface(*r, want);
  EXPECT_GE(r->diagnostics.quad_metrics.topology.faces, 24) << describe_result(*r);
  return true;
}

TEST(TopologyGuard, HoleyPlateKeepsEveryThroughHole) {
  // 16 holes of radius 0.025 and 0.04 in a 1 x 1 x 0.1 plate: at 2000 quads (the finest this
  // sampling allows) the holes are 1-2 edges across, at 500 half an edge.
  const PointCloud cloud = testing::sample_holey_plate(24000, 1.0, 0.1, 4, 0.025, 0.04, 3);
  PointCloud no_normals = cloud;
  no_normals.normals.clear();
  for (int faces : {5000, 1000}) {
    SCOPED_TRACE("target_faces " + std::to_string(faces));
    expect_topology_or_clear_failure(no_normals, faces, testing::holey_plate_topology(4), true);
  }
}

TEST(TopologyGuard, PretzelKeepsItsThinHandles) {
  PointCloud cloud = testing::sample_pretzel(24000, 3, 0.06, 5);
  cloud.normals.clear();
  for (int faces : {5000, 1000}) {
    SCOPED_TRACE("target_faces " + std::to_string(faces));
    expect_topology_or_clear_failure(cloud, faces, testing::pretzel_topology(3), true);
  }
}

// The coarse reference (2.5 spacings) of these clouds reads fewer handles than the surface has, and
// another count without its bridges: the tubes of the pretzel are 2 reference spacings across, the
// plate's smallest holes 2.3. The guard took its bridged reading and returned the pretzel with genus
// 0 for 3 and the plate with chi -26 for -30, exit 0 (gen_cloud ... --seed 7); the fine reference
// (1.5 spacings) reads them right and decides (quadrangulate.cpp, matches_references).
TEST(TopologyGuard, BridgedCoarseReferenceDoesNotCloseHandles) {
  PointCloud pretzel = testing::sample_pretzel(24000, 3, 0.06, 7);
  pretzel.normals.clear();
  SCOPED_TRACE("pretzel seed 7, 300 quads");
  expect_topology_or_clear_failure(pretzel, 300, testing::pretzel_topology(3), false);
}

TEST(TopologyGuard, BridgedCoarseReferenceDoesNotCloseHoles) {
  PointCloud plate = testing::sample_holey_plate(24000, 1.0, 0.1, 4, 0.025, 0.04, 7);
  plate.normals.clear();
  SCOPED_TRACE("holey plate seed 7, 1500 quads");
  expect_topology_or_clear_failure(plate, 1500, testing::holey_plate_topology(4), false);
}

// gen_cloud pretzel_thin N (5 handles of tube radius 0.035) at `faces` quads: a mesh with its genus, or
// refused with a reason that says the mesh leaves parts of the cloud uncovered and how to sample it.
void expect_thin_pretzel_meshed_or_refused_uncovered(int points, int faces) {
  PointCloud pretzel = testing::sample_pretzel(points, 5, 0.035, 1);
  pretzel.normals.clear();
  SCOPED_TRACE("pretzel_thin " + std::to_string(points) + ", " + std::to_string(faces) + " quads");
  QuadrangulateOptions options;
  options.target_faces = faces;
  StatusOr<QuadrangulateResult> r = quadrangulate(pretzel, options);
  if (r.is_ok()) {
    expect_surface(*r, testing::pretzel_topology(5));
    return;
  }
  EXPECT_EQ(r.status().code(), StatusCode::kDegenerateInput) << r.status().to_string();
  EXPECT_NE(r.status().message().find("uncovered"), std::string::npos) << r.status().to_string();
  EXPECT_NE(r.status().message().find("densely"), std::string::npos) << r.status().to_string();
}

// Tubes about 3.85 point spacings across (40k points): both references read the handles closed
// (chi 2, and another count without their bridges), and the old guard returned a sphere (chi 2 for
// -8, exit 0) with the handles' points, 8% of the cloud, off the mesh. Where the references are in
// doubt the mesh must cover the cloud (quadrangulate.cpp, kMaxUncoveredShare): no edge the sampling
// allows does, so it is refused, saying so.
// An edge at which the parameterization yields no quad is a try with no faces, not the answer: a
// torus of 2000 points at 10 quads (the first edge, 1.28, extracted none, and the run ended with
// "extract_quads: no quads extracted") is meshed finer, a torus.
TEST(TopologyGuard, AnEdgeWithNoQuadsIsATryNotTheAnswer) {
  PointCloud torus = testing::sample_torus(2000, 1.0, 0.4, 1);
  torus.normals.clear();
  QuadrangulateOptions options;
  options.target_faces = 10;
  StatusOr<QuadrangulateResult> r = quadrangulate(torus, options);
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  expect_surface(*r, SurfaceTopology{1, 0, 0});
  EXPECT_GE(r->diagnostics.counts.at("topology_attempts"), 2) << describe_result(*r);
  const std::vector<std::string>& warnings = r->diagnostics.warnings;
  EXPECT_TRUE(std::any_of(warnings.begin(), warnings.end(), [](const std::string& w) {
    return w.find("no quads") != std::string::npos;
  })) << describe_result(*r);
}

TEST(TopologyGuard, HandlesThinnerThanTheSamplingAreRefusedNotDropped) {
  expect_thin_pretzel_meshed_or_refused_uncovered(40000, 300);
}

// At 10k points (tubes 1.9 point spacings across) the coarse reference reads chi 2 without a bridge in
// doubt, but leaves the handles' points, 10% of the cloud, off its surrogate (CloudTopology::uncovered);
// main returned chi 2 at every size (exit 0). Refused, saying so.
TEST(TopologyGuard, HandlesTheReferenceLeavesOutAreRefusedNotDropped) {
  expect_thin_pretzel_meshed_or_refused_uncovered(10000, 1000);
}

// An open cylinder (r 1, h 2) at 30 quads: its rims are about 8 edges around, under the clean-up's
// small-hole size (16 edges), and both were filled (chi 2, no loop, exit 0: the genus matched) though
// the reference reads them as real boundaries; a hole along a real boundary now stays open whatever
// its size.
TEST(TopologyGuard, OpenEndsStayOpenAtACoarseEdge) {
  PointCloud cylinder = testing::sample_cylinder(20000, 1.0, 2.0, 1);
  cylinder.normals.clear();
  expect_topology_or_clear_failure(cylinder, 30, {1, 2, 0}, true);
}

// At the default size and at 2x and 0.5x its quads.
void check_sheets(double gap_in_spacings, bool must_mesh) {
  const int n = 12000;
  const double gap = gap_in_spacings * std::sqrt(1.0 / (n / 2));
  PointCloud cloud = testing::sample_parallel_sheets(n, 1.0, gap, 7);
  cloud.normals.clear();
  for (int faces : {5000, 10000, 2500}) {
    SCOPED_TRACE("target_faces " + std::to_string(faces));
    expect_topology_or_clear_failure(cloud, faces, testing::parallel_sheets_topology(), must_mesh);
  }
}

TEST(TopologyGuard, ParallelSheetsFourSpacingsApartStayApartOrFailClearly) { check_sheets(4.0, false); }

// Two sheets 2 spacings apart look like one sheet with noise of a spacing (the noise estimate is half
// the gap) and the reference surrogates merge them too; the residuals' kurtosis (about 1 for two
// sheets, 3 for noise) tells them apart. Then each point's neighbourhood splits into the two sheets
// along its fit's normal (stages/sheets.h), the points come apart into two sheets, and each is meshed
// on its own: two open squares.
TEST(TopologyGuard, ParallelSheetsTwoSpacingsApartMeshAsTwoSheets) {
  check_sheets(2.0, true);
  const int n = 12000;
  PointCloud cloud = testing::sample_parallel_sheets(n, 1.0, 2.0 * std::sqrt(1.0 / (n / 2)), 7);
  cloud.normals.clear();
  StatusOr<QuadrangulateResult> r = quadrangulate(cloud, QuadrangulateOptions());
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  const std::map<std::string, double>& counts = r->diagnostics.counts;
  EXPECT_EQ(counts.at("sheets_meshed"), 2);
  EXPECT_EQ(counts.at("sheet1_points") + counts.at("sheet2_points"), n);
  EXPECT_EQ(counts.at("cloud_components"), 2);
  // Every point within a few spacings of the mesh: each sheet covered by its own.
  EXPECT_LT(r->diagnostics.quad_metrics.points_to_mesh_max.value_or(1e9), 3 * std::sqrt(1.0 / (n / 2)));
}

// Two sheets of 12000 points 2 spacings apart (seed 7), without normals, under Gaussian noise of
// `noise` of the diagonal per coordinate.
PointCloud noisy_sheets_12k(double noise) {
  const int n = 12000;
  PointCloud cloud = testing::sample_parallel_sheets(n, 1.0, 2.0 * std::sqrt(1.0 / (n / 2)), 7);
  cloud.normals.clear();
  testing::add_noise(cloud, noise, 8);
  return cloud;
}

// The same under Gaussian noise of 0.22 point spacings per coordinate (0.002 of the diagonal, a
// ninth of the gap): the offsets' clusters are no longer flat, but still more than 4 of their
// deviations apart (gen_cloud's 12k sheets came apart at seeds 1-3 up to 0.0023, at 0.0026 on 2 of 3).
TEST(TopologyGuard, NoisyParallelSheetsMeshAsTwoSheets) {
  expect_topology_or_clear_failure(noisy_sheets_12k(0.002), 5000, testing::parallel_sheets_topology(), true);
}

// Two unit squares `gap` apart, each a jittered m x m grid (as a voxel-thinned scan samples them).
PointCloud jittered_grid_sheets(int m, double gap, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> jitter(-0.3, 0.3);
  PointCloud cloud;
  for (const double z : {0.0, gap}) {
    for (int i = 0; i < m; ++i) {
      for (int j = 0; j < m; ++j) {
        const double x = (i + 0.5 + jitter(rng)) / m - 0.5, y = (j + 0.5 + jitter(rng)) / m - 0.5;
        cloud.positions.push_back(Vec3(x, y, z));
      }
    }
  }
  return cloud;
}

// jittered_grid_sheets() 2 pitches apart joined along x = 0.5 by a half cylinder sampled at the
// same pitch: one sheet folded double, regularly sampled (it does not come apart, refused or meshed
// as one; it does not reproduce the tear of the streamed 3M folded sheet, bench/README.md 2026-12-24).
PointCloud jittered_grid_fold(int m, uint64_t seed) {
  PointCloud cloud = jittered_grid_sheets(m, 2.0 / m, seed);
  std::mt19937_64 rng(seed + 1);
  std::uniform_real_distribution<double> jitter(-0.3, 0.3);
  const double radius = 1.0 / m, pi = 3.14159265358979323846;
  const int around = static_cast<int>(pi * radius * m);  // the arc in pitches
  for (int a = 0; a <= around; ++a) {
    for (int j = 0; j < m; ++j) {
      const double t = (a + 0.5 + jitter(rng)) / (around + 1) * pi - pi / 2;
      const double y = (j + 0.5 + jitter(rng)) / m - 0.5;
      cloud.positions.push_back(Vec3(0.5 + radius * std::cos(t), y, radius + radius * std::sin(t)));
    }
  }
  return cloud;
}

TEST(TopologyGuard, RegularFoldedSheetDoesNotComeApart) {
  const PointCloud cloud = jittered_grid_fold(120, 3);
  expect_topology_or_clear_failure(cloud, 5000, testing::folded_sheet_topology(), false);
}

// Regular sheets 0.6 grid pitches apart read as scatter of 0.35 point spacings, on the clean side of
// the noise threshold: not taken for two sheets, main meshed them as one sheet (exit 0). Their
// residuals' kurtosis (1.08) has the split tried, and they come apart.
TEST(TopologyGuard, RegularSheetsUnderTheNoiseThresholdMeshAsTwoSheets) {
  const int m = 100;
  const PointCloud cloud = jittered_grid_sheets(m, 0.6 / m, 5);
  expect_topology_or_clear_failure(cloud, 5000, testing::parallel_sheets_topology(), true);
}

// A square over the middle of a larger one (its side sqrt(share) of the other's), `gap` above it, both
// sampled at n points per unit area.
PointCloud sheet_over_larger_sheet(int n, double share, double gap, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-0.5, 0.5);
  PointCloud cloud;
  for (int i = 0; i < n; ++i) cloud.positions.push_back(Vec3(u(rng), u(rng), 0.0));
  const double side = std::sqrt(share);
  for (int i = 0; i < static_cast<int>(n * share); ++i) cloud.positions.push_back(Vec3(side * u(rng), side * u(rng), gap));
  return cloud;
}

// A sheet 2 spacings over 40% or 70% of a larger one: the larger one's points beyond the smaller one's
// rim read as one sheet, and the rim's neighbourhoods split along a tilted normal (the larger sheet's
// points beyond the rim on the rim point's side), which joins the sheets: the cloud is refused (seeds
// 1-6, all 12), never one mesh of the two or a torn one. Joining only the 24 nearest, or asking each
// cluster to be a layer parallel to the other, took 3 and 11 of the 12 apart but tore the streamed 3M
// folded sheet in two.
TEST(TopologyGuard, SheetOverPartOfALargerOneMeshesAsTwoSheetsOrFailsClearly) {
  const int n = 40000;
  for (const double share : {0.4, 0.7}) {
    SCOPED_TRACE("share " + std::to_string(share));
    const PointCloud cloud = sheet_over_larger_sheet(n, share, 2.0 / std::sqrt(n), 1);
    expect_topology_or_clear_failure(cloud, 5000, testing::parallel_sheets_topology(), false);
  }
}

// The same two sheets joined along one side by a fold (one open sheet, bent double): the points on
// the fold join the two layers, they do not come apart, and the cloud fails with the reason as
// before (no mesh of two pieces for one).
TEST(TopologyGuard, FoldedSheetTwoSpacingsApartDoesNotComeApart) {
  const int n = 12000;
  const double gap = 2.0 * std::sqrt(1.0 / (n / 2));
  PointCloud cloud = testing::sample_folded_sheet(n, 1.0, gap, 7);
  cloud.normals.clear();
  expect_topology_or_clear_failure(cloud, 5000, testing::folded_sheet_topology(), false);
}

// An ellipsoid flattened 100:1, its two sides about a point spacing apart at the centre: a closed
// surface whose residuals read 0.36 spacings of scatter and kurtosis 1.57, just over
// kTwoSheetKurtosis, and whose surrogate meshes both sides as one sheet. main returned that disc
// (chi 1, 1 loop) with exit 0; the split is now tried up to kurtosis 2.5 (kSheetTryKurtosis), the
// neighbourhoods of 9 points in 10 straddle the two sides, they do not come apart (they meet at
// the rim), and the cloud is refused as two sheets (kSheetStraddlingShare).
TEST(TopologyGuard, FlatEllipsoidIsRefusedNotMeshedAsADisc) {
  for (const double c : {0.01, 0.006}) {
    SCOPED_TRACE("c " + std::to_string(c));
    PointCloud cloud = testing::sample_noisy_ellipsoid(20000, 1.0, 1.0, c, 0.0, 3);
    cloud.normals.clear();
    expect_topology_or_clear_failure(cloud, 1000, {1, 0, 2}, false);
  }
}

// Two unit spheres touching at a point (10k points each, 700 quads): near the contact they are
// closer than a point spacing over a disc about 6 spacings across. The orientation crosses between
// them there (one sphere's normals come out inward), both references mesh the two as one piece with
// its faces pointing out of its solid on one sphere and into it on the other (CloudTopology::
// crossed_facing 0.48 and 0.43), and main returned that piece as a torus (chi 0) with exit 0 (its
// fine reference's reading; at 1000 quads the sweep's cloud came out genus 2: bench/sweep_unseen.py
// two_spheres_touch). Two spheres, the two fused into one, or refused with a reason
// (quadrangulate.cpp, references_undecided).
TEST(TopologyGuard, TouchingSpheresAreTwoSpheresFusedOrRefused) {
  PointCloud cloud;
  for (int s = 0; s < 2; ++s) {
    const PointCloud sphere = testing::sample_sphere(10000, 1.0, 19 + s);
    for (const Vec3& p : sphere.positions) cloud.positions.push_back(p + Vec3(s == 0 ? -1.0 : 1.0, 0, 0));
  }
  QuadrangulateOptions options;
  options.target_faces = 700;
  StatusOr<QuadrangulateResult> r = quadrangulate(cloud, options);
  if (!r.is_ok()) {
    EXPECT_EQ(r.status().code(), StatusCode::kDegenerateInput) << r.status().to_string();
    EXPECT_NE(r.status().message().find("tried"), std::string::npos) << r.status().to_string();
    return;
  }
  const TopologyReport& t = r->diagnostics.quad_metrics.topology;
  const bool two = t.components == 2 && t.euler == 4, fused = t.components == 1 && t.euler == 2;
  EXPECT_TRUE(t.manifold() && t.boundary_loops == 0 && (two || fused)) << describe_result(*r);
}

// The two sheets 2 spacings apart under Gaussian noise of 0.44 point spacings per coordinate (0.004 of
// the diagonal; gen_cloud sheets 12000 --noise 0.004: kurtosis 1.64, 0.0035: 1.54): kurtosis over
// 1.5, they do not come apart, and main meshed them as one sheet with exit 0. Refused now, for their
// straddling neighbourhoods. (At 0.005, 0.55 spacings, kurtosis 1.86, 31% straddle: still one sheet.)
TEST(TopologyGuard, NoisierParallelSheetsAreNotMeshedAsOne) {
  expect_topology_or_clear_failure(noisy_sheets_12k(0.004), 5000, testing::parallel_sheets_topology(), false);
}

TEST(TopologyGuard, SparseNoisyEllipsoidMeshesClosedOrFailsWithTheNoise) {
  // 3000 points, noise sigma 0.05 per coordinate: about one point spacing.
  PointCloud cloud = testing::sample_noisy_ellipsoid(3000, 1.0, 0.7, 0.5, 0.05, 9);
  cloud.normals.clear();
  for (int faces : {5000, 1000}) {
    SCOPED_TRACE("target_faces " + std::to_string(faces));
    QuadrangulateOptions options;
    options.target_faces = faces;
    StatusOr<QuadrangulateResult> r = quadrangulate(cloud, options);
    if (r.is_ok()) {
      const TopologyReport& t = r->diagnostics.quad_metrics.topology;
      EXPECT_TRUE(t.manifold() && t.closed()) << describe_result(*r);
      EXPECT_EQ(t.components, 1) << describe_result(*r);
      EXPECT_EQ(t.euler, 2) << describe_result(*r);
      EXPECT_GE(t.faces, 24) << describe_result(*r);
      EXPECT_GT(r->diagnostics.counts.at("noise_sigma_estimate"), 0.02) << describe_result(*r);
    } else {
      EXPECT_EQ(r.status().code(), StatusCode::kDegenerateInput);
      EXPECT_NE(r.status().message().find("noise sigma"), std::string::npos) << r.status().to_string();
      EXPECT_NE(r.status().message().find("need about"), std::string::npos) << r.status().to_string();
    }
  }
}

// gen_cloud torus 100000 --noise 0.03: noise sigma 30% of the tube's radius. At the first run's noise
// floor (5 sigmas) the tube is about 3.5 edges around: the old guard returned 32 faces (chi 0, angles
// 30 deg RMS, a folded quad) whose points lay 1.68 noise sigmas from it (RMS), the mesh cutting the
// tube's curve. Now a noise-limited result must follow the surface within kMaxFitInNoise sigmas, and
// the run is repeated finer (down to 3 sigmas), or refused naming the noise.
TEST(TopologyGuard, NoisyTubeIsMeshedFineEnoughToFollowItsSurface) {
  PointCloud torus = testing::sample_torus(100000, 1.0, 0.4, 1);
  testing::add_noise(torus, 0.03, 2);
  torus.normals.clear();
  const double diagonal = bounding_box(torus.positions).diagonal();
  StatusOr<QuadrangulateResult> r = quadrangulate(torus, QuadrangulateOptions());
  if (!r.is_ok()) {
    EXPECT_EQ(r.status().code(), StatusCode::kDegenerateInput) << r.status().to_string();
    EXPECT_NE(r.status().message().find("noise"), std::string::npos) << r.status().to_string();
    return;
  }
  expect_surface(*r, {1, 0, 0});
  const Diagnostics& d = r->diagnostics;
  EXPECT_LE(*d.quad_metrics.points_to_mesh_rms * diagonal, 1.25 * d.counts.at("noise_sigma_estimate"))
      << describe_result(*r);
}

// Dense noisy clouds (sigma 3-6 true point spacings): main refused both (the noise estimate's largest
// neighbourhoods lay within the noise, 0.035 for 0.05 on the ellipsoid; the reference surrogate and
// every run, fitted over their 64-128 nearest points, came out in 11-74 pieces). Now the noise is
// measured on a sample whose neighbourhoods resolve the surface, and the cloud is meshed from a sample
// of 4 points per sigma^2: closed, one component, the noise near the truth.
TEST(TopologyGuard, DenseNoisyCloudsMeshClosedFromASampleOfTheirNoise) {
  struct Case {
    const char* name;
    PointCloud cloud;
    double sigma;  // true, per coordinate
    int chi;
  };
  PointCloud torus = testing::sample_torus(100000, 1.0, 0.4, 41);
  const double torus_sigma = 0.01 * bounding_box(torus.positions).diagonal();
  testing::add_noise(torus, 0.01, 42);
  Case cases[] = {{"ellipsoid", testing::sample_noisy_ellipsoid(100000, 1.0, 0.7, 0.5, 0.05, 43), 0.05, 2},
                  {"torus", std::move(torus), torus_sigma, 0}};
  for (Case& c : cases) {
    SCOPED_TRACE(c.name);
    c.cloud.normals.clear();
    StatusOr<QuadrangulateResult> r = quadrangulate(c.cloud, QuadrangulateOptions());
    ASSERT_TRUE(r.is_ok()) << r.status().to_string();
    const TopologyReport& t = r->diagnostics.quad_metrics.topology;
    EXPECT_TRUE(t.manifold() && t.closed()) << describe_result(*r);
    EXPECT_EQ(t.components, 1) << describe_result(*r);
    EXPECT_EQ(t.euler, c.chi) << describe_result(*r);
    EXPECT_GE(t.faces, 24) << describe_result(*r);
    const std::map<std::string, double>& counts = r->diagnostics.counts;
    EXPECT_NEAR(counts.at("noise_sigma_estimate") / c.sigma, 1.0, 0.25) << counts.at("noise_sigma_estimate");
    ASSERT_TRUE(counts.count("noise_sample_points")) << describe_result(*r);
    EXPECT_LT(counts.at("noise_sample_points"), 0.5 * static_cast<double>(c.cloud.size()));
  }
}

TEST(TopologyGuard, NoiseEstimateDoesNotTakeCurvatureForNoise) {
  // A small clean sphere sampled sparsely: its neighbourhoods are curved caps. The estimate must
  // stay far below the spacing (noise of one spacing measures about 0.7 spacings).
  for (int n : {1500, 3000}) {
    PointCloud cloud = testing::sample_sphere(n, 0.5, 13);
    cloud.normals.clear();
    QuadrangulateOptions options;
    options.target_faces = 200;
    StatusOr<QuadrangulateResult> r = quadrangulate(cloud, options);
    ASSERT_TRUE(r.is_ok()) << r.status().to_string();
    const double sigma = r->diagnostics.counts.at("noise_sigma_estimate");
    const double spacing = r->diagnostics.counts.at("point_spacing_median");
    EXPECT_LT(sigma, 0.1 * spacing) << "n " << n << ": sigma " << sigma << ", spacing " << spacing;
    const TopologyReport& t = r->diagnostics.quad_metrics.topology;
    EXPECT_TRUE(t.closed() && t.manifold() && t.components == 1 && t.euler == 2) << describe_result(*r);
  }
}

TEST(TopologyGuard, UniformSizeKeepsTheAskedEdgeAndWarns) {
  PointCloud cloud = testing::sample_pretzel(24000, 3, 0.06, 5);
  cloud.normals.clear();
  QuadrangulateOptions options;
  options.target_faces = 300;
  options.uniform_size = true;
  StatusOr<QuadrangulateResult> r = quadrangulate(cloud, options);
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  EXPECT_EQ(r->diagnostics.counts.at("topology_attempts"), 1);
  const TopologyReport& t = r->diagnostics.quad_metrics.topology;
  const bool matches = t.manifold() && t.euler == -4 && t.boundary_loops == 0 && t.components == 1;
  EXPECT_EQ(r->diagnostics.counts.count("topology_mismatch") == 1, !matches) << describe_result(*r);
}

// A thin slab's surface as a reference surrogate would give it (spacing 1): a square sheet facing
// down at z = 0 and one facing up at z = 0.8 (closer than a spacing), joined by a fold along x = N
// (normals turning with it), open along its other three sides: a disk. `bridged` adds a tube of
// faces straight across the gap through a square hole in each sheet, as a surrogate does where the
// sampling cannot tell the sheets apart: one handle more, of faces across their vertices' normals.
// `fragment`: the tube's middle third faces its axis (normals across the gap, as where a curl's two
// sides meet), so that without the bridges it is a piece apart. `N`: the sheets' size in spacings.
SurrogateMesh thin_slab(bool bridged, bool fragment = false, int N = 12) {
  constexpr int kFold = 4;
  constexpr double gap = 0.8;
  SurrogateMesh s;
  auto vertex = [&](const Vec3& p, const Vec3& n) {
    s.mesh.vertices.push_back(p);
    s.normals.push_back(n);
    return static_cast<int32_t>(s.mesh.vertices.size() - 1);
  };
  // Counter-clockwise seen from the side `out` points to (default: the vertices' normals).
  auto triangle = [&](int32_t a, int32_t b, int32_t c, Vec3 out = Vec3::Zero()) {
    const Vec3 n = (s.mesh.vertices[b] - s.mesh.vertices[a]).cross(s.mesh.vertices[c] - s.mesh.vertices[a]);
    if (out == Vec3::Zero()) out = s.normals[a] + s.normals[b] + s.normals[c];
    if (n.dot(out) < 0) std::swap(b, c);
    s.mesh.add_face({a, b, c});
  };
  // Columns of vertices along y: the lower sheet's x = 0..N, the fold, the upper sheet's x = N..0.
  std::vector<std::vector<int32_t>> column;
  auto add_column = [&](double x, double z, const Vec3& n) {
    column.emplace_back();
    for (int j = 0; j <= N; ++j) column.back().push_back(vertex(Vec3(x, j, z), n));
  };
  for (int i = 0; i <= N; ++i) add_column(i, 0, Vec3(0, 0, -1));
  for (int k = 1; k < kFold; ++k) {
    const double phi = -M_PI / 2 + M_PI * k / kFold;
    add_column(N + gap / 2 * std::cos(phi), gap / 2 + gap / 2 * std::sin(phi), Vec3(std::cos(phi), 0, std::sin(phi)));
  }
  for (int i = N; i >= 0; --i) add_column(i, gap, Vec3(0, 0, 1));
  const int lower_hole = 4, upper_hole = static_cast<int>(column.size()) - 1 - 6;  // columns 4-6 and their twins
  for (std::size_t c = 0; c + 1 < column.size(); ++c) {
    for (int j = 0; j < N; ++j) {
      const bool in_hole = bridged && j >= 4 && j < 6 &&
                           ((static_cast<int>(c) >= lower_hole && static_cast<int>(c) < lower_hole + 2) ||
                            (static_cast<int>(c) >= upper_hole && static_cast<int>(c) < upper_hole + 2));
      if (in_hole) continue;
      triangle(column[c][j], column[c + 1][j], column[c + 1][j + 1]);
      triangle(column[c][j], column[c + 1][j + 1], column[c][j + 1]);
    }
  }
  if (bridged) {
    // The rings around the two holes (lower sheet's x = 4..6, upper's the same x), joined straight across.
    std::vector<std::pair<int, int>> ring;  // (x offset, y) around the square
    for (int a = 0; a < 2; ++a) ring.push_back({a, 4});
    for (int a = 0; a < 2; ++a) ring.push_back({2, 4 + a});
    for (int a = 0; a < 2; ++a) ring.push_back({2 - a, 6});
    for (int a = 0; a < 2; ++a) ring.push_back({0, 6 - a});
    // The tube's rings from the lower sheet up: the holes' own, and with `fragment` two between them
    // at a third and two thirds of the gap whose normals point to the axis (x = 5, y = 5).
    std::vector<std::vector<int32_t>> rings(2);
    for (const auto& [dx, y] : ring) {
      rings[0].push_back(column[lower_hole + dx][y]);
      rings[1].push_back(column[upper_hole + 2 - dx][y]);
    }
    for (int m = fragment ? 2 : 0; m >= 1; --m) {
      std::vector<int32_t> middle;
      for (int32_t v : rings[0]) {
        const Vec3 p(s.mesh.vertices[v].x(), s.mesh.vertices[v].y(), gap * m / 3);
        middle.push_back(vertex(p, (Vec3(5, 5, p.z()) - p).normalized()));
      }
      rings.insert(rings.begin() + 1, middle);
    }
    for (std::size_t k = 0; k + 1 < rings.size(); ++k) {
      for (std::size_t r = 0; r < ring.size(); ++r) {
        const std::size_t q = (r + 1) % ring.size();
        const int32_t a0 = rings[k][r], a1 = rings[k][q], b0 = rings[k + 1][r], b1 = rings[k + 1][q];
        // The tunnel's side faces its axis: the outside of the slab.
        const Vec3 axis(5, 5, s.mesh.vertices[a0].z());
        triangle(a0, a1, b1, axis - s.mesh.vertices[a0]);
        triangle(a0, b1, b0, axis - s.mesh.vertices[a0]);
      }
    }
  }
  return s;
}

TopologyReport report(int euler, int loops, int components) {
  TopologyReport t;
  t.euler = euler;
  t.boundary_loops = loops;
  t.components = components;
  return t;
}

TEST(TopologyGuard, BridgesAcrossAGapTheSamplingCannotResolveAreNoHandles) {
  const CloudTopology plain = topology_of(thin_slab(false), 1.0);
  EXPECT_EQ(plain.euler, 1);
  EXPECT_EQ(plain.boundary_loops, 1);
  EXPECT_EQ(plain.components, 1);
  EXPECT_EQ(plain.bridge_faces, 0);  // the fold's faces follow its normals

  const CloudTopology bridged = topology_of(thin_slab(true), 1.0);
  EXPECT_EQ(bridged.euler, -1) << describe(bridged);  // a disk with one handle
  EXPECT_EQ(bridged.boundary_loops, 1);
  EXPECT_EQ(bridged.components, 1);
  EXPECT_EQ(bridged.bridge_faces, 16);
  EXPECT_EQ(bridged.euler_unbridged, 1) << describe(bridged);  // the two holes left are short: filled
  EXPECT_EQ(bridged.boundary_loops_unbridged, 1);
  EXPECT_EQ(bridged.components_unbridged, 1);
  // A mesh may read the gap either way; not with a handle more, nor in two pieces.
  EXPECT_TRUE(topology_matches(report(1, 1, 1), bridged));
  EXPECT_TRUE(topology_matches(report(-1, 1, 1), bridged));
  EXPECT_TRUE(topology_matches(report(0, 2, 1), bridged));  // genus 0: a hole more is the clean-up's
  EXPECT_FALSE(topology_matches(report(-3, 1, 1), bridged));
  EXPECT_FALSE(topology_matches(report(2, 2, 2), bridged));
  EXPECT_FALSE(topology_matches(report(-1, 1, 1), plain));
}

// Removing the bridges may cut off a fragment (camelhead in random orders of its points: the fine
// reference read chi -5 to -1 with its bridges, chi 3 or 5 in 2 or 3 pieces without them, the extra
// pieces 0.06-0.19% of its vertices): the unbridged reading, its genus summed over its pieces, is a
// reading when asked for (`fragments`) and those pieces are fragments (kMaxBridgeFragmentShare), not
// when they are a part.
TEST(TopologyGuard, FragmentsTheBridgesAloneJoinedLeaveTheUnbridgedReading) {
  const CloudTopology large = topology_of(thin_slab(true, true, 40), 1.0);
  EXPECT_EQ(large.euler, -1) << describe(large);  // a disk with one handle
  EXPECT_EQ(large.boundary_loops, 1);
  EXPECT_EQ(large.components, 1);
  EXPECT_EQ(large.bridge_faces, 32);  // the tube's lower and upper thirds
  // Without them: the disk and the tube's middle third, its two short loops filled (a sphere).
  EXPECT_EQ(large.euler_unbridged, 3);
  EXPECT_EQ(large.boundary_loops_unbridged, 1);
  EXPECT_EQ(large.components_unbridged, 2);
  EXPECT_GT(large.unbridged_fragment_share, 0);
  EXPECT_LE(large.unbridged_fragment_share, kMaxBridgeFragmentShare);
  EXPECT_TRUE(topology_matches(report(1, 1, 1), large, true));  // the disk it is
  EXPECT_FALSE(topology_matches(report(1, 1, 1), large));       // not unless asked
  EXPECT_TRUE(topology_matches(report(-1, 1, 1), large, true));  // the bridged reading
  EXPECT_FALSE(topology_matches(report(3, 1, 2), large, true));  // the fragment is no piece of the cloud
  EXPECT_FALSE(topology_matches(report(-3, 1, 1), large, true));
  // On the small slab the same 16 vertices are 4% of the reference's: a part, not a fragment.
  const CloudTopology small = topology_of(thin_slab(true, true), 1.0);
  EXPECT_EQ(small.components_unbridged, 2) << describe(small);
  EXPECT_GT(small.unbridged_fragment_share, kMaxBridgeFragmentShare);
  EXPECT_FALSE(topology_matches(report(1, 1, 1), small, true));
  EXPECT_TRUE(topology_matches(report(-1, 1, 1), small, true));
}

// camelhead's curled ear (1.6 point spacings thick) is bridged into two handles in both references;
// without the bridges the reference is the disk it is, and the mesh has its one loop (the open base).
// The reference of an oriented cloud (exact normals) at `spacing`, as estimate_cloud_topology gives it.
CloudTopology reference_of(const PointCloud& cloud, double spacing) {
  StatusOr<KnnIndex> index = KnnIndex::build(cloud.positions);
  EXPECT_TRUE(index.is_ok()) << index.status().to_string();
  SurrogateOptions options;
  options.spacing = spacing;
  StatusOr<CloudTopology> t = estimate_cloud_topology(cloud, *index, options);
  EXPECT_TRUE(t.is_ok()) << t.status().to_string();
  return t.is_ok() ? *t : CloudTopology();
}

// A unit sphere's points without those within `hole_radius` (geodesic) of its north pole.
PointCloud holed_sphere(int n, double hole_radius, uint64_t seed) {
  const PointCloud sphere = testing::sample_sphere(n, 1.0, seed);
  PointCloud out;
  for (std::size_t i = 0; i < sphere.size(); ++i) {
    if (std::acos(std::clamp(sphere.positions[i].z(), -1.0, 1.0)) < hole_radius) continue;
    out.positions.push_back(sphere.positions[i]);
    out.normals.push_back(sphere.normals[i]);
  }
  return out;
}

// The open ends of a tube are its boundaries at every density. The one-sided probe around a loop's
// vertices reached 32 nearest points: on a dense cloud (the reference spacing many point spacings,
// as at 3M points) those span under a spacing, see a full disk around a vertex a spacing inside the
// rim, and a real end was counted as a gap (150k points here: chi 1, 1 loop). Likewise a hole of
// 6 spacings in a sphere (200k points: filled).
TEST(TopologyGuard, RimsOfDenseCloudsStayBoundaries) {
  for (int n : {20000, 150000}) {  // reference spacing about 3 and 8 point spacings
    SCOPED_TRACE("cylinder of " + std::to_string(n) + " points");
    const CloudTopology t = reference_of(testing::sample_cylinder(n, 0.5, 1.0, 3), 0.03);
    EXPECT_EQ(t.boundary_loops, 2) << describe(t);
    EXPECT_EQ(t.euler, 0) << describe(t);
    EXPECT_EQ(t.components, 1) << describe(t);
  }
  for (int n : {30000, 200000}) {
    SCOPED_TRACE("sphere of " + std::to_string(n) + " points, a hole of 6 spacings");
    const CloudTopology t = reference_of(holed_sphere(n, 6 * 0.05, 5), 0.05);
    EXPECT_EQ(t.boundary_loops, 1) << describe(t);
    EXPECT_EQ(t.euler, 1) << describe(t);
  }
}

// The reference of two unit spheres touching at a point, from exact outward normals: each piece faces
// out of its solid. With one sphere's normals inward, as the orientation left them on the cloud of
// TouchingSpheresAreTwoSpheresFusedOrRefused, the contact joins the two into one piece that faces
// out of its solid on one sphere and into it on the other: no reading (bounds_solids).
TEST(TopologyGuard, ReferenceWhoseOrientationCrossesBetweenSheetsBoundsNoSolid) {
  for (const bool inward : {false, true}) {
    SCOPED_TRACE(inward ? "one sphere's normals inward" : "outward normals");
    PointCloud cloud;
    for (int s = 0; s < 2; ++s) {
      const PointCloud sphere = testing::sample_sphere(10000, 1.0, 19 + s);
      for (std::size_t i = 0; i < sphere.size(); ++i) {
        cloud.positions.push_back(sphere.positions[i] + Vec3(s == 0 ? -1.0 : 1.0, 0, 0));
        cloud.normals.push_back(inward && s == 0 ? Vec3(-sphere.normals[i]) : sphere.normals[i]);
      }
    }
    const CloudTopology t = reference_of(cloud, 0.08);
    EXPECT_EQ(bounds_solids(t), !inward) << describe(t) << ", crossed facing " << t.crossed_facing;
  }
}

// A hole 8 point spacings across (radius 4) in a sphere of 8000 points: its loop in the reference is
// under kShortLoopSpacings (about 11 reference spacings at 1000 quads), and the length alone counted it
// as a gap of the sampling: the mesh came out closed with exit 0 (chi 2 for 1, bench/sweep_unseen.py
// sphere_hole_r0.1). The disc it bounds is empty over 3 point spacings (kEmptyDiscSpacings): a hole.
TEST(TopologyGuard, SmallHoleAroundAnEmptyDiscStaysOpen) {
  constexpr int kPoints = 8000;
  const double point_spacing = std::sqrt(4 * 3.14159265358979323846 / kPoints);
  const PointCloud cloud = holed_sphere(kPoints, 4 * point_spacing, 1);
  QuadrangulateOptions options;
  options.target_faces = 1000;
  StatusOr<QuadrangulateResult> r = quadrangulate(cloud, options);
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  expect_surface(*r, {1, 1, 1});
  EXPECT_EQ(r->diagnostics.counts.at("cloud_boundary_loops"), 1);
  EXPECT_GT(r->diagnostics.counts.at("cloud_topology_spacing") * kShortLoopSpacings,
            2 * 3.14159265358979323846 * 4 * point_spacing)
      << "the hole's loop is no longer short: the test does not reach the rule";
}

// The cloud meshes at `faces` quads as a tube open at both ends (chi 0, 2 loops, 1 component).
void expect_open_tube(const PointCloud& cloud, int faces = 1000) {
  QuadrangulateOptions options;
  options.target_faces = faces;
  StatusOr<QuadrangulateResult> r = quadrangulate(cloud, options);
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  expect_surface(*r, {1, 2, 0});
}

// A tube 0.05 in radius and 5 long (10000 points, 26 point spacings around, 2 reference spacings in
// radius at 1000 quads) keeps both open ends. Its rim loops in the reference go in and out by 1.1-1.3
// reference spacings (missing rim triangles), and the inner vertices of such a notch see the cloud on
// both sides within the one-sided probe: half of a loop's vertices read centred, the loop counted as a
// gap and the mesh's end was capped (chi 1, 1 loop; bench/sweep_unseen.py tube_thin_r0.05). A centred
// vertex between two one-sided loop neighbours now reads at their midpoint (one_sided_loop). Seeds 5
// and 6 were capped on main (of seeds 1-16, 5 were); no normals, as from a scan.
TEST(TopologyGuard, ThinTubeKeepsBothEndsOpen) {
  for (uint64_t seed : {5, 6}) {
    SCOPED_TRACE("seed " + std::to_string(seed));
    PointCloud cloud = testing::sample_cylinder(10000, 0.05, 5.0, seed);
    cloud.normals.clear();
    expect_open_tube(cloud);
  }
}

// The same radius, 10 long, 20000 points: the reference reads both rims, but the quad mesh's end loop,
// 4-6 edges around, lies more than one target edge from the surrogate's rim in places and the
// clean-up capped it (kBoundaryMatchInEdges, 1 then, now 1.5). These three were capped (of 24 seeds:
// 4 at 1000 quads, now 3; 13 at 500, now 11: the rest is the loop reading, not met).
TEST(TopologyGuard, ThinTubeEndLoopNotCappedByTheCleanUp) {
  for (const auto& [faces, seed] : std::vector<std::pair<int, uint64_t>>{{1000, 14}, {500, 5}, {500, 16}}) {
    SCOPED_TRACE("seed " + std::to_string(seed) + " at " + std::to_string(faces) + " quads");
    PointCloud cloud = testing::sample_cylinder(20000, 0.05, 10.0, seed);
    cloud.normals.clear();
    expect_open_tube(cloud, faces);
  }
}

// A flat annulus of radii 0.9 and 1.0, 5000 points uniform by area (no normals): at 500 quads its band is
// 2.7 edges across and the mesh came out torn across it (chi 1, 1 loop for chi 0, 2 loops, the genus kept;
// seeds 2, 3 and 6 of 1-8, and sweep3's narrow annulus at 5000 points). Both rims are real loops of the
// reference; the torn mesh's one loop runs along both (match_boundary_loops): meshed finer, or refused
// where no finer edge is allowed.
TEST(TopologyGuard, NarrowAnnulusIsNotTornAcrossItsBand) {
  for (uint64_t seed : {2, 3}) {
    SCOPED_TRACE("seed " + std::to_string(seed));
    std::mt19937_64 rng(seed);
    std::uniform_real_distribution<double> u01(0.0, 1.0);
    PointCloud cloud;
    for (int i = 0; i < 5000; ++i) {
      const double phi = 2 * 3.14159265358979323846 * u01(rng);
      const double r = std::sqrt(0.81 + u01(rng) * 0.19);
      cloud.positions.push_back(Vec3(r * std::cos(phi), r * std::sin(phi), 0.0));
    }
    QuadrangulateOptions options;
    options.target_faces = 500;
    StatusOr<QuadrangulateResult> r = quadrangulate(cloud, options);
    if (!r.is_ok()) {
      EXPECT_EQ(r.status().code(), StatusCode::kDegenerateInput) << r.status().to_string();
      EXPECT_NE(r.status().message().find("torn across"), std::string::npos) << r.status().to_string();
      continue;
    }
    expect_surface(*r, {1, 2, 0});
  }
}

// Outliers uniform in the bounding box of a tube (2% here): where some lie near a rim the reference
// takes them in and its rim loop detours through them; the outliers read as another sheet (their
// nearest points lie on the tube, off their plane), the loop counted as a gap and the rim was capped
// (bench/sweep_unseen.py tube_out1, 1%: chi 1, 1 loop). Loop vertices on an isolated cloud point
// (kIsolatedPoints) do not vote. These two clouds were capped on main (5 of 120 such runs were).
TEST(TopologyGuard, OutliersAtARimDoNotCapIt) {
  for (uint64_t seed : {46, 49}) {
    SCOPED_TRACE("seed " + std::to_string(seed));
    PointCloud cloud = testing::sample_cylinder(20000, 0.5, 4.0, seed % 6);
    cloud.normals.clear();
    std::mt19937_64 rng(seed + 100);
    std::uniform_real_distribution<double> u(-1.0, 1.0);
    for (int i = 0; i < 400; ++i) cloud.positions.push_back(Vec3(0.5 * u(rng), 0.5 * u(rng), 2.0 * u(rng)));
    expect_open_tube(cloud);
  }
}

// ... and a gap of the surrogate where the cloud has points (its faces removed over 3 spacings around
// the pole of a fully sampled sphere: a loop of about 19 spacings, longer than kShortLoopSpacings) is
// still counted as filled at both densities: the cloud is no rim there.
TEST(TopologyGuard, SurrogateGapsOverACoveredCloudAreFilledAtEveryDensity) {
  constexpr double kSpacing = 0.05;
  for (int n : {30000, 200000}) {
    SCOPED_TRACE("sphere of " + std::to_string(n) + " points");
    const PointCloud cloud = testing::sample_sphere(n, 1.0, 7);
    StatusOr<KnnIndex> index = KnnIndex::build(cloud.positions);
    ASSERT_TRUE(index.is_ok()) << index.status().to_string();
    SubsampleOptions sub;
    sub.spacing = kSpacing;
    StatusOr<std::vector<int32_t>> samples = subsample_poisson(cloud, sub);
    ASSERT_TRUE(samples.is_ok()) << samples.status().to_string();
    SurrogateOptions options;
    options.spacing = kSpacing;
    StatusOr<SurrogateMesh> full = build_surrogate_mesh(cloud, *index, *samples, options);
    ASSERT_TRUE(full.is_ok()) << full.status().to_string();
    ASSERT_EQ(topology_of(*full, kSpacing, &*index).euler, 2);
    SurrogateMesh gap;
    gap.mesh.vertices = full->mesh.vertices;
    gap.normals = full->normals;
    int removed = 0;
    for (std::size_t f = 0; f < full->mesh.face_count(); ++f) {
      const auto face = full->mesh.face(f);
      Vec3 c = Vec3::Zero();
      for (int32_t v : face) c += full->mesh.vertices[v];
      c /= static_cast<double>(face.size());
      if (std::acos(std::clamp(c.normalized().z(), -1.0, 1.0)) < 3 * kSpacing) {
        ++removed;
      } else {
        gap.mesh.add_face(face);
      }
    }
    ASSERT_GT(removed, 20);
    const CloudTopology alone = topology_of(gap, kSpacing);  // no cloud to look at: a long loop, real
    EXPECT_EQ(alone.boundary_loops, 1) << describe(alone);
    const CloudTopology t = topology_of(gap, kSpacing, &*index);
    EXPECT_EQ(t.boundary_loops, 0) << describe(t);
    EXPECT_EQ(t.short_loops, 1) << describe(t);
    EXPECT_EQ(t.euler, 2) << describe(t);
  }
}

TEST(TopologyGuard, CamelheadMeshesWithItsOneLoop) {
  const std::string path = std::string(QUADCLOUD_SHARED_DATA) + "/camelhead/derived/camelhead_30k.ply";
  if (!std::filesystem::exists(path)) GTEST_SKIP() << "no benchmark data at " << path;
  StatusOr<LoadedCloud> loaded = read_point_cloud_file(path);
  ASSERT_TRUE(loaded.is_ok()) << loaded.status().to_string();
  StatusOr<QuadrangulateResult> r = quadrangulate(loaded->cloud, QuadrangulateOptions());
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  expect_surface(*r, {1, 1, 1});
  EXPECT_EQ(r->diagnostics.counts.at("cloud_euler_unbridged"), 1);
}

// `cloud` meshed at `faces` quads with graded refinement (first) and without it (second).
std::pair<StatusOr<QuadrangulateResult>, StatusOr<QuadrangulateResult>> mesh_graded_and_uniform(const PointCloud& cloud,
                                                                                               int faces) {
  QuadrangulateOptions options;
  options.target_faces = faces;
  StatusOr<QuadrangulateResult> graded = quadrangulate(cloud, options);
  options.graded_refinement = false;
  return {std::move(graded), quadrangulate(cloud, options)};
}

// The graded refinement: where the guard has to mesh finer, only the thin parts get the finer edge.
// The pretzel at 300 quads keeps its 3 handles only at an edge 0.7^3 of the asked one (about 2400
// faces at that edge everywhere); the size field keeps them with about a quarter of that.
TEST(TopologyGuard, GradedRefinementKeepsTheHandlesWithFewerFaces) {
  PointCloud cloud = testing::sample_pretzel(24000, 3, 0.06, 5);
  cloud.normals.clear();
  auto [graded, uniform] = mesh_graded_and_uniform(cloud, 300);
  ASSERT_TRUE(graded.is_ok()) << graded.status().to_string();
  ASSERT_TRUE(uniform.is_ok()) << uniform.status().to_string();
  const SurfaceTopology want = testing::pretzel_topology(3);
  for (const QuadrangulateResult* r : {&*graded, &*uniform}) {
    expect_surface(*r, want);
    EXPECT_GT(r->diagnostics.counts.at("topology_attempts"), 1) << describe_result(*r);
  }
  const int graded_faces = graded->diagnostics.quad_metrics.topology.faces;
  const int uniform_faces = uniform->diagnostics.quad_metrics.topology.faces;
  EXPECT_LE(graded_faces, 1000) << describe_result(*graded);
  EXPECT_GT(uniform_faces, 1000) << describe_result(*uniform);
  EXPECT_EQ(graded->diagnostics.counts.at("graded_faces_uniform"), uniform_faces);
  EXPECT_EQ(graded->diagnostics.counts.at("graded_thin_regions"), 3) << describe_result(*graded);
  EXPECT_GT(graded->diagnostics.counts.at("graded_faces_fine"), 0);
  EXPECT_LT(graded->diagnostics.counts.at("graded_size_min"), graded->diagnostics.counts.at("graded_size_max"));
  EXPECT_EQ(uniform->diagnostics.counts.count("graded_faces_fine"), 0);
  bool said = false;
  for (const std::string& w : graded->diagnostics.warnings) said |= w.find("meshed finer near 3 thin parts") == 0;
  EXPECT_TRUE(said) << describe_result(*graded);
}

// When the graded run loses the topology the guard returns the uniform refined result, as without
// graded refinement (the holey plate of seed 7 at 500 quads: its graded run kept 15 of the 16 holes).
TEST(TopologyGuard, GradedRefinementFallsBackToTheUniformResult) {
  PointCloud cloud = testing::sample_holey_plate(24000, 1.0, 0.1, 4, 0.025, 0.04, 7);
  cloud.normals.clear();
  auto [graded, uniform] = mesh_graded_and_uniform(cloud, 500);
  ASSERT_TRUE(graded.is_ok()) << graded.status().to_string();
  ASSERT_TRUE(uniform.is_ok()) << uniform.status().to_string();
  const SurfaceTopology want = testing::holey_plate_topology(4);
  for (const QuadrangulateResult* r : {&*graded, &*uniform}) expect_surface(*r, want);
  ASSERT_EQ(graded->diagnostics.counts.count("graded_rejected"), 1) << describe_result(*graded);
  EXPECT_EQ(graded->quads.vertices, uniform->quads.vertices);
  EXPECT_EQ(graded->quads.face_indices, uniform->quads.face_indices);
  bool said = false;
  for (const std::string& w : graded->diagnostics.warnings) said |= w.find("did not keep the topology") != std::string::npos;
  EXPECT_TRUE(said) << describe_result(*graded);
}

// A 20 x 20 grid at z = 0 facing up, and a 6 x 20 one at z = 1 above its x <= 5 part facing down: a
// gap of 1 there, nothing across beyond x = 6. The size is half the gap over the gap, grows by the
// gradation per unit distance away from it, up to the largest edge.
TEST(SizeField, HalfTheGapWhereThinGradedElsewhere) {
  Mesh mesh;
  std::vector<Vec3> normals;
  auto grid = [&](int nx, double z, const Vec3& n) {
    const int32_t first = static_cast<int32_t>(mesh.vertices.size());
    for (int i = 0; i < nx; ++i) {
      for (int j = 0; j < 20; ++j) {
        mesh.vertices.push_back(Vec3(i, j, z));
        normals.push_back(n);
      }
    }
    auto at = [&](int i, int j) { return first + i * 20 + j; };
    for (int i = 0; i + 1 < nx; ++i) {
      for (int j = 0; j + 1 < 20; ++j) {
        mesh.add_face({at(i, j), at(i + 1, j), at(i + 1, j + 1)});
        mesh.add_face({at(i, j), at(i + 1, j + 1), at(i, j + 1)});
      }
    }
  };
  grid(20, 0, Vec3(0, 0, 1));
  grid(6, 1, Vec3(0, 0, -1));
  SizeFieldOptions options;
  options.min_edge = 0.25;
  options.max_edge = 4;
  options.gradation = 0.5;
  options.exclude = 0.5;
  StatusOr<SizeField> field = compute_size_field(mesh, normals, options, nullptr);
  ASSERT_TRUE(field.is_ok()) << field.status().to_string();
  auto size = [&](int i, int j) { return field->vertex_size[i * 20 + j]; };
  EXPECT_NEAR(size(0, 10), 0.5, 1e-9);
  EXPECT_NEAR(size(5, 3), 0.5, 1e-9);
  // The next column, x = 6, sees the upper sheet's last one at 45 degrees off its normal, sqrt 2 away;
  // beyond it nothing lies across, and the size grows by the gradation per edge.
  EXPECT_NEAR(size(6, 10), std::sqrt(2.0) / 2, 1e-9);
  EXPECT_NEAR(size(8, 10), std::sqrt(2.0) / 2 + 0.5 * 2, 1e-9);
  EXPECT_NEAR(size(19, 10), 4.0, 1e-9);            // capped
  EXPECT_NEAR(field->vertex_size[400], 0.5, 1e-9);  // the upper sheet
  EXPECT_EQ(field->thin_regions, 2);                // the gap's two sides, not joined by an edge
  EXPECT_EQ(field->vertices_fine, 0);               // nothing at min_edge
  EXPECT_EQ(field->vertices_thin, 2 * 6 * 20 + 20);
  EXPECT_NEAR(field->min_size, 0.5, 1e-9);
  EXPECT_NEAR(field->max_size, 4.0, 1e-9);
  // Graded: along every edge the size changes by at most the gradation times its length.
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    const auto face = mesh.face(f);
    for (int k = 0; k < 3; ++k) {
      const int32_t a = face[k], b = face[(k + 1) % 3];
      EXPECT_LE(std::abs(field->vertex_size[a] - field->vertex_size[b]),
                0.5 * (mesh.vertices[a] - mesh.vertices[b]).norm() + 1e-9);
    }
  }
  const std::vector<double> scale = size_face_scale(mesh, *field, 0.25);
  ASSERT_EQ(scale.size(), mesh.face_count());
  EXPECT_NEAR(scale[0], 2.0, 1e-9);  // the first triangle lies in the gap: 0.5 / 0.25
  // A larger min_edge clamps; bad options are refused.
  options.min_edge = 1;
  field = compute_size_field(mesh, normals, options, nullptr);
  ASSERT_TRUE(field.is_ok());
  EXPECT_NEAR(field->vertex_size[0], 1.0, 1e-9);
  EXPECT_EQ(field->vertices_fine, 2 * 6 * 20 + 20);
  options.max_edge = 0.5;
  EXPECT_EQ(compute_size_field(mesh, normals, options, nullptr).status().code(), StatusCode::kInvalidArgument);
  normals.pop_back();
  options.max_edge = 4;
  EXPECT_EQ(compute_size_field(mesh, normals, options, nullptr).status().code(), StatusCode::kInvalidArgument);
}

TEST(RelaxQuads, ImprovesAnglesKeepsValencesAndStaysFlipFree) {
  // A regular grid on the unit sphere's octant-free band would be square already: shear a flat grid,
  // relax it on the plane's cloud, and the angles go toward 90 degrees.
  PointCloud plane = testing::sample_plane(20000, 2.0, 2.0, 17);
  StatusOr<KnnIndex> index = KnnIndex::build(plane.positions);
  ASSERT_TRUE(index.is_ok());
  Mesh mesh;
  const int n = 16;
  for (int j = 0; j <= n; ++j) {
    for (int i = 0; i <= n; ++i) {
      const double x = -0.8 + 1.6 * i / n, y = -0.8 + 1.6 * j / n;
      const double jitter = (i > 0 && i < n && j > 0 && j < n) ? 0.03 * std::sin(7.0 * i + 3.0 * j) : 0.0;
      mesh.vertices.push_back(Vec3(x + 0.3 * y * 0.1 + jitter, y - jitter, 0));
    }
  }
  for (int j = 0; j < n; ++j) {
    for (int i = 0; i < n; ++i) {
      const int32_t a = j * (n + 1) + i;
      mesh.add_face({a, a + 1, a + n + 2, a + n + 1});
    }
  }
  const MeshMetrics before = compute_metrics(mesh);
  RelaxQuadsOptions options;
  RelaxQuadsReport report;
  ASSERT_TRUE(relax_quads(mesh, *index, options, &report).is_ok());
  const MeshMetrics after = compute_metrics(mesh);
  EXPECT_LT(after.angle_rms_deviation_deg, 0.5 * before.angle_rms_deviation_deg)
      << before.angle_rms_deviation_deg << " -> " << after.angle_rms_deviation_deg;
  EXPECT_EQ(after.irregular_vertices, before.irregular_vertices);
  EXPECT_GT(after.scaled_jacobian_min, 0.0);
  EXPECT_NEAR(report.angle_rms_after_deg, after.angle_rms_deviation_deg, 0.5);
  for (const Vec3& p : mesh.vertices) EXPECT_NEAR(p.z(), 0.0, 1e-9);
}


TEST(RelaxQuads, RoundsPastSixOnlyWhileEachGainsOnePercent) {
  // A flat 8 x 8 grid sheared by one long wave (its distortion spread over the whole grid, as a
  // sphere's is away from its eight irregular vertices) still gains more than 1% a round after six
  // rounds: it gets more, and comes out far squarer than after six. On a 24 x 24 grid the same
  // wave relaxes by under 1% a round (the rounds are local): it stops at six.
  PointCloud plane = testing::sample_plane(20000, 2.0, 2.0, 17);
  StatusOr<KnnIndex> index = KnnIndex::build(plane.positions);
  ASSERT_TRUE(index.is_ok());
  auto grid = [](double amplitude, int n) {
    Mesh mesh;
    for (int j = 0; j <= n; ++j) {
      for (int i = 0; i <= n; ++i) {
        const double x = -0.8 + 1.6 * i / n, y = -0.8 + 1.6 * j / n;
        const bool inside = i > 0 && i < n && j > 0 && j < n;
        const double pi = 3.14159265358979323846;
        const double wave = inside ? amplitude * std::sin(pi * i / n) * std::sin(pi * j / n) : 0;
        mesh.vertices.push_back(Vec3(x + wave, y, 0));
      }
    }
    for (int j = 0; j < n; ++j) {
      for (int i = 0; i < n; ++i) {
        const int32_t a = j * (n + 1) + i;
        mesh.add_face({a, a + 1, a + n + 2, a + n + 1});
      }
    }
    return mesh;
  };
  RelaxQuadsOptions six;
  six.extra_rounds = 0;
  Mesh fixed = grid(0.04, 8), open = grid(0.04, 8);
  RelaxQuadsReport fixed_report, open_report;
  ASSERT_TRUE(relax_quads(fixed, *index, six, &fixed_report).is_ok());
  ASSERT_TRUE(relax_quads(open, *index, RelaxQuadsOptions(), &open_report).is_ok());
  EXPECT_EQ(fixed_report.rounds, 6);
  EXPECT_GT(open_report.rounds, 6);
  EXPECT_LE(open_report.rounds, RelaxQuadsOptions().rounds + RelaxQuadsOptions().extra_rounds);
  EXPECT_LT(open_report.angle_rms_after_deg, 0.5 * fixed_report.angle_rms_after_deg)
      << fixed_report.angle_rms_after_deg << " after 6 rounds, " << open_report.angle_rms_after_deg << " after "
      << open_report.rounds;
  EXPECT_NEAR(compute_metrics(open).angle_rms_deviation_deg, open_report.angle_rms_after_deg, 1e-9);
  EXPECT_EQ(compute_metrics(open).irregular_vertices, compute_metrics(grid(0.04, 8)).irregular_vertices);
  EXPECT_GT(compute_metrics(open).scaled_jacobian_min, 0.0);
  Mesh slow = grid(0.02, 24);
  RelaxQuadsReport slow_report;
  ASSERT_TRUE(relax_quads(slow, *index, RelaxQuadsOptions(), &slow_report).is_ok());
  EXPECT_EQ(slow_report.rounds, 6);
  EXPECT_LT(slow_report.angle_rms_after_deg, slow_report.angle_rms_before_deg);
}

TEST(RelaxQuads, CreaseVerticesStayOnTheCubesEdges) {
  // A cube [-1, 1]^3 sampled by area, and a jittered n x n quad grid on each face (vertices on the
  // cube's surface, edge vertices jittered along their edge). The point-set surface rounds the edges,
  // so projecting an edge vertex would pull it off: crease vertices may only slide along the edge.
  PointCloud cloud;
  std::mt19937_64 rng(29);
  std::uniform_real_distribution<double> uni(-1.0, 1.0);
  std::uniform_int_distribution<int> side(0, 5);
  for (int k = 0; k < 60000; ++k) {
    const int s = side(rng), axis = s / 2;
    Vec3 p(uni(rng), uni(rng), uni(rng));
    p[axis] = s % 2 == 0 ? -1.0 : 1.0;
    cloud.positions.push_back(p);
  }
  StatusOr<KnnIndex> index = KnnIndex::build(cloud.positions);
  ASSERT_TRUE(index.is_ok());

  const int n = 8;
  Mesh mesh;
  std::map<std::array<int, 3>, int32_t> ids;
  auto vertex = [&](std::array<int, 3> g) {
    auto [it, fresh] = ids.try_emplace(g, static_cast<int32_t>(mesh.vertices.size()));
    if (fresh) {
      Vec3 p;
      int extremes = 0;
      for (int a = 0; a < 3; ++a) extremes += (g[a] == 0 || g[a] == n) ? 1 : 0;
      for (int a = 0; a < 3; ++a) {
        const bool free = g[a] != 0 && g[a] != n;
        // Face interiors jitter in both tangent directions, edges along the edge, corners not at all.
        const double jitter = free && extremes <= 2 ? 0.25 * std::sin(3.1 * g[0] + 1.7 * g[1] + 2.3 * g[2] + a) : 0.0;
        p[a] = -1.0 + 2.0 * (g[a] + jitter) / n;
      }
      mesh.vertices.push_back(p);
    }
    return it->second;
  };
  for (int axis = 0; axis < 3; ++axis) {
    const int b = (axis + 1) % 3, c = (axis + 2) % 3;  // e_b x e_c = e_axis
    for (int sign = 0; sign < 2; ++sign) {
      for (int i = 0; i < n; ++i) {
        for (int j = 0; j < n; ++j) {
          auto at = [&](int di, int dj) {
            std::array<int, 3> g{};
            g[axis] = sign == 1 ? n : 0;
            g[b] = i + di;
            g[c] = j + dj;
            return vertex(g);
          };
          if (sign == 1) mesh.add_face({at(0, 0), at(1, 0), at(1, 1), at(0, 1)});
          else mesh.add_face({at(0, 0), at(0, 1), at(1, 1), at(1, 0)});
        }
      }
    }
  }
  // Distance to the nearest of the cube's 12 edges, for a point near the cube.
  auto edge_distance = [](const Vec3& p) {
    double best = 1e9;
    for (int free = 0; free < 3; ++free) {
      const int a = (free + 1) % 3, b = (free + 2) % 3;
      for (double sa : {-1.0, 1.0}) {
        for (double sb : {-1.0, 1.0}) best = std::min(best, std::hypot(p[a] - sa, p[b] - sb));
      }
    }
    return best;
  };
  std::vector<int32_t> on_edge;
  for (std::size_t v = 0; v < mesh.vertices.size(); ++v) {
    if (edge_distance(mesh.vertices[v]) < 1e-12) on_edge.push_back(static_cast<int32_t>(v));
  }
  ASSERT_EQ(on_edge.size(), static_cast<std::size_t>(12 * (n - 1) + 8));
  const std::vector<Vec3> before_positions = mesh.vertices;

  RelaxQuadsOptions options;
  RelaxQuadsReport report;
  ASSERT_TRUE(relax_quads(mesh, *index, options, &report).is_ok());
  EXPECT_FALSE(report.reverted);
  EXPECT_LT(report.angle_rms_after_deg, report.angle_rms_before_deg);
  EXPECT_EQ(report.crease_vertices, 12 * (n - 1));
  EXPECT_EQ(report.corner_vertices, 8);
  double worst = 0, slid = 0;
  for (int32_t v : on_edge) {
    worst = std::max(worst, edge_distance(mesh.vertices[v]));
    slid = std::max(slid, (mesh.vertices[v] - before_positions[v]).norm());
  }
  const double h = 2.0 / n;
  EXPECT_LT(worst, 1e-3 * h) << "a crease vertex left the cube's edges";
  EXPECT_GT(slid, 0.02 * h) << "crease vertices should slide along the edge, not stay frozen";
  const MeshMetrics after = compute_metrics(mesh);
  EXPECT_GT(after.scaled_jacobian_min, 0.0);

  // Vertices of a filled hole are never taken for creases or corners: given as filled, the edges'
  // vertices are moved and projected like any other, off the edge lines onto the point-set surface
  // (rounded there), where the cloud fits their quads worse, so the last check puts each back where
  // it started: none slides along its edge as the crease vertices above did.
  std::vector<int32_t> edge_middles;
  for (int32_t v : on_edge) {
    const Vec3& p = before_positions[v];
    int extremes = 0;
    for (int a = 0; a < 3; ++a) extremes += std::abs(std::abs(p[a]) - 1) < 1e-12 ? 1 : 0;
    if (extremes == 2) edge_middles.push_back(v);
  }
  ASSERT_EQ(edge_middles.size(), static_cast<std::size_t>(12 * (n - 1)));
  Mesh filled = mesh;
  filled.vertices = before_positions;
  options.filled = edge_middles;
  ASSERT_TRUE(relax_quads(filled, *index, options, &report).is_ok());
  EXPECT_EQ(report.filled_vertices, 12 * (n - 1));
  EXPECT_EQ(report.crease_vertices, 0);
  EXPECT_EQ(report.corner_vertices, 8);
  double slid_along = 0;
  for (int32_t v : edge_middles) {
    if (edge_distance(filled.vertices[v]) < 1e-3 * h) {
      slid_along = std::max(slid_along, (filled.vertices[v] - before_positions[v]).norm());
    }
  }
  EXPECT_LT(slid_along, 1e-3 * h) << "a filled vertex was moved as a crease vertex";
  EXPECT_GE(report.moves_reverted, 12 * (n - 1));
}

TEST(RelaxQuads, HeightsFitTheCloudInsteadOfCuttingItsBends) {
  // A coarse quad grid with every vertex on a torus: its quads are chords, inside the surface
  // wherever it bends convexly. The last step moves the vertices along their normals toward the
  // least-squares fit of the cloud around them: the cloud's distance to the mesh drops.
  PointCloud cloud = testing::sample_torus(40000, 1.0, 0.4, 5);
  StatusOr<KnnIndex> index = KnnIndex::build(cloud.positions);
  ASSERT_TRUE(index.is_ok());
  const int nu = 24, nv = 12;
  Mesh mesh;
  mesh.vertices = testing::make_torus_mesh(nu, nv, 1.0, 0.4).vertices;
  auto id = [&](int i, int j) { return static_cast<int32_t>(((i + nu) % nu) * nv + (j + nv) % nv); };
  for (int i = 0; i < nu; ++i) {
    for (int j = 0; j < nv; ++j) mesh.add_face({id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1)});
  }
  const MeshMetrics before = compute_metrics(mesh, &cloud);
  RelaxQuadsReport report;
  ASSERT_TRUE(relax_quads(mesh, *index, RelaxQuadsOptions(), &report).is_ok());
  const MeshMetrics after = compute_metrics(mesh, &cloud);
  EXPECT_GT(report.heights_fitted, nu * nv / 2);
  ASSERT_TRUE(before.points_to_mesh_rms.has_value() && after.points_to_mesh_rms.has_value());
  EXPECT_LT(*after.points_to_mesh_rms, 0.95 * *before.points_to_mesh_rms)
      << *before.points_to_mesh_rms << " -> " << *after.points_to_mesh_rms;
  EXPECT_EQ(after.irregular_vertices, before.irregular_vertices);
  EXPECT_GT(after.scaled_jacobian_min, 0.0);
}

}  // namespace
}  // namespace quadcloud

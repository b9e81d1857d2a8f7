#include "quadcloud/engine/quadrangulate.h"

#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <random>
#include <functional>
#include <mutex>
#include <set>
#include <string>

#include "quadcloud/engine/metrics.h"
#include "support/shapes.h"

namespace quadcloud {
namespace {

std::string describe(const MeshMetrics& m) {
  const TopologyReport& t = m.topology;
  return "faces " + std::to_string(t.faces) + ", quads " + std::to_string(m.quad_fraction) + ", chi " +
         std::to_string(t.euler) + ", loops " + std::to_string(t.boundary_loops) + ", components " +
         std::to_string(t.components) + ", non-manifold e/v " + std::to_string(t.nonmanifold_edges) + "/" +
         std::to_string(t.nonmanifold_vertices) + ", irregular " + std::to_string(m.irregular_vertices) +
         ", angle rms " + std::to_string(m.angle_rms_deviation_deg) + ", SJ mean " +
         std::to_string(m.scaled_jacobian_mean);
}

QuadrangulateResult mesh_or_die(const PointCloud& cloud, const QuadrangulateOptions& options = {}) {
  StatusOr<QuadrangulateResult> r = quadrangulate(cloud, options);
  EXPECT_TRUE(r.is_ok()) << r.status().to_string();
  if (!r.is_ok()) return {};
  return std::move(r).value();
}

void expect_closed_manifold(const MeshMetrics& m, int chi) {
  const TopologyReport& t = m.topology;
  EXPECT_EQ(t.boundary_edges, 0) << describe(m);
  EXPECT_EQ(t.nonmanifold_edges, 0) << describe(m);
  EXPECT_EQ(t.nonmanifold_vertices, 0) << describe(m);
  EXPECT_EQ(t.degenerate_faces, 0) << describe(m);
  EXPECT_EQ(t.components, 1) << describe(m);
  EXPECT_TRUE(t.consistently_oriented) << describe(m);
  EXPECT_EQ(t.euler, chi) << describe(m);
}

TEST(Quadrangulate, SphereCloudGivesClosedGenusZeroQuadMesh) {
  PointCloud cloud = testing::sample_sphere(12000, 1.0, 11);
  cloud.normals.clear();
  QuadrangulateOptions options;
  options.target_faces = 800;
  QuadrangulateResult r = mesh_or_die(cloud, options);
  const MeshMetrics& q = r.diagnostics.quad_metrics;
  expect_closed_manifold(q, 2);
  EXPECT_EQ(q.valence_defect_sum, 8) << describe(q);
  EXPECT_GE(q.quad_fraction, 0.95) << describe(q);
  EXPECT_LT(q.angle_rms_deviation_deg, 10.0) << describe(q);
  EXPECT_GT(q.scaled_jacobian_mean, 0.9) << describe(q);
  ASSERT_TRUE(q.points_to_mesh_rms.has_value());
  EXPECT_LT(*q.points_to_mesh_rms, 0.002) << describe(q);
  // The requested size is met on average: faces within 25% of the target.
  EXPECT_NEAR(q.topology.faces, 800, 200) << describe(q);
  // Vertices lie on the unit sphere.
  for (const Vec3& v : r.quads.vertices) ASSERT_NEAR(v.norm(), 1.0, 0.01);
  expect_closed_manifold(r.diagnostics.triangle_metrics, 2);
  EXPECT_DOUBLE_EQ(r.diagnostics.triangle_metrics.quad_fraction, 0.0);
}

// The conformal scale (QuadrangulateOptions::conformal_scale) on the same sphere cloud: squarer quads
// (measured: 4.83 deg RMS without, 4.18 with; the gain grows with the resolution: sphere-100k at 10k
// quads 6.05 -> 1.54 in bench/), the same valences, the size still met on average.
TEST(Quadrangulate, ConformalScaleSquaresTheQuadsOfASphereCloud) {
  PointCloud cloud = testing::sample_sphere(12000, 1.0, 11);
  cloud.normals.clear();
  double angle[2] = {0, 0};
  for (int on = 0; on < 2; ++on) {
    QuadrangulateOptions options;
    options.target_faces = 800;
    options.conformal_scale = on;
    QuadrangulateResult r = mesh_or_die(cloud, options);
    const MeshMetrics& q = r.diagnostics.quad_metrics;
    const auto& counts = r.diagnostics.counts;
    expect_closed_manifold(q, 2);
    EXPECT_EQ(q.valence_defect_sum, 8) << describe(q);
    EXPECT_NEAR(q.topology.faces, 800, 200) << describe(q);
    angle[on] = q.angle_rms_deviation_deg;
    if (on == 1) {
      EXPECT_LT(counts.at("conformal_min_scale"), 0.9);
      EXPECT_LT(counts.at("field_curl_scaled"), counts.at("field_curl_unscaled"));
    } else {
      EXPECT_EQ(counts.at("conformal_min_scale"), 1.0);
      EXPECT_EQ(counts.at("field_curl_scaled"), counts.at("field_curl_unscaled"));
    }
  }
  EXPECT_LT(angle[1], 0.9 * angle[0]);
}

TEST(Quadrangulate, TorusCloudGivesClosedGenusOneQuadMeshWithFewIrregularVertices) {
  PointCloud cloud = testing::sample_torus(15000, 1.0, 0.4, 12);
  cloud.normals.clear();
  QuadrangulateOptions options;
  options.target_edge_length = 0.12;
  QuadrangulateResult r = mesh_or_die(cloud, options);
  const MeshMetrics& q = r.diagnostics.quad_metrics;
  expect_closed_manifold(q, 0);
  EXPECT_LE(q.irregular_vertices, 0.01 * q.topology.vertices) << describe(q);
  // Issue 13's bound for tori (Instant Meshes' 4.3 degrees on a tube); 2.6 here.
  EXPECT_LE(q.angle_rms_deviation_deg, 4.3) << describe(q);
  EXPECT_GT(q.scaled_jacobian_mean, 0.9) << describe(q);
  EXPECT_NEAR(q.edge_length_mean / 0.12, 1.0, 0.15) << describe(q);
}

TEST(Quadrangulate, DoubleTorusKeepsGenusTwo) {
  PointCloud cloud = testing::sample_double_torus(20000, 13);
  cloud.normals.clear();
  QuadrangulateOptions options;
  options.target_edge_length = 0.12;
  QuadrangulateResult r = mesh_or_die(cloud, options);
  expect_closed_manifold(r.diagnostics.quad_metrics, -2);
}

TEST(Quadrangulate, OpenCylinderKeepsItsTwoBoundaryLoops) {
  PointCloud cloud = testing::sample_cylinder(12000, 1.0, 2.0, 14);
  cloud.normals.clear();
  QuadrangulateOptions options;
  options.target_edge_length = 0.15;
  QuadrangulateResult r = mesh_or_die(cloud, options);
  const TopologyReport& t = r.diagnostics.quad_metrics.topology;
  EXPECT_EQ(t.boundary_loops, 2) << describe(r.diagnostics.quad_metrics);
  EXPECT_EQ(t.euler, 0) << describe(r.diagnostics.quad_metrics);
  EXPECT_TRUE(t.manifold()) << describe(r.diagnostics.quad_metrics);
  EXPECT_EQ(t.components, 1);
  EXPECT_LE(r.diagnostics.quad_metrics.angle_rms_deviation_deg, 4.3) << describe(r.diagnostics.quad_metrics);
}

// A part thinner than the working cloud's neighbourhoods (here the whole shape: a disc 0.06 thick,
// target edge 0.16, so working points 0.08 apart) has both sides in the same neighbourhoods; the
// orientation must not carry one side's normals over to the other (ENGINE.md stage 3, thin parts).
TEST(Quadrangulate, ThinDiscKeepsBothSidesOrientedAndCloses) {
  PointCloud cloud = testing::sample_thin_disc(40000, 1.0, 0.06, 21);
  cloud.normals.clear();
  QuadrangulateOptions options;
  options.target_edge_length = 0.16;
  QuadrangulateResult r = mesh_or_die(cloud, options);
  const Diagnostics& d = r.diagnostics;
  EXPECT_LT(d.counts.at("working_points"), 20000);
  EXPECT_GT(d.counts.at("thin_part_working_points"), 0);
  EXPECT_EQ(d.counts.at("surrogate_holes_left_open"), 0);
  expect_closed_manifold(d.quad_metrics, 2);
}

// ... while parts thicker than the working neighbourhoods (a torus tube 0.8 across, target edge
// 0.12) have nothing to refit.
TEST(Quadrangulate, ThickPartsAreNotThin) {
  PointCloud cloud = testing::sample_torus(40000, 1.0, 0.4, 22);
  cloud.normals.clear();
  QuadrangulateOptions options;
  options.target_edge_length = 0.12;
  QuadrangulateResult r = mesh_or_die(cloud, options);
  const Diagnostics& d = r.diagnostics;
  EXPECT_LT(d.counts.at("working_points"), 40000);
  EXPECT_EQ(d.counts.at("thin_part_working_points"), 0);
  EXPECT_EQ(d.counts.at("thin_part_points_refit"), 0);
  expect_closed_manifold(d.quad_metrics, 0);
}

// An uneven scan: point density falling tenfold from one pole of a sphere to the other. The sparse
// end is sparser than the surrogate's spacing; it must close there too.
TEST(Quadrangulate, UnevenDensitySphereCloses) {
  const PointCloud dense = testing::sample_sphere(120000, 1.0, 5);
  PointCloud cloud;
  std::mt19937_64 rng(9);
  std::uniform_real_distribution<double> u(0, 1);
  for (const Vec3& p : dense.positions) {
    if (u(rng) < 0.1 + 0.9 * (p.z() + 1) / 2) cloud.positions.push_back(p);
  }
  ASSERT_GT(cloud.size(), 50000u);
  QuadrangulateResult r = mesh_or_die(cloud);
  const MeshMetrics& q = r.diagnostics.quad_metrics;
  expect_closed_manifold(q, 2);
  EXPECT_GE(q.quad_fraction, 0.95) << describe(q);
  ASSERT_TRUE(q.points_to_mesh_rms.has_value());
  EXPECT_LT(*q.points_to_mesh_rms, 0.002) << describe(q);
}

// Stray returns: 1% of the points scattered through the bounding box. They own no surface area, so
// the requested size still holds, and the mesh is the sphere's.
TEST(Quadrangulate, ScatteredOutliersDoNotChangeTheSizeOrTheTopology) {
  PointCloud cloud = testing::sample_sphere(40000, 1.0, 13);
  cloud.normals.clear();
  std::mt19937_64 rng(17);
  std::uniform_real_distribution<double> u(-1.5, 1.5);
  for (int i = 0; i < 400; ++i) cloud.positions.emplace_back(u(rng), u(rng), u(rng));
  QuadrangulateOptions options;
  options.target_faces = 2000;
  QuadrangulateResult r = mesh_or_die(cloud, options);
  const MeshMetrics& q = r.diagnostics.quad_metrics;
  expect_closed_manifold(q, 2);
  EXPECT_NEAR(q.topology.faces, 2000, 500) << describe(q);
  EXPECT_LT(q.angle_rms_deviation_deg, 10.0) << describe(q);
}

// A closed surface and, beside it, a separate flat disc of a few hundred points at the same density
// (a blind pocket's bottom whose walls the scans did not see: bench/README.md, "small separate
// pieces"). The disc is about 1% of the cloud, under the surrogate's min_component_share: it is kept
// as a piece of surface (min_piece_area, _samples) and meshed as its own component, chi 3 (sphere +
// disc), 1 loop, 2 pieces. Before, it was dropped: one piece, its points 0.07-0.08 from the mesh.
TEST(Quadrangulate, ASmallSeparatePieceOfSurfaceIsMeshedAsItsOwnComponent) {
  std::mt19937_64 rng(31);
  std::uniform_real_distribution<double> u(-1, 1), turn(0, 2 * M_PI), unit(0, 1);
  const auto add_disc = [&](PointCloud& cloud, int n, double radius, double z) {
    for (int i = 0; i < n; ++i) {
      const double t = turn(rng), r = radius * std::sqrt(unit(rng));
      cloud.positions.emplace_back(r * std::cos(t), r * std::sin(t), z);
    }
  };
  PointCloud box;  // the closed cube [-1, 1]^3, 40000 points, and a disc of 400 0.3 above its top
  for (int i = 0; i < 40000; ++i) {
    Vec3 p(u(rng), u(rng), u(rng));
    p[i % 3] = i % 2 == 0 ? 1.0 : -1.0;
    box.positions.push_back(p);
  }
  add_disc(box, 400, 0.27, 1.3);
  PointCloud sphere = testing::sample_sphere(30000, 1.0, 32);  // and a disc of 300 0.25 off the sphere
  sphere.normals.clear();
  add_disc(sphere, 300, 0.2, 1.25);
  for (const PointCloud* cloud : {&box, &sphere}) {
    QuadrangulateOptions options;
    options.target_faces = 1000;
    QuadrangulateResult r = mesh_or_die(*cloud, options);
    const MeshMetrics& q = r.diagnostics.quad_metrics;
    const TopologyReport& t = q.topology;
    EXPECT_EQ(t.components, 2) << describe(q);
    EXPECT_EQ(t.euler, 3) << describe(q);
    EXPECT_EQ(t.boundary_loops, 1) << describe(q);
    EXPECT_EQ(t.nonmanifold_edges + t.nonmanifold_vertices, 0) << describe(q);
    ASSERT_TRUE(q.points_to_mesh_max.has_value());
    EXPECT_LT(*q.points_to_mesh_max, 0.04) << describe(q);  // the disc's points too
    EXPECT_EQ(r.diagnostics.counts["surrogate_components"], 2);
  }
}

// Every point three times, 1e-7 apart (overlapping registered scans, re-exported points): merged to
// one each, then meshed like the plain cloud.
TEST(Quadrangulate, NearDuplicatePointsAreMerged) {
  const PointCloud base = testing::sample_sphere(15000, 1.0, 21);
  PointCloud cloud;
  std::mt19937_64 rng(4);
  std::normal_distribution<double> jitter(0, 1e-7);
  for (const Vec3& p : base.positions) {
    for (int k = 0; k < 3; ++k) cloud.positions.push_back(p + Vec3(jitter(rng), jitter(rng), jitter(rng)));
  }
  QuadrangulateResult r = mesh_or_die(cloud);
  const MeshMetrics& q = r.diagnostics.quad_metrics;
  expect_closed_manifold(q, 2);
  EXPECT_EQ(q.valence_defect_sum, 8) << describe(q);
  ASSERT_TRUE(r.diagnostics.counts.count("near_duplicates_merged"));
  EXPECT_EQ(r.diagnostics.counts.at("near_duplicates_merged"), 30000);
}

// Every point twice, `apart` along x (overlapping scans registered to within their noise): each
// point's twin was among its 6 nearest, the spacing read 0.59 of the sites' and the area 0.69 of the
// sphere's (1312 faces for 943 at 20k points, 1e-5 apart). Merged as pairs, as many faces as the
// plain cloud, the pairs 1e-5 (over kNearDuplicate) to 1e-3 (0.03 point spacings) apart.
TEST(Quadrangulate, NearDuplicatePairsAreMergedAndKeepTheFaceCount) {
  PointCloud base = testing::sample_sphere(12000, 1.0, 22);
  base.normals.clear();
  QuadrangulateOptions options;
  options.target_faces = 600;
  const QuadrangulateResult plain = mesh_or_die(base, options);
  EXPECT_FALSE(plain.diagnostics.counts.count("near_pairs_merged"));
  for (double apart : {1e-5, 1e-3}) {
    PointCloud cloud = base;
    for (const Vec3& p : base.positions) cloud.positions.push_back(p + Vec3(apart, 0, 0));
    const QuadrangulateResult r = mesh_or_die(cloud, options);
    const MeshMetrics& q = r.diagnostics.quad_metrics;
    expect_closed_manifold(q, 2);
    EXPECT_NEAR(q.topology.faces, plain.diagnostics.quad_metrics.topology.faces,
                0.05 * plain.diagnostics.quad_metrics.topology.faces) << apart << ": " << describe(q);
    ASSERT_TRUE(r.diagnostics.counts.count("near_pairs_merged")) << apart;
    EXPECT_GT(r.diagnostics.counts.at("near_pairs_merged"), 0.9 * 12000) << apart;
  }
}

// A band of half-width w around a circle of radius 1, with `twists` half twists (1: a Moebius
// strip), uniform over its area.
PointCloud sample_band(int n, double w, int twists, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  PointCloud c;
  while (static_cast<int>(c.positions.size()) < n) {
    const double u = 2 * 3.14159265358979323846 * u01(rng), t = (2 * u01(rng) - 1) * w;
    const double a = 0.5 * twists * u, r = 1 + t * std::cos(a);
    if (u01(rng) * (1 + w) > r) continue;  // the area element, about |r|
    c.positions.push_back(Vec3(r * std::cos(u), r * std::sin(u), t * std::sin(a)));
  }
  return c;
}

// The engine's quad mesh is oriented: a Moebius strip came back cut open across (chi 1, one loop,
// for chi 0) with no warning. Its normals flip along a seam across the band: refused, with where;
// uniform_size meshes it with the reason as a warning. The same band with a full twist (orientable)
// and without one are meshed without it.
TEST(Quadrangulate, RefusesANonOrientableBand) {
  QuadrangulateOptions options;
  options.target_faces = 500;
  StatusOr<QuadrangulateResult> strip = quadrangulate(sample_band(12000, 0.4, 1, 5), options);
  ASSERT_FALSE(strip.is_ok()) << describe(strip.value().diagnostics.quad_metrics);
  EXPECT_EQ(strip.status().code(), StatusCode::kDegenerateInput) << strip.status().to_string();
  EXPECT_NE(strip.status().message().find("not orientable"), std::string::npos) << strip.status().to_string();
  options.uniform_size = true;
  const QuadrangulateResult kept = mesh_or_die(sample_band(12000, 0.4, 1, 5), options);
  bool warned = false;
  for (const std::string& w : kept.diagnostics.warnings) warned = warned || w.find("not orientable") != std::string::npos;
  EXPECT_TRUE(warned);
  options.uniform_size = false;
  for (int twists : {0, 2}) {
    const QuadrangulateResult r = mesh_or_die(sample_band(12000, 0.4, twists, 5), options);
    const TopologyReport& t = r.diagnostics.quad_metrics.topology;
    EXPECT_EQ(t.euler, 0) << twists << ": " << describe(r.diagnostics.quad_metrics);
    EXPECT_EQ(t.boundary_loops, 2) << twists << ": " << describe(r.diagnostics.quad_metrics);
    for (const std::string& w : r.diagnostics.warnings) EXPECT_EQ(w.find("not orientable"), std::string::npos) << w;
  }
}

TEST(Quadrangulate, PureQuadOptionGivesOnlyQuads) {
  PointCloud cloud = testing::sample_sphere(8000, 1.0, 15);
  cloud.normals.clear();
  QuadrangulateOptions options;
  options.target_faces = 600;
  options.pure_quad = true;
  QuadrangulateResult r = mesh_or_die(cloud, options);
  EXPECT_DOUBLE_EQ(r.diagnostics.quad_metrics.quad_fraction, 1.0) << describe(r.diagnostics.quad_metrics);
  expect_closed_manifold(r.diagnostics.quad_metrics, 2);
}

TEST(Quadrangulate, SameInputOptionsAndSeedGiveIdenticalOutput) {
  PointCloud cloud = testing::sample_torus(6000, 1.0, 0.4, 16);
  cloud.normals.clear();
  QuadrangulateOptions options;
  options.target_faces = 400;
  QuadrangulateResult a = mesh_or_die(cloud, options);
  QuadrangulateResult b = mesh_or_die(cloud, options);
  ASSERT_EQ(a.quads.vertices.size(), b.quads.vertices.size());
  for (std::size_t i = 0; i < a.quads.vertices.size(); ++i) ASSERT_EQ(a.quads.vertices[i], b.quads.vertices[i]);
  EXPECT_EQ(a.quads.face_indices, b.quads.face_indices);
  EXPECT_EQ(a.quads.face_offsets, b.quads.face_offsets);
}

TEST(Quadrangulate, ScaleAndMotionDoNotChangeTheTopology) {
  PointCloud cloud = testing::sample_torus(8000, 1.0, 0.4, 17);
  cloud.normals.clear();
  QuadrangulateOptions options;
  options.target_faces = 500;
  QuadrangulateResult a = mesh_or_die(cloud, options);
  testing::transform(cloud, Eigen::AngleAxisd(0.7, Vec3(1, 2, 3).normalized()).toRotationMatrix(),
                     Vec3(100, -50, 3), 250.0);
  QuadrangulateResult b = mesh_or_die(cloud, options);
  EXPECT_EQ(a.diagnostics.quad_metrics.topology.euler, b.diagnostics.quad_metrics.topology.euler);
  EXPECT_NEAR(a.quads.face_count(), b.quads.face_count(), 0.1 * a.quads.face_count());
  EXPECT_NEAR(b.diagnostics.quad_metrics.edge_length_mean / a.diagnostics.quad_metrics.edge_length_mean, 250.0,
              25.0);
}

// A float32 cloud far from the origin lies on the float32 lattice: a unit sphere at (1e7, 0, 0), where a
// float32 step is 1.0 (over 30 point spacings), was meshed as 3 discs (4 loops, exit 0) before it was
// refused; the same sphere at (1e4, 0, 0) (step 0.001) still meshes closed, and uniform_size meshes the
// lattice with a warning.
TEST(Quadrangulate, RefusesFloat32CoordinatesCoarserThanTheSampling) {
  const PointCloud sphere = testing::sample_sphere(12000, 1.0, 23);
  const auto stored_as_float32_at = [&](const Vec3& offset) {
    PointCloud c = sphere;
    c.normals.clear();
    for (Vec3& p : c.positions) {
      for (int a = 0; a < 3; ++a) p[a] = static_cast<double>(static_cast<float>(p[a] + offset[a]));
    }
    return c;
  };
  QuadrangulateOptions options;
  options.target_faces = 500;
  StatusOr<QuadrangulateResult> far = quadrangulate(stored_as_float32_at(Vec3(1e7, 0, 0)), options);
  ASSERT_FALSE(far.is_ok()) << describe(far.value().diagnostics.quad_metrics);
  EXPECT_EQ(far.status().code(), StatusCode::kDegenerateInput) << far.status().to_string();
  EXPECT_NE(far.status().message().find("float32"), std::string::npos) << far.status().to_string();
  expect_closed_manifold(mesh_or_die(stored_as_float32_at(Vec3(1e4, 0, 0)), options).diagnostics.quad_metrics, 2);
  options.uniform_size = true;
  const QuadrangulateResult kept = mesh_or_die(stored_as_float32_at(Vec3(1e7, 0, 0)), options);
  bool warned = false;
  for (const std::string& w : kept.diagnostics.warnings) warned = warned || w.find("float32") != std::string::npos;
  EXPECT_TRUE(warned);
}

// Noise of `spacings` point spacings (sqrt(area / n), the clean cloud's), Gaussian, isotropic: its
// component along the normal has that sigma too. Returns the sigma.
double add_noise_in_spacings(PointCloud& cloud, double area, double spacings, uint64_t seed) {
  const double sigma = spacings * std::sqrt(area / static_cast<double>(cloud.size()));
  testing::add_noise(cloud, sigma / bounding_box(cloud.positions).diagonal(), seed);
  return sigma;
}

bool has_noise_warning(const Diagnostics& d) {
  for (const std::string& w : d.warnings) {
    if (w.find("noise") != std::string::npos) return true;
  }
  return false;
}

// A noisy closed cloud with default options (target 5000 quads, an edge below the noise): a closed,
// manifold, one-component quad-dominant mesh of the right genus whose vertices lie near the true
// surface; the noise estimate near the truth; the edge raised to a few sigmas with a warning.
void expect_noisy_cloud_meshes(const PointCloud& cloud, double sigma, int chi,
                               const std::function<double(const Vec3&)>& distance_to_surface) {
  QuadrangulateResult r = mesh_or_die(cloud);
  const Diagnostics& d = r.diagnostics;
  const MeshMetrics& q = d.quad_metrics;
  expect_closed_manifold(q, chi);
  EXPECT_GE(q.quad_fraction, 0.9) << describe(q);
  ASSERT_TRUE(d.counts.count("noise_sigma_estimate"));
  const double estimate = d.counts.at("noise_sigma_estimate");
  EXPECT_NEAR(estimate / sigma, 1.0, 0.2) << "estimate " << estimate << ", true sigma " << sigma;
  EXPECT_TRUE(has_noise_warning(d));
  EXPECT_GE(d.counts.at("target_edge_length"), 4 * estimate);
  ASSERT_FALSE(r.quads.vertices.empty());
  double sum2 = 0, worst = 0;
  for (const Vec3& v : r.quads.vertices) {
    const double e = distance_to_surface(v);
    sum2 += e * e;
    worst = std::max(worst, std::abs(e));
  }
  const double rms = std::sqrt(sum2 / static_cast<double>(r.quads.vertices.size()));
  // Measured: RMS 0.14-0.25 sigma, max 0.35-0.9 sigma (1 and 2 spacings, spheres and tori).
  EXPECT_LT(rms, 0.4 * sigma) << describe(q);
  EXPECT_LT(worst, 1.5 * sigma) << describe(q);
  // Input points to mesh: about the noise (the points scatter around the surface the mesh follows).
  ASSERT_TRUE(q.points_to_mesh_rms.has_value());
  const double diagonal = bounding_box(cloud.positions).diagonal();
  EXPECT_LT(*q.points_to_mesh_rms * diagonal, 1.5 * sigma) << describe(q);
}

class NoisyCloud : public ::testing::TestWithParam<double> {};

TEST_P(NoisyCloud, SphereGivesClosedGenusZeroMeshOnTheSurface) {
  PointCloud cloud = testing::sample_sphere(20000, 1.0, 31);
  cloud.normals.clear();
  const double sigma = add_noise_in_spacings(cloud, 4 * M_PI, GetParam(), 32);
  expect_noisy_cloud_meshes(cloud, sigma, 2, [](const Vec3& v) { return v.norm() - 1.0; });
}

TEST_P(NoisyCloud, TorusGivesClosedGenusOneMeshOnTheSurface) {
  PointCloud cloud = testing::sample_torus(30000, 1.0, 0.4, 33);
  cloud.normals.clear();
  const double sigma = add_noise_in_spacings(cloud, 4 * M_PI * M_PI * 1.0 * 0.4, GetParam(), 34);
  expect_noisy_cloud_meshes(cloud, sigma, 0, [](const Vec3& v) {
    return std::hypot(std::hypot(v.x(), v.y()) - 1.0, v.z()) - 0.4;
  });
}

INSTANTIATE_TEST_SUITE_P(Spacings, NoisyCloud, ::testing::Values(1.0, 2.0),
                         [](const ::testing::TestParamInfo<double>& info) {
                           return std::to_string(static_cast<int>(info.param)) + "Spacings";
                         });

TEST(Quadrangulate, CleanCloudsMeasureTinyNoiseAndKeepTheirEdgeLength) {
  struct Case {
    const char* name;
    PointCloud cloud;
  };
  Case cases[] = {{"sphere", testing::sample_sphere(12000, 1.0, 35)},
                  {"torus", testing::sample_torus(15000, 1.0, 0.4, 36)},
                  {"double torus", testing::sample_double_torus(20000, 37)}};
  for (Case& c : cases) {
    c.cloud.normals.clear();
    QuadrangulateOptions options;
    options.target_edge_length = 0.12;
    QuadrangulateResult r = mesh_or_die(c.cloud, options);
    const Diagnostics& d = r.diagnostics;
    ASSERT_TRUE(d.counts.count("noise_sigma_estimate")) << c.name;
    EXPECT_LT(d.counts.at("noise_sigma_estimate"), 0.05 * d.counts.at("point_spacing_median")) << c.name;
    EXPECT_FALSE(has_noise_warning(d)) << c.name;
    EXPECT_DOUBLE_EQ(d.counts.at("target_edge_length"), 0.12) << c.name;
  }
}

class CancelAtStage : public Progress {
 public:
  explicit CancelAtStage(std::string stage) : stage_(std::move(stage)) {}
  void report(std::string_view stage, double) override {  // called from several threads
    std::lock_guard<std::mutex> lock(mutex_);
    seen_.insert(std::string(stage));
    if (stage == stage_) hit_ = true;
  }
  bool cancelled() const override { return hit_; }
  std::set<std::string> seen() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return seen_;
  }

 private:
  std::string stage_;
  std::atomic<bool> hit_{false};
  mutable std::mutex mutex_;
  std::set<std::string> seen_;
};

TEST(Quadrangulate, CancellationStopsTheRunWithCancelled) {
  PointCloud cloud = testing::sample_sphere(5000, 1.0, 18);
  for (const char* stage : {"normals", "cross_field", "parameterize"}) {
    CancelAtStage progress(stage);
    StatusOr<QuadrangulateResult> r = quadrangulate(cloud, {}, &progress);
    ASSERT_FALSE(r.is_ok()) << stage;
    EXPECT_EQ(r.status().code(), StatusCode::kCancelled) << stage << ": " << r.status().to_string();
  }
}

TEST(Quadrangulate, ReportsProgressOfEveryStage) {
  PointCloud cloud = testing::sample_sphere(5000, 1.0, 19);
  CancelAtStage progress("never");
  ASSERT_TRUE(quadrangulate(cloud, {}, &progress).is_ok());
  for (const char* stage : {"normals", "curvature", "cross_field", "surrogate_mesh", "parameterize", "metrics"}) {
    EXPECT_TRUE(progress.seen().count(stage)) << "no progress from " << stage;
  }
}

TEST(Quadrangulate, TotalTimeIsTheWallTimeOfTheRun) {
  // Stages 4-6 run beside stage 7 on two workers: the total is the run's wall time, at most the
  // sum of the stage timings and at least its longest stage.
  PointCloud cloud = testing::sample_torus(8000, 1.0, 0.4, 21);
  QuadrangulateResult r = mesh_or_die(cloud, {});
  const Diagnostics& d = r.diagnostics;
  double sum = 0, longest = 0;
  for (const StageTiming& t : d.timings) {
    sum += t.seconds;
    longest = std::max(longest, t.seconds);
  }
  EXPECT_GT(d.total_seconds, 0);
  EXPECT_GE(d.total_seconds, longest);
  EXPECT_LE(d.total_seconds, sum * 1.01 + 1e-3);
  std::set<std::string> names;
  for (const StageTiming& t : d.timings) EXPECT_TRUE(names.insert(t.stage).second) << "twice: " << t.stage;
  EXPECT_TRUE(names.count("cross_field") && names.count("surrogate_mesh") && names.count("singularities"));
}

TEST(Quadrangulate, RefusesDegenerateCloudsWithAReason) {
  PointCloud identical;
  identical.positions.assign(100, Vec3(1, 2, 3));
  PointCloud collinear;
  for (int i = 0; i < 100; ++i) collinear.positions.push_back(Vec3(i, 2 * i, 3 * i));
  PointCloud tiny;
  for (int i = 0; i < 3; ++i) tiny.positions.push_back(Vec3(i, i * i, 0));
  PointCloud empty;
  for (const PointCloud* c : {&identical, &collinear, &tiny, &empty}) {
    StatusOr<QuadrangulateResult> r = quadrangulate(*c, {});
    ASSERT_FALSE(r.is_ok());
    EXPECT_EQ(r.status().code(), StatusCode::kDegenerateInput) << r.status().to_string();
    EXPECT_FALSE(r.status().message().empty());
  }
}

TEST(Quadrangulate, RejectsBadOptions) {
  PointCloud cloud = testing::sample_sphere(500, 1.0, 20);
  QuadrangulateOptions o;
  o.target_edge_length = -1;
  EXPECT_EQ(quadrangulate(cloud, o).status().code(), StatusCode::kInvalidArgument);
  o = {};
  o.target_faces = 0;
  EXPECT_EQ(quadrangulate(cloud, o).status().code(), StatusCode::kInvalidArgument);
  o = {};
  o.alignment = std::nan("");
  EXPECT_EQ(quadrangulate(cloud, o).status().code(), StatusCode::kInvalidArgument);
  for (double bad : {-0.1, 1.5, std::nan("")}) {
    o = {};
    o.conformal_scale = bad;
    EXPECT_EQ(quadrangulate(cloud, o).status().code(), StatusCode::kInvalidArgument) << bad;
  }
}

}  // namespace
}  // namespace quadcloud

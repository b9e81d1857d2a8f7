#include "stages/conformal_scale.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "engine/param_test_meshes.h"
#include "quadcloud/engine/metrics.h"
#include "stages/mesh_field.h"
#include "stages/parameterize.h"
#include "support/shapes.h"

namespace quadcloud {
namespace {

using param::ConformalScale;
using param::CrossField;
using param::TriTopology;

struct SphereField {
  Mesh mesh;
  TriTopology topo;
  CrossField field;
};

// The smoothest cross field of an icosphere: eight valence-3 singularities, a cube's corners.
SphereField sphere_field(int subdivisions) {
  SphereField s;
  s.mesh = testing::make_icosphere(subdivisions, 1.0);
  auto topo = param::build_tri_topology(s.mesh);
  EXPECT_TRUE(topo.is_ok());
  s.topo = *topo;
  auto field = param::solve_mesh_field(s.mesh, s.topo, {}, {}, param::MeshFieldOptions{}, nullptr);
  EXPECT_TRUE(field.is_ok());
  s.field = *field;
  return s;
}

TEST(ConformalScale, MakesTheSphereFieldCloserToIntegrable) {
  const SphereField s = sphere_field(4);
  auto solved = param::solve_conformal_scale(s.mesh, s.topo, s.field, param::ConformalScaleOptions{});
  ASSERT_TRUE(solved.is_ok()) << solved.status().to_string();
  const ConformalScale& c = *solved;
  // The other sign of s (quads larger at the cones) makes the curl worse than no scale at all.
  std::vector<double> inverse(c.face_scale.size());
  for (std::size_t f = 0; f < inverse.size(); ++f) inverse[f] = 1 / c.face_scale[f];
  const double curl_inverse = param::field_curl(s.mesh, s.topo, s.field, inverse);
  std::printf("curl unscaled %.4f scaled %.4f inverse %.4f, scale %.3f..%.3f, clamped %d\n", c.curl_unscaled,
              c.curl_scaled, curl_inverse, c.min_scale, c.max_scale, c.clamped_vertices);
  EXPECT_DOUBLE_EQ(c.curl_unscaled, param::field_curl(s.mesh, s.topo, s.field, {}));
  EXPECT_LT(c.curl_scaled, 0.7 * c.curl_unscaled);
  EXPECT_GT(curl_inverse, c.curl_unscaled);
  // Within the limits, and normalized: the mean edge of quads of density e^-2s is h.
  EXPECT_GE(c.min_scale, 0.5 - 1e-12);
  EXPECT_LE(c.max_scale, 2.0 + 1e-12);
  EXPECT_LT(c.min_scale, 0.8);  // it does vary
  double e1 = 0, e2 = 0;
  for (int f = 0; f < s.topo.num_faces; ++f) {
    e1 += s.field.area[f] / c.face_scale[f];
    e2 += s.field.area[f] / (c.face_scale[f] * c.face_scale[f]);
  }
  EXPECT_NEAR(e1 / e2, 1.0, 0.02);
  // The quads are smallest at the cones (the cube's corners) and largest between them.
  double at_cones = 0, elsewhere = 0;
  int cones = 0, others = 0;
  for (int v = 0; v < s.topo.num_vertices; ++v) {
    (s.field.index4[v] != 0 ? at_cones : elsewhere) += c.vertex_log_scale[v];
    ++(s.field.index4[v] != 0 ? cones : others);
  }
  ASSERT_EQ(cones, 8);
  EXPECT_LT(at_cones / cones, elsewhere / others - 0.3);
}

TEST(ConformalScale, StrengthIsTheFractionOfTheLogScale) {
  const SphereField s = sphere_field(3);
  param::ConformalScaleOptions options;
  options.min_scale = 0.01;  // no clamp: the fractions compare exactly
  options.max_scale = 100;
  auto full = param::solve_conformal_scale(s.mesh, s.topo, s.field, options);
  options.strength = 0.5;
  auto half = param::solve_conformal_scale(s.mesh, s.topo, s.field, options);
  options.strength = 0;
  auto none = param::solve_conformal_scale(s.mesh, s.topo, s.field, options);
  ASSERT_TRUE(full.is_ok() && half.is_ok() && none.is_ok());
  EXPECT_EQ(full->clamped_vertices, 0);
  EXPECT_DOUBLE_EQ(none->min_scale, 1.0);
  EXPECT_DOUBLE_EQ(none->max_scale, 1.0);
  // The range of the log-scale halves (the normalization shifts both ends alike).
  const double full_range = std::log(full->max_scale / full->min_scale);
  const double half_range = std::log(half->max_scale / half->min_scale);
  EXPECT_GT(full_range, 0.3);
  EXPECT_NEAR(half_range, 0.5 * full_range, 1e-6);
  EXPECT_LT(half->curl_scaled, half->curl_unscaled);
  EXPECT_GT(half->curl_scaled, full->curl_scaled);
  options.strength = 1.5;
  EXPECT_EQ(param::solve_conformal_scale(s.mesh, s.topo, s.field, options).status().code(),
            StatusCode::kInvalidArgument);
}

TEST(ConformalScale, FlatParallelFieldKeepsTheScale) {
  // A plane with a constant guide: the field does not rotate, so s is 0 and nothing changes.
  const Mesh plane = testing::make_plane_grid(20, 20, 2.0, 2.0);
  auto topo = param::build_tri_topology(plane);
  ASSERT_TRUE(topo.is_ok());
  std::vector<Vec3> guide(plane.vertex_count(), Vec3(1, 0, 0));
  std::vector<double> weights(plane.vertex_count(), 1.0);
  auto field = param::solve_mesh_field(plane, *topo, guide, weights, param::MeshFieldOptions{}, nullptr);
  ASSERT_TRUE(field.is_ok());
  auto solved = param::solve_conformal_scale(plane, *topo, *field, param::ConformalScaleOptions{});
  ASSERT_TRUE(solved.is_ok());
  EXPECT_NEAR(solved->min_scale, 1.0, 1e-6);
  EXPECT_NEAR(solved->max_scale, 1.0, 1e-6);
}

TEST(ConformalScale, RejectsLimitsThatExcludeOne) {
  const SphereField s = sphere_field(2);
  param::ConformalScaleOptions options;
  options.min_scale = 1.2;
  EXPECT_EQ(param::solve_conformal_scale(s.mesh, s.topo, s.field, options).status().code(),
            StatusCode::kInvalidArgument);
}

// The parameterization of the sphere with the scale has squarer quads than without: the cube-like
// mesh the eight cones allow. Measured: 7.3 deg RMS without, 3.1 with (subdivision 5, h 0.08, no
// guide: the smoothest field).
TEST(ConformalScale, SquaresTheQuadsOfAParameterizedSphere) {
  const Mesh tri = testing::make_icosphere(5, 1.0);
  double angle[2] = {0, 0};
  for (int on = 0; on < 2; ++on) {
    ParamOptions options;
    options.target_edge_length = 0.08;
    if (on == 1) options.conformal.emplace();
    auto r = parameterize_and_extract(tri, {}, {}, {}, options, nullptr);
    ASSERT_TRUE(r.is_ok()) << r.status().to_string();
    const MeshMetrics m = compute_metrics(r->quads);
    angle[on] = m.angle_rms_deviation_deg;
    std::printf("conformal %d: faces %d irregular %d angle RMS %.2f edge %.4f cv %.3f curl %.4f -> %.4f\n", on,
                m.topology.faces, m.irregular_vertices, m.angle_rms_deviation_deg, m.edge_length_mean,
                m.edge_length_cv, r->counts.field_curl_unscaled, r->counts.field_curl_scaled);
    EXPECT_EQ(m.topology.euler, 2);
    EXPECT_TRUE(m.topology.closed());
    EXPECT_EQ(m.valence_defect_sum, 8);
    EXPECT_NEAR(m.edge_length_mean, options.target_edge_length, 0.1 * options.target_edge_length);
  }
  EXPECT_LT(angle[1], 0.6 * angle[0]);
  EXPECT_LT(angle[1], 4.5);
}

}  // namespace
}  // namespace quadcloud

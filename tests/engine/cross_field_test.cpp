#include "stages/cross_field.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>

#include "stages/field_pipeline.h"
#include "support/shapes.h"

namespace quadcloud {
namespace {

constexpr double kDeg = 180.0 / 3.14159265358979323846;

FieldResult run(PointCloud cloud) {
  cloud.normals.clear();
  StatusOr<FieldResult> r = compute_field(cloud);
  EXPECT_TRUE(r.is_ok()) << r.status().to_string();
  return r.is_ok() ? std::move(r).value() : FieldResult();
}

// Angle (degrees) between the direction `dir` and the nearest arm of the cross at point i.
double cross_error(const FieldResult& r, std::size_t i, const Vec3& dir) {
  const Vec3 d2 = r.normals[i].cross(r.d1[i]);
  const double c = std::max(std::abs(r.d1[i].dot(dir)), std::abs(d2.dot(dir)));
  return std::acos(std::min(1.0, c)) * kDeg;
}

TEST(CrossField, TransportAngleIsAntisymmetricAndZeroOnAPlane) {
  const Vec3 na = Vec3(0.1, 0.2, 1).normalized(), nb = Vec3(-0.2, 0.1, 1).normalized();
  const Vec3 pa(0, 0, 0), pb(0.1, 0.05, 0.01);
  EXPECT_NEAR(transport_angle(pa, na, pb, nb), -transport_angle(pb, nb, pa, na), 1e-12);
  EXPECT_NEAR(transport_angle(pa, Vec3::UnitZ(), pb, Vec3::UnitZ()), 0.0, 1e-12);
}

TEST(CrossField, TorusAlignedToPrincipalDirections) {
  const PointCloud cloud = testing::sample_torus(20000, 1.0, 0.4, 31);
  const FieldResult r = run(cloud);
  double err = 0;
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    const Vec3& p = cloud.positions[i];
    err += cross_error(r, i, Vec3(-p.y(), p.x(), 0).normalized());
  }
  EXPECT_LT(err / cloud.size(), 3.0) << "mean alignment error (deg)";
  EXPECT_FALSE(r.field.used_fallback);
}

TEST(CrossField, CoarseSolveForLargeInputsKeepsTheTorusField) {
  // The path taken above max_direct_unknowns (1M-point clouds), forced here on a small torus.
  PointCloud cloud = testing::sample_torus(20000, 1.0, 0.4, 35);
  cloud.normals.clear();
  FieldOptions options;
  options.field.max_direct_unknowns = 5000;
  StatusOr<FieldResult> r = compute_field(cloud, options);
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  EXPECT_GE(r->field.coarse_levels, 1);
  double err = 0;
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    const Vec3& p = cloud.positions[i];
    err += cross_error(*r, i, Vec3(-p.y(), p.x(), 0).normalized());
  }
  EXPECT_LT(err / cloud.size(), 3.0) << "mean alignment error (deg)";
  EXPECT_EQ(r->singularities.singularities.size(), 0u);
}

TEST(CrossField, TwoLevelIterationMatchesTheFactorization) {
  // Above max_factored_unknowns the field system is solved by preconditioned CG: the same field.
  PointCloud cloud = testing::sample_torus(12000, 1.0, 0.4, 36);
  cloud.normals.clear();
  FieldOptions factored;
  factored.field.max_factored_unknowns = 1 << 30;
  StatusOr<FieldResult> a = compute_field(cloud);
  StatusOr<FieldResult> b = compute_field(cloud, factored);
  ASSERT_TRUE(a.is_ok()) << a.status().to_string();
  ASSERT_TRUE(b.is_ok()) << b.status().to_string();
  ASSERT_GT(a->points_used, FieldOptions().field.max_factored_unknowns);
  ASSERT_EQ(a->field.angle.size(), b->field.angle.size());
  double worst = 0;
  for (std::size_t i = 0; i < a->field.angle.size(); ++i) {
    worst = std::max(worst, std::abs(std::remainder(a->field.angle[i] - b->field.angle[i], 3.14159265358979 / 2)));
  }
  EXPECT_LT(worst * kDeg, 0.01);
}

TEST(CrossField, CylinderFieldAlongTheAxis) {
  const PointCloud cloud = testing::sample_cylinder(10000, 0.5, 2.0, 32);
  const FieldResult r = run(cloud);
  double err = 0;
  for (std::size_t i = 0; i < cloud.size(); ++i) err += cross_error(r, i, Vec3::UnitZ());
  EXPECT_LT(err / cloud.size(), 3.0) << "mean angle to the axis (deg)";
}

TEST(CrossField, UnitTangentRepresentativesAndConsistentMatchings) {
  const PointCloud cloud = testing::sample_sphere(5000, 1.0, 33);
  const FieldResult r = run(cloud);
  ASSERT_EQ(r.d1.size(), cloud.size());
  ASSERT_EQ(r.field.matching.size(), r.graph.neighbors.size());
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    ASSERT_NEAR(r.d1[i].norm(), 1.0, 1e-9);
    ASSERT_NEAR(r.d1[i].dot(r.normals[i]), 0.0, 1e-9);
    for (int32_t e = r.graph.offsets[i]; e < r.graph.offsets[i + 1]; ++e) {
      const int64_t back = r.graph.find_edge(r.graph.neighbors[e], static_cast<int32_t>(i));
      ASSERT_GE(back, 0);
      ASSERT_EQ((r.field.matching[e] + r.field.matching[back]) % 4, 0) << "edge " << i << " entry " << e;
    }
  }
  // A smooth field: most edges need a small rotation only.
  EXPECT_LT(r.field.energy / r.graph.num_edges(), 0.05);
}

TEST(CrossField, PlaneFieldIsConstant) {
  const PointCloud cloud = testing::sample_plane(5000, 1.0, 1.0, 34);
  const FieldResult r = run(cloud);
  const Vec3 ref = r.d1[0];
  double worst = 0;
  for (std::size_t i = 0; i < cloud.size(); ++i) worst = std::max(worst, cross_error(r, i, ref));
  EXPECT_LT(worst, 2.0);
}

}  // namespace
}  // namespace quadcloud

#include "stages/curvature.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>

#include "stages/field_pipeline.h"
#include "support/shapes.h"

namespace quadcloud {
namespace {

FieldResult run(PointCloud cloud) {
  cloud.normals.clear();
  StatusOr<FieldResult> r = compute_field(cloud);
  EXPECT_TRUE(r.is_ok()) << r.status().to_string();
  return r.is_ok() ? std::move(r).value() : FieldResult();
}

TEST(Curvature, SphereBothPrincipalCurvaturesAreOneOverR) {
  const double radius = 2.0;
  const PointCloud cloud = testing::sample_sphere(20000, radius, 21);
  const FieldResult r = run(cloud);
  double worst_mean = 0, sum1 = 0, sum2 = 0;
  for (const PrincipalCurvature& c : r.curvature) {
    sum1 += c.kappa1 * radius;
    sum2 += c.kappa2 * radius;
  }
  const double m1 = sum1 / cloud.size(), m2 = sum2 / cloud.size();
  worst_mean = std::max(std::abs(m1 - 1), std::abs(m2 - 1));
  EXPECT_LT(worst_mean, 0.05) << "mean kappa1 r = " << m1 << ", kappa2 r = " << m2;
  int within = 0;
  for (const PrincipalCurvature& c : r.curvature) within += std::abs(c.kappa1 * radius - 1) < 0.05 && std::abs(c.kappa2 * radius - 1) < 0.05;
  EXPECT_GT(within, 0.95 * cloud.size()) << within;
}

TEST(Curvature, TorusDirectionsAlongMeridiansAndParallels) {
  const double R = 1.0, rr = 0.4;
  const PointCloud cloud = testing::sample_torus(20000, R, rr, 22);
  const FieldResult r = run(cloud);
  double dir_err = 0, k1_err = 0;
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    const Vec3& p = cloud.positions[i];
    const Vec3 parallel = Vec3(-p.y(), p.x(), 0).normalized();
    const PrincipalCurvature& c = r.curvature[i];
    // kappa1 = 1/r along the meridian, so d1 is orthogonal to the parallel.
    dir_err += std::asin(std::min(1.0, std::abs(c.d1.dot(parallel)))) * 180 / 3.14159265358979323846;
    k1_err += std::abs(c.kappa1 * rr - 1);
  }
  EXPECT_LT(dir_err / cloud.size(), 2.0) << "mean direction error (deg)";
  EXPECT_LT(k1_err / cloud.size(), 0.05) << "mean relative kappa1 error";
}

TEST(Curvature, CylinderIsAnisotropicAndPlaneIsFlat) {
  const PointCloud cyl = testing::sample_cylinder(10000, 0.5, 2.0, 23);
  const FieldResult rc = run(cyl);
  double axis_err = 0, anis = 0, k1 = 0;
  for (std::size_t i = 0; i < cyl.size(); ++i) {
    axis_err += std::abs(rc.curvature[i].d2.z());
    anis += rc.curvature[i].anisotropy;
    k1 += rc.curvature[i].kappa1;
  }
  EXPECT_GT(axis_err / cyl.size(), 0.98) << "kappa2 direction should be the axis";
  EXPECT_GT(anis / cyl.size(), 0.9);
  EXPECT_NEAR(k1 / cyl.size(), 2.0, 0.15);
  const PointCloud plane = testing::sample_plane(5000, 1.0, 1.0, 24);
  const FieldResult rp = run(plane);
  double kmax = 0;
  for (const PrincipalCurvature& c : rp.curvature) kmax = std::max({kmax, std::abs(c.kappa1), std::abs(c.kappa2)});
  EXPECT_LT(kmax, 1e-6);
}

}  // namespace
}  // namespace quadcloud

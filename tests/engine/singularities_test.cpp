#include "stages/singularities.h"

#include <gtest/gtest.h>

#include <cmath>

#include "stages/field_pipeline.h"
#include "support/shapes.h"

namespace quadcloud {
namespace {

SingularityResult run(const PointCloud& cloud) {
  StatusOr<FieldResult> r = compute_field(cloud);
  EXPECT_TRUE(r.is_ok()) << r.status().to_string();
  return r.is_ok() ? r->singularities : SingularityResult();
}

PointCloud without_normals(PointCloud cloud) {
  cloud.normals.clear();
  return cloud;
}

std::string describe(const SingularityResult& s) {
  return "+1/4: " + std::to_string(s.count_plus) + ", -1/4: " + std::to_string(s.count_minus) +
         ", other: " + std::to_string(s.count_other) + ", cancelled pairs: " + std::to_string(s.cancelled_pairs) +
         ", holes measured/skipped: " + std::to_string(s.holes_measured) + "/" + std::to_string(s.holes_skipped);
}

TEST(Singularities, SphereHasEightQuarterSingularities) {
  const SingularityResult s = run(without_normals(testing::sample_sphere(20000, 1.0, 41)));
  EXPECT_EQ(s.count_plus - s.count_minus, 8) << describe(s);
  EXPECT_EQ(s.singularities.size(), 8u) << describe(s);
  EXPECT_EQ(s.index_sum_quarters, 8);
}

TEST(Singularities, NoisySphere) {
  PointCloud cloud = without_normals(testing::sample_sphere(20000, 1.0, 42));
  testing::add_noise(cloud, 0.002, 43);
  const SingularityResult s = run(cloud);
  EXPECT_EQ(s.count_plus - s.count_minus, 8) << describe(s);
  EXPECT_EQ(s.singularities.size(), 8u) << describe(s);
}

TEST(Singularities, SphereWithRandomlyFlippedInputNormals) {
  PointCloud cloud = testing::sample_sphere(20000, 1.0, 44);
  testing::flip_normals(cloud, 0.5, 45);
  const SingularityResult s = run(cloud);
  EXPECT_EQ(s.count_plus - s.count_minus, 8) << describe(s);
  EXPECT_EQ(s.singularities.size(), 8u) << describe(s);
}

TEST(Singularities, TorusHasNone) {
  const SingularityResult s = run(without_normals(testing::sample_torus(20000, 1.0, 0.4, 46)));
  EXPECT_EQ(s.singularities.size(), 0u) << describe(s);
  PointCloud noisy = without_normals(testing::sample_torus(20000, 1.0, 0.4, 47));
  testing::add_noise(noisy, 0.002, 48);
  const SingularityResult sn = run(noisy);
  EXPECT_EQ(sn.singularities.size(), 0u) << "noisy: " << describe(sn);
}

TEST(Singularities, OpenCylinderAndPlaneHaveNoInteriorSingularities) {
  const PointCloud cyl = without_normals(testing::sample_cylinder(10000, 0.5, 2.0, 49));
  const SingularityResult sc = run(cyl);
  const double h = std::sqrt(2 * 3.14159265358979323846 * 0.5 * 2.0 / 10000);
  for (const Singularity& x : sc.singularities) EXPECT_GT(std::abs(x.position.z()), 1.0 - 4 * h) << describe(sc);
  PointCloud plane = without_normals(testing::sample_plane(10000, 1.0, 1.0, 50));
  testing::add_noise(plane, 0.002, 51);
  const SingularityResult sp = run(plane);
  const double hp = 0.01;
  for (const Singularity& x : sp.singularities) {
    EXPECT_GT(std::max(std::abs(x.position.x()), std::abs(x.position.y())), 0.5 - 4 * hp) << describe(sp);
  }
}

TEST(Singularities, GenusTwoSumsToMinusEight) {
  const SingularityResult s = run(without_normals(testing::sample_double_torus(20000, 52)));
  EXPECT_EQ(s.count_plus - s.count_minus, -8) << describe(s);
  EXPECT_EQ(s.count_other, 0) << describe(s);
  PointCloud noisy = without_normals(testing::sample_double_torus(20000, 53));
  testing::add_noise(noisy, 0.002, 54);
  const SingularityResult sn = run(noisy);
  EXPECT_EQ(sn.count_plus - sn.count_minus, -8) << "noisy: " << describe(sn);
}

}  // namespace
}  // namespace quadcloud

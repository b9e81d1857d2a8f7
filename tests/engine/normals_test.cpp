#include "stages/normals.h"

#include <gtest/gtest.h>

#include <cmath>

#include "stages/field_pipeline.h"
#include "support/shapes.h"

namespace quadcloud {
namespace {

constexpr double kDeg = 180.0 / 3.14159265358979323846;

// Mean angle (degrees) between the normals and the outward radial direction; counts inward ones.
double mean_radial_error(const std::vector<Vec3>& points, const std::vector<Vec3>& normals, int* inward) {
  double sum = 0;
  *inward = 0;
  for (std::size_t i = 0; i < points.size(); ++i) {
    const double c = std::clamp(normals[i].dot(points[i].normalized()), -1.0, 1.0);
    if (c < 0) ++*inward;
    sum += std::acos(c) * kDeg;
  }
  return sum / points.size();
}

FieldResult run(const PointCloud& cloud) {
  StatusOr<FieldResult> r = compute_field(cloud);
  EXPECT_TRUE(r.is_ok()) << r.status().to_string();
  return r.is_ok() ? std::move(r).value() : FieldResult();
}

TEST(Normals, SphereRadialAndOutward) {
  PointCloud cloud = testing::sample_sphere(20000, 1.0, 11);
  cloud.normals.clear();
  const FieldResult r = run(cloud);
  int inward = 0;
  const double err = mean_radial_error(cloud.positions, r.normals, &inward);
  EXPECT_LT(err, 1.0) << "mean angular error " << err << " deg";
  EXPECT_EQ(inward, 0);
  EXPECT_EQ(r.orientation.components_closed, 1);
}

TEST(Normals, RandomlyFlippedInputNormalsAreNotTrustedForOrientation) {
  PointCloud cloud = testing::sample_sphere(20000, 1.0, 12);
  testing::flip_normals(cloud, 0.3, 13);
  const FieldResult r = run(cloud);
  int inward = 0;
  const double err = mean_radial_error(cloud.positions, r.normals, &inward);
  EXPECT_LT(err, 1.0) << err;
  EXPECT_EQ(inward, 0);
  EXPECT_TRUE(r.orientation.input_directions_used);
  EXPECT_FALSE(r.orientation.input_orientation_used);
}

TEST(Normals, NoisySphereStaysOutward) {
  PointCloud cloud = testing::sample_sphere(20000, 1.0, 14);
  cloud.normals.clear();
  testing::add_noise(cloud, 0.002, 15);
  const FieldResult r = run(cloud);
  int inward = 0;
  const double err = mean_radial_error(cloud.positions, r.normals, &inward);
  // Noise of 0.2% of the diagonal is ~30% of the spacing here: a few degrees of normal noise remain.
  EXPECT_LT(err, 7.5) << err;
  EXPECT_EQ(inward, 0);
}

TEST(Normals, TorusOutwardEverywhere) {
  PointCloud cloud = testing::sample_torus(20000, 1.0, 0.4, 16);
  cloud.normals.clear();
  const FieldResult r = run(cloud);
  int inward = 0;
  double sum = 0;
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    const Vec3& p = cloud.positions[i];
    const Vec3 ring = Vec3(p.x(), p.y(), 0).normalized();
    const Vec3 radial = (p - ring).normalized();
    const double c = r.normals[i].dot(radial);
    if (c < 0) ++inward;
    sum += std::acos(std::clamp(c, -1.0, 1.0)) * kDeg;
  }
  EXPECT_EQ(inward, 0);
  EXPECT_LT(sum / cloud.size(), 1.0);
}

TEST(Normals, OpenPlaneFollowsConsistentInputSign) {
  PointCloud cloud = testing::sample_plane(5000, 1.0, 1.0, 17);
  for (Vec3& nn : cloud.normals) nn = -nn;  // the input says -z, consistently
  const FieldResult r = run(cloud);
  EXPECT_TRUE(r.orientation.input_orientation_used);
  for (const Vec3& nn : r.normals) ASSERT_LT(nn.z(), -0.99);
}

}  // namespace
}  // namespace quadcloud

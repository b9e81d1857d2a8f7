#include "stages/surface_projection.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "support/shapes.h"

namespace quadcloud {
namespace {

// Points near the unit sphere: random directions at radius 1 +- `spread`.
std::vector<Vec3> near_sphere(int n, double spread, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> g(0, 1);
  std::uniform_real_distribution<double> u(-spread, spread);
  std::vector<Vec3> pts;
  for (int i = 0; i < n; ++i) {
    const Vec3 d = Vec3(g(rng), g(rng), g(rng)).normalized();
    pts.push_back(d * (1 + u(rng)));
  }
  return pts;
}

double torus_distance(const Vec3& p, double R, double r) {
  return std::abs(std::hypot(std::hypot(p.x(), p.y()) - R, p.z()) - r);
}

TEST(SurfaceProjectionTest, SphereQuadricIsAccurate) {
  const PointCloud cloud = testing::sample_sphere(20000, 1.0, 1);
  StatusOr<KnnIndex> index = KnnIndex::build(cloud.positions);
  ASSERT_TRUE(index.is_ok());
  const std::vector<Vec3> pts = near_sphere(2000, 0.05, 2);
  StatusOr<std::vector<Vec3>> quadric = project_to_surface(*index, pts);
  StatusOr<std::vector<Vec3>> plane = project_to_surface(*index, pts, {.quadric = false});
  ASSERT_TRUE(quadric.is_ok() && plane.is_ok()) << quadric.status().to_string();
  double err_quadric = 0, err_plane = 0, err_in = 0;
  for (std::size_t i = 0; i < pts.size(); ++i) {
    err_in = std::max(err_in, std::abs(pts[i].norm() - 1));
    err_quadric = std::max(err_quadric, std::abs((*quadric)[i].norm() - 1));
    err_plane = std::max(err_plane, std::abs((*plane)[i].norm() - 1));
    // Projection moves along the normal, not sideways.
    EXPECT_GT((*quadric)[i].normalized().dot(pts[i].normalized()), 0.9999);
  }
  EXPECT_GT(err_in, 0.04);
  EXPECT_LT(err_quadric, 2e-4);  // spacing of the cloud is about 0.025
  EXPECT_LT(err_plane, 3e-3);
  EXPECT_LT(err_quadric, err_plane);
}

TEST(SurfaceProjectionTest, TorusWithNoiseStaysClose) {
  PointCloud cloud = testing::sample_torus(40000, 1.0, 0.4, 3);
  testing::add_noise(cloud, 0.002, 4);  // sigma ~ 0.006
  StatusOr<KnnIndex> index = KnnIndex::build(cloud.positions);
  ASSERT_TRUE(index.is_ok());
  const PointCloud probes = testing::sample_torus(2000, 1.0, 0.43, 5);  // 0.03 off the surface
  StatusOr<std::vector<Vec3>> out = project_to_surface(*index, probes.positions, {.k = 30});
  ASSERT_TRUE(out.is_ok());
  double rms = 0, rms_cloud = 0;
  for (const Vec3& p : *out) rms += std::pow(torus_distance(p, 1.0, 0.4), 2);
  for (const Vec3& p : cloud.positions) rms_cloud += std::pow(torus_distance(p, 1.0, 0.4), 2);
  rms = std::sqrt(rms / out->size());
  rms_cloud = std::sqrt(rms_cloud / cloud.size());
  // The fit averages the noise out: closer to the true surface than the cloud's own points.
  EXPECT_LT(rms, 0.6 * rms_cloud) << rms << " vs cloud " << rms_cloud;
}

TEST(SurfaceProjectionTest, PointsOnTheSurfaceStayPut) {
  const PointCloud cloud = testing::sample_plane(5000, 2.0, 2.0, 6);
  StatusOr<KnnIndex> index = KnnIndex::build(cloud.positions);
  ASSERT_TRUE(index.is_ok());
  std::vector<Vec3> pts{Vec3(0, 0, 0), Vec3(0.3, -0.2, 0), Vec3(0.5, 0.5, 0.1)};
  StatusOr<std::vector<Vec3>> out = project_to_surface(*index, pts);
  ASSERT_TRUE(out.is_ok());
  EXPECT_LT(((*out)[0] - pts[0]).norm(), 1e-9);
  EXPECT_LT(((*out)[1] - pts[1]).norm(), 1e-9);
  EXPECT_LT(((*out)[2] - Vec3(0.5, 0.5, 0)).norm(), 1e-9);
}

// The points are projected in spatial order and each round's search is bounded by the last round's
// neighbours: neither may change a result. Each point alone, and a run of 2 rounds against 1 round
// fed back (the second round's search unbounded), all on a lattice whose neighbourhoods tie.
TEST(SurfaceProjectionTest, OrderAndBoundedRoundsChangeNoResult) {
  std::vector<Vec3> lattice;
  for (int x = 0; x < 60; ++x) {
    for (int y = 0; y < 60; ++y) lattice.emplace_back(0.1 * x, 0.1 * y, 0.02 * std::sin(x) * std::cos(0.7 * y));
  }
  StatusOr<KnnIndex> index = KnnIndex::build(lattice);
  ASSERT_TRUE(index.is_ok());
  std::vector<Vec3> pts;
  for (int i = 0; i < 3000; ++i) {  // scattered, not in spatial order
    const int j = (i * 1237) % 3000;
    pts.emplace_back(0.5 + 0.00165 * j, 0.5 + 0.0016 * ((j * 7) % 3000), 0.05 * ((j % 5) - 2));
  }
  for (const SurfaceProjectionOptions options :
       {SurfaceProjectionOptions{.iterations = 2}, SurfaceProjectionOptions{.radius = 0.25, .max_k = 40, .iterations = 2},
        SurfaceProjectionOptions{.k = 12, .radius = 0.1, .max_k = 64, .iterations = 2, .quadric = false}}) {
    StatusOr<std::vector<Vec3>> all = project_to_surface(*index, pts, options);
    ASSERT_TRUE(all.is_ok());
    SurfaceProjectionOptions one = options;
    one.iterations = 1;
    StatusOr<std::vector<Vec3>> first = project_to_surface(*index, pts, one);
    ASSERT_TRUE(first.is_ok());
    StatusOr<std::vector<Vec3>> second = project_to_surface(*index, *first, one);
    ASSERT_TRUE(second.is_ok());
    int rounds_of_two = 0;
    for (std::size_t i = 0; i < pts.size(); ++i) {
      StatusOr<std::vector<Vec3>> alone = project_to_surface(*index, {pts[i]}, options);
      ASSERT_TRUE(alone.is_ok());
      ASSERT_EQ((*alone)[0], (*all)[i]) << "point " << i << " radius " << options.radius;
      // The run of 2 stops after 1 when the first round moved the point under 1e-7 of the fit radius.
      if ((*first)[i] != pts[i] && (*all)[i] != (*first)[i]) {
        ++rounds_of_two;
        ASSERT_EQ((*all)[i], (*second)[i]) << "point " << i << " radius " << options.radius;
      }
    }
    EXPECT_GT(rounds_of_two, 2500);
  }
}

class CancelAtOnce : public Progress {
 public:
  bool cancelled() const override { return true; }
};

TEST(SurfaceProjectionTest, RejectsBadArgumentsAndCancels) {
  const PointCloud cloud = testing::sample_sphere(1000, 1.0, 7);
  StatusOr<KnnIndex> index = KnnIndex::build(cloud.positions);
  ASSERT_TRUE(index.is_ok());
  const std::vector<Vec3> pts{Vec3(1, 0, 0)};
  EXPECT_EQ(project_to_surface(*index, pts, {.k = 2}).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(project_to_surface(*index, pts, {.iterations = 0}).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(project_to_surface(*index, {Vec3(NAN, 0, 0)}).status().code(), StatusCode::kInvalidArgument);
  CancelAtOnce cancel;
  EXPECT_EQ(project_to_surface(*index, pts, {}, &cancel).status().code(), StatusCode::kCancelled);
}

}  // namespace
}  // namespace quadcloud

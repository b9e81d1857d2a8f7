#include "stages/subsample.h"

#include <gtest/gtest.h>

#include <cmath>

#include "stages/knn_graph.h"
#include "support/shapes.h"

namespace quadcloud {
namespace {

// Minimum distance between two samples, and the largest distance from a cloud point to its sample.
struct SpacingFacts {
  double min_pair = 0;
  double max_cover = 0;
};

SpacingFacts spacing_facts(const PointCloud& cloud, const std::vector<int32_t>& samples) {
  std::vector<Vec3> pts;
  for (int32_t i : samples) pts.push_back(cloud.positions[i]);
  StatusOr<KnnIndex> index = KnnIndex::build(pts);
  EXPECT_TRUE(index.is_ok());
  SpacingFacts facts{1e300, 0};
  std::vector<int32_t> nb(2);
  std::vector<double> d2(2);
  for (const Vec3& p : pts) {
    index->knn(p, 2, nb, d2);
    facts.min_pair = std::min(facts.min_pair, std::sqrt(d2[1]));
  }
  for (const Vec3& p : cloud.positions) {
    index->knn(p, 1, nb, d2);
    facts.max_cover = std::max(facts.max_cover, std::sqrt(d2[0]));
  }
  return facts;
}

TEST(SubsampleTest, SphereSamplesAreSpacedAndCoverTheCloud) {
  const PointCloud cloud = testing::sample_sphere(20000, 1.0, 7);
  for (double s : {0.05, 0.1, 0.2}) {
    StatusOr<std::vector<int32_t>> samples = subsample_poisson(cloud, {.spacing = s});
    ASSERT_TRUE(samples.is_ok()) << samples.status().to_string();
    const SpacingFacts facts = spacing_facts(cloud, *samples);
    EXPECT_GE(facts.min_pair, s) << "s=" << s;
    EXPECT_LE(facts.max_cover, s) << "s=" << s;
    // A greedy maximal Poisson-disk set has one sample per 0.87 s^2 (hexagonal packing) to about
    // 1.44 s^2 (random sequential order) of area; a discrete input adds a little.
    const double per_sample = 4 * M_PI / static_cast<double>(samples->size()) / (s * s);
    EXPECT_GT(per_sample, 0.87) << "s=" << s;
    EXPECT_LT(per_sample, 1.9) << "s=" << s;
  }
}

TEST(SubsampleTest, IsDeterministic) {
  const PointCloud cloud = testing::sample_torus(30000, 1.0, 0.4, 3);
  StatusOr<std::vector<int32_t>> a = subsample_poisson(cloud, {.spacing = 0.07});
  StatusOr<std::vector<int32_t>> b = subsample_poisson(cloud, {.spacing = 0.07});
  ASSERT_TRUE(a.is_ok() && b.is_ok());
  EXPECT_EQ(*a, *b);
}

TEST(SubsampleTest, KeepsBothSidesOfAThinPlate) {
  // Two sheets 0.02 apart with opposite normals, sampled at spacing 0.1.
  PointCloud top = testing::sample_plane(8000, 1.0, 1.0, 1);
  PointCloud cloud = top;
  for (std::size_t i = 0; i < top.size(); ++i) {
    cloud.positions.push_back(top.positions[i] - Vec3(0, 0, 0.02));
    cloud.normals.push_back(-top.normals[i]);
  }
  StatusOr<std::vector<int32_t>> samples = subsample_poisson(cloud, {.spacing = 0.1});
  ASSERT_TRUE(samples.is_ok());
  int upper = 0, lower = 0;
  for (int32_t i : *samples) (cloud.positions[i].z() > -0.01 ? upper : lower)++;
  EXPECT_GT(upper, 50);
  EXPECT_NEAR(static_cast<double>(lower) / upper, 1.0, 0.2);
  // Without normals the lower sheet is covered by the upper one.
  cloud.normals.clear();
  samples = subsample_poisson(cloud, {.spacing = 0.1});
  ASSERT_TRUE(samples.is_ok());
  EXPECT_LT(samples->size(), static_cast<std::size_t>(upper + lower) * 2 / 3);
}

TEST(SubsampleTest, RejectsBadArguments) {
  const PointCloud cloud = testing::sample_sphere(100, 1.0, 1);
  EXPECT_EQ(subsample_poisson(cloud, {.spacing = 0}).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(subsample_poisson(cloud, {.spacing = NAN}).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(subsample_poisson(cloud, {.spacing = 1e-9}).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(subsample_poisson(PointCloud{}, {.spacing = 0.1}).status().code(), StatusCode::kDegenerateInput);
}

class CancelAtOnce : public Progress {
 public:
  bool cancelled() const override { return true; }
};

TEST(SubsampleTest, Cancels) {
  const PointCloud cloud = testing::sample_sphere(1000, 1.0, 1);
  CancelAtOnce cancel;
  EXPECT_EQ(subsample_poisson(cloud, {.spacing = 0.1}, &cancel).status().code(), StatusCode::kCancelled);
}

}  // namespace
}  // namespace quadcloud

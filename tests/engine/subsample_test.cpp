#include "stages/subsample.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <numeric>
#include <random>

#include "morton.h"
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

// The definition, by brute force: points in Morton order of their cell (ties by index), each kept
// when no kept point with a compatible normal lies closer than s.
std::vector<int32_t> greedy_reference(const PointCloud& cloud, double s, double max_normal_angle_deg) {
  const BoundingBox box = bounding_box(cloud.positions);
  std::vector<std::pair<uint64_t, int32_t>> order;
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    const Vec3 g = (cloud.positions[i] - box.min) / s;
    order.emplace_back(morton_code(static_cast<int64_t>(g.x()), static_cast<int64_t>(g.y()), static_cast<int64_t>(g.z())),
                       static_cast<int32_t>(i));
  }
  std::sort(order.begin(), order.end());
  const double min_cos = std::cos(max_normal_angle_deg * M_PI / 180);
  std::vector<int32_t> kept;
  for (const auto& [code, i] : order) {
    bool suppressed = false;
    for (int32_t j : kept) {
      if ((cloud.positions[j] - cloud.positions[i]).squaredNorm() >= s * s) continue;
      if (cloud.has_normals() && cloud.normals[j].dot(cloud.normals[i]) < min_cos) continue;
      suppressed = true;
      break;
    }
    if (!suppressed) kept.push_back(i);
  }
  return kept;
}

TEST(SubsampleTest, IsTheGreedyDefinitionOnDenseAndSparseGrids) {
  // Clusters of 8 points over a sphere, shuffled: at s = 0.1 the cells are a dense grid, at
  // s = 0.012 (over 2M cells) a hash table of the occupied ones.
  const PointCloud centres = testing::sample_sphere(400, 1.0, 5);
  PointCloud cloud;
  std::mt19937_64 rng(2);
  std::uniform_real_distribution<double> u(-0.01, 0.01);
  for (std::size_t c = 0; c < centres.size(); ++c) {
    for (int k = 0; k < 8; ++k) {
      cloud.positions.push_back(centres.positions[c] + Vec3(u(rng), u(rng), u(rng)));
      cloud.normals.push_back((k % 4 == 3 ? -1.0 : 1.0) * centres.normals[c]);
    }
  }
  std::vector<std::size_t> perm(cloud.size());
  std::iota(perm.begin(), perm.end(), 0);
  std::shuffle(perm.begin(), perm.end(), rng);
  PointCloud shuffled;
  for (std::size_t i : perm) {
    shuffled.positions.push_back(cloud.positions[i]);
    shuffled.normals.push_back(cloud.normals[i]);
  }
  for (double s : {0.1, 0.012}) {
    for (bool normals : {false, true}) {
      PointCloud c = shuffled;
      if (!normals) c.normals.clear();
      StatusOr<std::vector<int32_t>> samples = subsample_poisson(c, {.spacing = s});
      ASSERT_TRUE(samples.is_ok());
      EXPECT_EQ(*samples, greedy_reference(c, s, SubsampleOptions().max_normal_angle_deg))
          << "s=" << s << " normals=" << normals;
    }
  }
}

TEST(MortonTest, OrderByCodeIsByCodeThenIndex) {
  // Codes of up to 32 bits take the packed path, wider ones the pairs; both with many equal codes.
  std::mt19937_64 rng(7);
  for (const int bits : {6, 24, 32, 40, 63}) {
    std::vector<uint64_t> code(50000);
    for (uint64_t& c : code) c = (rng() >> (64 - bits)) & ~uint64_t{3};
    code[123] = (uint64_t{1} << (bits - 1)) | 1;  // the top bit set
    std::vector<int32_t> expected(code.size());
    std::iota(expected.begin(), expected.end(), 0);
    std::stable_sort(expected.begin(), expected.end(), [&](int32_t a, int32_t b) { return code[a] < code[b]; });
    EXPECT_EQ(order_by_code(code), expected) << bits << " bits";
  }
  EXPECT_TRUE(order_by_code({}).empty());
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

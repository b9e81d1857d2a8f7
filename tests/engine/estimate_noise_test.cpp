// estimate_noise() against curvature (issue 13): a sparse torus of small tube radius, its tube only a
// few point spacings across, with noise, read near the truth; clean, read as clean.
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <vector>

#include "knn_index.h"
#include "stages/estimate.h"
#include "support/shapes.h"

namespace quadcloud {
namespace {

struct TubeCase {
  int points;
  double tube_spacings;   // tube radius, in point spacings
  double noise_spacings;  // Gaussian noise per coordinate, in point spacings
};

class SparseThinTorusNoise : public ::testing::TestWithParam<TubeCase> {};

// A torus R = 1 of tube radius a = m spacings: spacing s = sqrt(4 pi^2 R a / n), so a = m^2 4 pi^2 / n.
// On main (before the bent-scale rule) the 0.5-spacing cases read 3.3-4.3 times the truth at the
// largest scale (the neighbourhoods bend round the tube) and the 3000-point cloud of fused tori of
// tube radius 3 spacings was refused as too noisy to mesh.
TEST_P(SparseThinTorusNoise, ReadsTheNoiseNotTheTube) {
  const TubeCase c = GetParam();
  const double a = c.tube_spacings * c.tube_spacings * 4 * M_PI * M_PI / c.points;
  const double spacing = std::sqrt(4 * M_PI * M_PI * a / c.points);
  PointCloud cloud = testing::sample_torus(c.points, 1.0, a, 17);
  const double sigma = c.noise_spacings * spacing;
  std::mt19937_64 rng(23);
  std::normal_distribution<double> g(0.0, 1.0);
  if (sigma > 0) {
    for (Vec3& p : cloud.positions) p += sigma * Vec3(g(rng), g(rng), g(rng));
  }
  StatusOr<KnnIndex> index = KnnIndex::build(cloud.positions);
  ASSERT_TRUE(index.is_ok());
  const NoiseEstimate e = estimate_noise(*index);
  const double measured_spacing = estimate_sampling(*index).spacing_median;
  if (sigma == 0) {
    EXPECT_LT(e.sigma, 0.1 * measured_spacing) << "a clean sparse torus read as noisy: sigma " << e.sigma;
    EXPECT_LT(e.sigma, kNoiseSignificantSpacings * measured_spacing);
  } else {
    EXPECT_GT(e.sigma, 0.7 * sigma) << "estimate " << e.sigma << " for " << sigma;
    EXPECT_LT(e.sigma, 1.3 * sigma) << "estimate " << e.sigma << " for " << sigma;
  }
}

INSTANTIATE_TEST_SUITE_P(Tubes, SparseThinTorusNoise,
                         ::testing::Values(TubeCase{3000, 3, 0}, TubeCase{3000, 3, 0.5}, TubeCase{3000, 3, 1.0},
                                           TubeCase{2000, 3, 0}, TubeCase{2000, 3, 0.5}, TubeCase{2000, 3, 1.0},
                                           TubeCase{10000, 3, 0.5}, TubeCase{3000, 2.5, 0}),
                         [](const ::testing::TestParamInfo<TubeCase>& info) {
                           const TubeCase& c = info.param;
                           return "n" + std::to_string(c.points) + "_tube" +
                                  std::to_string(static_cast<int>(c.tube_spacings * 10)) + "_noise" +
                                  std::to_string(static_cast<int>(c.noise_spacings * 100));
                         });

}  // namespace
}  // namespace quadcloud

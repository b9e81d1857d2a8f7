// `noise_probe FILE.xyz [TRUE_SIGMA]`: estimate_noise() alone on a cloud (one "x y z" line a point):
// the point spacing (estimate_sampling), the estimated sigma (and in spacings; against TRUE_SIGMA
// when given), the scale used, the per-scale median residual / radius, the kurtosis and the thinning.
// The yardstick of bench/README.md's "noise against curvature" table.
#include <cstdio>
#include <cstdlib>
#include <vector>

#include "knn_index.h"
#include "stages/estimate.h"

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: noise_probe FILE.xyz [TRUE_SIGMA]\n");
    return 2;
  }
  std::FILE* f = std::fopen(argv[1], "r");
  if (!f) {
    std::fprintf(stderr, "noise_probe: cannot open %s\n", argv[1]);
    return 1;
  }
  std::vector<quadcloud::Vec3> pts;
  double x, y, z;
  while (std::fscanf(f, "%lf %lf %lf", &x, &y, &z) == 3) pts.emplace_back(x, y, z);
  std::fclose(f);
  const double truth = argc > 2 ? std::atof(argv[2]) : 0;
  quadcloud::StatusOr<quadcloud::KnnIndex> index = quadcloud::KnnIndex::build(std::move(pts));
  if (!index.is_ok()) {
    std::fprintf(stderr, "noise_probe: a non-finite coordinate\n");
    return 1;
  }
  const quadcloud::SamplingEstimate s = quadcloud::estimate_sampling(*index);
  const quadcloud::NoiseEstimate e = quadcloud::estimate_noise(*index);
  std::printf("n %zu spacing %.4g sigma %.4g (%.3g spacings)", index->size(), s.spacing_median, e.sigma,
              e.sigma / s.spacing_median);
  if (truth > 0) std::printf(" true %.4g ratio %.3g", truth, e.sigma / truth);
  std::printf(" scale %d thin %g kurt %.2f |", e.scale, e.thinning, e.kurtosis);
  for (int i = 0; i < quadcloud::kNoiseScaleCount; ++i) {
    if (e.radius[i] > 0) std::printf(" k%d %.3g/%.3g", quadcloud::kNoiseScales[i], e.residual[i], e.radius[i]);
  }
  std::printf("\n");
  return 0;
}

// Subsampling: a deterministic Poisson-disk-like subset of a point cloud at a given spacing.
//
// Stage 7-9 support (ENGINE.md "Solve on a resolution set by the target quad size"): the surrogate
// triangulation, the cut, the parameterization and the extraction run on these samples, so their
// cost follows the output size, not the input point count.
#pragma once

#include <cstdint>
#include <vector>

#include "quadcloud/engine/point_cloud.h"
#include "quadcloud/engine/progress.h"
#include "quadcloud/engine/status.h"

namespace quadcloud {

struct SubsampleOptions {
  double spacing = 0;  // input units; minimum distance between two samples, must be > 0
  // With normals: a sample only suppresses points whose normal is within this angle of its own, so
  // both sides of a part thinner than `spacing` keep samples. Degrees; >= 180 ignores normals.
  double max_normal_angle_deg = 100;
};

// Greedy maximal Poisson-disk subsample: points are visited in Morton order of a grid of cell size
// `spacing` (ties by index) and a point is kept when no kept point lies within `spacing` of it (with
// a compatible normal). Every input point ends up within `spacing` of a sample (of a compatible one
// when normals are used), and no two compatible samples are closer than `spacing`.
// Returns sorted-by-visit indices into `cloud`. Deterministic; O(N log N) (the sort), O(N) otherwise.
// Errors: kInvalidArgument for spacing <= 0 or non-finite, kDegenerateInput for an empty cloud,
// kCancelled through `progress` (stage "subsample").
StatusOr<std::vector<int32_t>> subsample_poisson(const PointCloud& cloud, const SubsampleOptions& options,
                                                 Progress* progress = nullptr);

}  // namespace quadcloud

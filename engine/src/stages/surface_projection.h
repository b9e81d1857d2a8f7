// Projection onto the point-set surface: where the final mesh vertices go (ENGINE.md stage 9,
// "Positions: interpolate, then project onto the point-set surface (MLS or jet)").
#pragma once

#include <vector>

#include "quadcloud/engine/point_cloud.h"
#include "quadcloud/engine/progress.h"
#include "quadcloud/engine/status.h"
#include "stages/knn_graph.h"

namespace quadcloud {

struct SurfaceProjectionOptions {
  int k = 20;             // nearest cloud points in each local fit (3..256; >= 6 for the quadric)
  double radius = 0;      // input units: if > 0, fit over the cloud points within this distance instead
                          // (at least k, at most max_k nearest of them): a fit scale for noisy clouds
  int max_k = 256;        // cap on the fit points with `radius` or a normal filter (k..256)
  int iterations = 3;     // fit-and-project rounds per point (>= 1); stops early once it moves < 1e-7 h
  bool quadric = true;    // true: fit a height quadric over the tangent plane (a 2-jet); false: the plane
  double max_normal_angle_deg = 90;  // with point and cloud normals: cloud points whose normal differs more
                                     // from the point's are left out of its fit (the far side of a thin part)
};

// Projected points with the unit normal of their last local fit.
struct SurfaceFrames {
  std::vector<Vec3> positions;  // input units
  std::vector<Vec3> normals;    // unit; along the fit's weighted cloud normals when those are given,
                                // else of arbitrary sign
};

// Moves every point of `points` onto the local surface of the cloud indexed by `index` (a KnnIndex
// over the cloud's positions): fit a Gaussian-weighted plane (PCA) to its k nearest cloud points,
// then a weighted height quadric over that plane, and take the point of the fit above the point's
// projection; repeat from there. Points farther than the fit's radius from its centre fall back to
// the plane. Returns one position per input point, input units. Parallel; deterministic.
// Errors: kInvalidArgument (bad options, empty index, non-finite point), kCancelled
// (stage "surface_projection").
StatusOr<std::vector<Vec3>> project_to_surface(const KnnIndex& index, const std::vector<Vec3>& points,
                                               const SurfaceProjectionOptions& options = {},
                                               Progress* progress = nullptr);

// Same, also giving the fit's normal at each projected point, oriented along the fit's weighted sum
// of `cloud_normals` (empty, or one per index point; then the sign is arbitrary). With both
// `cloud_normals` and `point_normals` (one per point), a point's fit only uses cloud points whose
// normal is within options.max_normal_angle_deg of its own.
StatusOr<SurfaceFrames> project_to_surface_frames(const KnnIndex& index, const std::vector<Vec3>& cloud_normals,
                                                  const std::vector<Vec3>& points,
                                                  const std::vector<Vec3>& point_normals,
                                                  const SurfaceProjectionOptions& options = {},
                                                  Progress* progress = nullptr);

}  // namespace quadcloud

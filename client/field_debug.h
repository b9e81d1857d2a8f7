// Debug output of stages 2-6 (`quadcloud field --debug-dir`) as PLY files that MeshLab opens: the
// points and the singularities through the engine's io/, the cross field as line segments.
#pragma once

#include <string>

#include "quadcloud/engine/point_cloud.h"
#include "quadcloud/engine/status.h"
#include "stages/field_pipeline.h"

namespace quadcloud {

struct FieldDebugOptions {
  int64_t max_crosses = 200000;  // at most this many crosses are written (every k-th point beyond)
  double cross_size = 0.8;       // half-length of a cross arm, in local spacings
};

// Writes into `directory` (created if missing):
//   field_points.ply         the points with their normals, coloured by anisotropy (grey = isotropic, red = salient)
//   field_cross.ply          the cross field as line segments (vertex + edge elements), d1 red, n x d1 green
//   field_singularities.ply  the singularities as points: +1/4 red, -1/4 blue, other indices green
// `cloud` is the cloud compute_field ran on. kIoError when a file cannot be written.
Status write_field_debug(const std::string& directory, const PointCloud& cloud, const FieldResult& result,
                         const FieldDebugOptions& options = {});

}  // namespace quadcloud

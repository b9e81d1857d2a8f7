// The working cloud of stages 2-6, and the normals it gives back to the full cloud.
//
// The field needs a few points per quad edge, not every point of a dense scan, so a cloud much
// denser than that is thinned (Poisson-disk, input points kept as they are); on a noisy cloud the
// working points are projected onto local fits of the full cloud. Once the field stages have oriented
// the working normals, every point of the full cloud takes the normal of its nearest working point:
// the surrogate samples the full cloud, whose density its surface fits and hole tests need (they refit
// the normals; these orient them). Where the working neighbourhoods reach across a thin part to the
// other side of the surface, the full cloud's normals are refit (refit_thin_parts, normals.h).
#pragma once

#include <cstdint>
#include <optional>
#include <vector>

#include "knn_index.h"
#include "quadcloud/engine/diagnostics.h"
#include "quadcloud/engine/point_cloud.h"
#include "quadcloud/engine/progress.h"
#include "quadcloud/engine/status.h"
#include "stages/field_pipeline.h"
#include "stages/normals.h"

namespace quadcloud {

// The field stages work on points this fraction of the target edge length apart ...
constexpr double kWorkingSpacingPerEdge = 0.5;
// ... when the input is at least this much denser (in spacing); else on all points.
constexpr double kThinningDensityRatio = 1.5;
// Thin parts: a working point is thin when the full cloud has another side of the surface across
// it, closer than this many target edges (the working neighbourhoods reach about that far) ...
constexpr double kThinPartRadiusPerEdge = 1.0;
// ... and farther than this many point spacings along its normal;
constexpr double kThinPartMinOffsetInSpacings = 1.5;
// working points this close to a thin one are refit with it and give it its orientation.
constexpr double kThinPartMarginPerEdge = 1.0;
// Full-cloud points this many target edges from a working point on an acute crease are near it
// (OrientedCloud::crease: the surrogate keeps their own normals where its fit turns, and fills slits
// along them).
constexpr double kCreaseReachPerEdge = 1.0;
// A noisy cloud's working points are projected onto fits of at most this many full-cloud points.
constexpr int kNoiseFitMaxNeighbours = 128;

// The full cloud the working cloud is made from: its points (normalized), their search tree, its
// median point spacing, and whether it is noisy (then `noise_fit_radius` > 0: the radius of the fits
// that denoise the working points, same units).
struct FullCloud {
  const PointCloud& points;
  const KnnIndex& index;
  double spacing = 0;
  bool noisy = false;
  double noise_fit_radius = 0;
};

// The points of `cloud` (and their normals) at `keep`, in index order.
PointCloud subset(const PointCloud& cloud, std::vector<int32_t> keep);

// The working spacing at target edge `h`: kWorkingSpacingPerEdge h when the cloud is at least
// kThinningDensityRatio times denser than that (a noisy one: denser at all), else 0 (every point).
double working_spacing(const FullCloud& cloud, double h);

// The full cloud thinned to Poisson-disk `spacing` (0: every point), on a noisy cloud projected onto
// the fits over its noise_fit_radius. Errors: those of subsample_poisson and project_to_surface.
StatusOr<PointCloud> make_working_cloud(const FullCloud& cloud, double spacing, Progress* progress);

// The field options of a working cloud meshed at target edge `h`: a clean cloud's thin parts (the
// full cloud across a working point within kThinPartRadiusPerEdge h) are oriented last.
FieldOptions working_field_options(const FullCloud& cloud, double h);

// The full cloud with oriented normals.
struct OrientedCloud {
  PointCloud cloud;                      // the full cloud's points with unit normals
  std::vector<int32_t> nearest_working;  // per full-cloud point: its working point
  bool thin_parts_refit = false;         // refit_thin_parts ran (clean clouds)
  std::vector<uint8_t> crease;           // per full-cloud point: within kCreaseReachPerEdge target edges of a
                                         // working point on an acute crease (empty when there is none)
  ThinPartReport thin;
  // "thin_part_working_points", "thin_part_points_refit", "thin_part_points_flipped" (when refit).
  void export_to(Diagnostics& diag) const;
};

// Each full-cloud point's nearest point of `working`, and the tree over `working` when it is not the
// full cloud itself: the first half of transfer_normals, from the positions alone, so that it can
// run beside compute_field_normals. Errors: those of KnnIndex::build.
struct WorkingNearest {
  std::vector<int32_t> nearest;
  std::optional<KnnIndex> index;
};
StatusOr<WorkingNearest> nearest_working_points(const FullCloud& cloud, const PointCloud& working);

// Every full-cloud point takes the normal of its nearest point of `working` (the points the field
// result `field` of compute_field_normals was computed on; `nearest` from nearest_working_points);
// on a clean cloud the normals are then refit around thin parts with the margin of target edge `h`.
// Errors: those of refit_thin_parts.
StatusOr<OrientedCloud> transfer_normals(const FullCloud& cloud, WorkingNearest nearest, const FieldResult& field,
                                         double h);
// Both halves in turn. Errors: those of KnnIndex::build and refit_thin_parts.
StatusOr<OrientedCloud> transfer_normals(const FullCloud& cloud, const PointCloud& working, const FieldResult& field,
                                         double h);

}  // namespace quadcloud

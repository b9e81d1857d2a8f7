// Two sheets closer than the sampling resolves, told apart point by point (issue 13). A cloud whose
// fit residuals are bimodal (estimate.h, lies_on_two_sheets: two parallel sheets 2 point spacings
// apart) has neighbourhoods that straddle both sheets, but the offsets of a neighbourhood along its
// fitted normal split into two clusters at +-gap/2 there. split_sheets() keeps, of each point's
// neighbours, those on its own side (the same cluster as the point), joins points that keep each
// other, and takes the pieces that result as the sheets; quadrangulate() then meshes each sheet on
// its own, where every neighbourhood of the pipeline is one sheet's. Where the sheets meet (a thin
// closed part, a fold) the neighbourhoods there are one-sided and join them: one piece, no split.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

#include "knn_index.h"
#include "stages/estimate.h"
#include "quadcloud/engine/progress.h"
#include "quadcloud/engine/status.h"

namespace quadcloud {

// Neighbours per point whose offsets are split. Of the 24 nearest of a point on one of two sheets 2
// spacings apart a quarter lie on the other sheet (many points' 24 then read as one sheet, and join
// the sheets), of the 48 nearest 37%.
constexpr int kSheetNeighbours = 48;
// A neighbourhood straddles two sheets when its offsets along the fitted normal split into two
// clusters, each of at least kSheetMinClusterShare of the neighbours, whose means lie at least
// kSheetSeparation pooled in-cluster standard deviations apart. One noisy surface split at its mean
// gives clusters 2.7 deviations apart (a normal distribution's halves: means +-0.8 sigma, deviation
// 0.6 sigma); two flat sheets 2 spacings apart, hundreds. At 5, the sheets under Gaussian noise of
// 0.29 spacings per coordinate (gen_cloud sheets 60000 --noise 0.0012) did not come apart, at 4 they
// did; under 0.4 spacings they do not (nor at 96 neighbours with a sheet folded double kept whole).
constexpr double kSheetMinClusterShare = 0.1;
constexpr double kSheetSeparation = 4.0;
// A straddling neighbourhood's normal agrees with another's when they are within 25 degrees.
constexpr double kSheetNormalAgreement = 0.906;
// A piece is a sheet when it holds at least this share of the points; the points of smaller pieces
// go to the sheet of their nearest neighbour on their side that is in one.
constexpr double kSheetMinShare = 0.05;

// Residuals of kurtosis under estimate.h's kTwoSheetKurtosis whose scatter is under its noise
// threshold (kNoiseSignificantSpacings) but over this many point spacings may be two sheets too, and
// split_sheets() is tried on them (when they do not come apart, the cloud is meshed as before): the
// 3M-point sheets of gen_cloud, streamed and voxel-thinned to 262k points, read 0.34 spacings and
// kurtosis 1.42, and came out as one sheet. Clean clouds read under 0.06 spacings.
constexpr double kSheetTrySpacings = 0.15;
// ... and so may residuals of kurtosis under this, above kTwoSheetKurtosis: two layers that meet read
// there too (an ellipsoid flattened 100:1, its sides 1.1 spacings apart at the centre, 1.57 at 20k
// points, 1.94-2.1 at 5k-3k; 140:1 and 200:1, 1.88; the 60k sheets under 0.4 spacings of noise, 1.56),
// noise uniform across a slab 1.85-2.18, Gaussian noise 2.6-3.1 (gen_cloud's plane, saddle, sphere and
// torus at 0.14-0.99 spacings of it 2.62-3.06; the bench's noisy clouds 2.8-3.3). These are only
// tried: they are refused (kSheetStraddlingShare) or meshed apart on what the split reads point by point.
constexpr double kSheetTryKurtosis = 2.5;
inline bool may_lie_on_sheets(const NoiseEstimate& noise, double spacing) {
  return noise.kurtosis < kSheetTryKurtosis && noise.sigma > kSheetTrySpacings * spacing;
}

// A cloud whose split does not come apart but whose neighbourhoods mostly straddle two layers is two
// layers that meet (a thin closed part scanned on both sides, a fold) or that noise joins, closer
// than the sampling resolves: refused like lies_on_two_sheets() (meshed as one, it is one sheet for
// two: an ellipsoid flattened 100:1 came out a disc). Measured shares: 0.91-0.92 on 20k-point
// ellipsoids flattened 100:1 to 200:1 (0.85 at 3k points), 0.89 on the 60k sheets under 0.4 spacings
// of noise; noise uniform across a slab (kurtosis 1.85-2.18) 0.12-0.20; with the split run on every
// cloud, Gaussian noise on gen_cloud's plane, saddle, sphere and torus 0.003-0.022.
constexpr double kSheetStraddlingShare = 0.5;

struct SheetSplit {
  std::vector<std::vector<int32_t>> sheets;  // point indices of each sheet (ascending), largest first
  std::size_t straddling_points = 0;         // points whose neighbourhood straddles two sheets
  std::size_t reassigned_points = 0;         // points of smaller pieces given to a sheet
  std::size_t dropped_points = 0;            // points of smaller pieces with no sheet among their neighbours
};

// Sheets that each come (kSheetScanShare of their points) from scans of their own are one surface
// seen twice by misregistered scans, not sheets (`scan_of`: each point's scan, PointCloud::scan_index);
// two real sheets close together come from the same scans.
constexpr double kSheetScanShare = 0.9;
bool sheets_are_scans(const SheetSplit& split, const std::vector<uint32_t>& scan_of);

// The sheets of the points of `index`: one entry (every point) when they do not come apart.
StatusOr<SheetSplit> split_sheets(const KnnIndex& index, Progress* progress);

}  // namespace quadcloud

// Stage 3: normals. Unoriented estimation by PCA of each point's neighbourhood (refined by a jet fit), then a consistent
// orientation over every graph component: propagation over a minimum spanning tree weighted by
// 1 - |n_i . n_j| (Hoppe 1992), then one global sign per component (outward on closed surfaces).
#pragma once

#include <cstdint>
#include <vector>

#include "quadcloud/engine/point_cloud.h"
#include "quadcloud/engine/progress.h"
#include "quadcloud/engine/status.h"
#include "stages/knn_graph.h"

namespace quadcloud {

struct NormalOptions {
  int k = 16;                           // neighbours in the PCA fit (<= neighborhoods.k)
  bool jet = true;                      // refine the PCA normal by a quadratic height fit (order-2 jet)
  bool use_input_normals = true;        // consider the input's normals when it has them
  double input_agreement_deg = 20.0;    // an input normal's direction is used where it is this close to the fit
  double input_trust_fraction = 0.9;    // ... and only if at least this fraction of the cloud is that close
  double input_orientation_consistency = 0.95;  // input signs followed only if this fraction agree with propagation
  double closed_volume_ratio = 0.25;    // |sum (p-c).n a| / sum |(p-c).n| a above this: closed, make it outward
};

// Unit normals by PCA (smallest-eigenvalue eigenvector of the neighbourhood covariance), refined by an
// order-2 jet fit when options.jet; unoriented. `points` N, `neighborhoods` over the same points.
// Returns N unit vectors. If `projected` is given it receives each point moved along its normal onto
// its jet (a denoised copy of the points; the points themselves without the jet). kCancelled.
StatusOr<std::vector<Vec3>> estimate_normals(const std::vector<Vec3>& points, const Neighborhoods& neighborhoods,
                                             const NormalOptions& options, Progress* progress = nullptr,
                                             std::vector<Vec3>* projected = nullptr);

// What orientation did.
struct OrientationReport {
  bool input_directions_used = false;   // input normals replaced the fit where they agreed
  bool input_orientation_used = false;  // some component took its sign from the input's normals
  int components_closed = 0;            // components oriented outward by the signed-volume test
  int components_other = 0;             // open components: input vote or the farthest-point rule
  int64_t points_inconsistent = 0;      // points whose propagated normal disagrees with their input sign
};

// Orients `normals` (N unit vectors, modified in place) consistently over each component of `graph`
// (points of dropped components keep their fit, oriented away from the cloud's centroid). When
// `input_normals` is N long and trusted (see NormalOptions) its directions and signs are used.
// kInvalidArgument on mismatched sizes; kCancelled.
Status orient_normals(const std::vector<Vec3>& points, const KnnGraph& graph, const std::vector<double>& spacing,
                      const std::vector<Vec3>& input_normals, const NormalOptions& options,
                      std::vector<Vec3>& normals, OrientationReport* report = nullptr, Progress* progress = nullptr);

}  // namespace quadcloud

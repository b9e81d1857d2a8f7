// Stage 5: a smooth 4-RoSy cross field on the kNN graph, in one global solve of the power-vector
// form (Knoeppel et al. 2013): z_i = e^{4 i theta_i} in each point's tangent frame, parallel
// transport per edge by the offset angle between the edge's projections onto the two tangent planes
// (the seed paper's rule), smoothness plus a soft alignment to the principal directions where they
// are salient. The per-edge period jumps (matchings) are recovered after the solve.
#pragma once

#include <cstdint>
#include <vector>

#include "quadcloud/engine/point_cloud.h"
#include "quadcloud/engine/progress.h"
#include "quadcloud/engine/status.h"
#include "stages/curvature.h"
#include "stages/knn_graph.h"

namespace quadcloud {

struct CrossFieldOptions {
  double min_anisotropy = 0.15;   // below: the principal directions are not used (umbilic / flat)
  double full_anisotropy = 0.5;   // at and above: full alignment weight
  double min_coherence = 0.3;     // below: the principal directions are noise (PrincipalCurvature::coherence)
  double full_coherence = 0.7;    // at and above: full alignment weight
  double min_saliency = 0.02;     // |kappa1 - kappa2| * spacing (radians of normal turn per spacing) for full weight
  double regularization = 1e-6;   // epsilon of (L + epsilon * degree_mean * I) z = q; small = smoothest
  int solves = 3;                 // z = (L + eps)^-solves q: more = smoother, less tied to the principal directions
  int fallback_iterations = 12;   // inverse iterations toward the smoothest field when nothing is salient
  int fallback_unit_iterations = 5;  // then iterations z <- A^-1 (z / |z|) toward a field of unit crosses
  int32_t max_factored_unknowns = 6000;  // up to this: a sparse LDLT of the system; above: conjugate
                                         // gradients with a two-level preconditioner (same solution)
  int32_t max_direct_unknowns = 200000;  // above: solve on a coarse subset (recursively), carry the field to
                                         // all points and smooth it; 0 = always solve directly
  int prolongation_sweeps = 10;    // averaging sweeps after carrying a coarse field to the full resolution
};

// The field. Each point's tangent frame is (t1, t2) = (tangent_basis(n), n x tangent_basis(n)).
struct CrossField {
  std::vector<Vec3> d1;            // N unit tangent vectors, the 4-RoSy representative (d1, n x d1, -d1, ...)
  std::vector<double> angle;       // N angle of d1 in its frame, radians in [0, pi/2)
  std::vector<double> alignment_weight;  // N weight in [0, 1] of the principal-direction constraint
  // Per CSR entry e = (i -> j) of the graph: rotating d1_j by matching[e] * 90 degrees about n_j gives
  // the cross direction at j nearest to d1_i transported to j. matching[(j -> i)] = (4 - matching[e]) % 4.
  std::vector<uint8_t> matching;
  std::vector<double> transport;   // per CSR entry (i -> j): rho, angle in frame j = angle in frame i + rho
  double energy = 0;               // smoothness sum over edges |z_i - r_ij z_j|^2 / 2 of the unit field
  bool used_fallback = false;      // no salient point: the smoothest field (inverse iteration) was used
  int coarse_levels = 0;           // 0: solved directly on all points; k: solved k levels coarser and carried up
};

// Rotation angle (radians, in (-pi, pi]) taking angles in the frame of point a to the frame of point
// b along the edge a -> b: the difference of the edge's angles in the two tangent planes.
double transport_angle(const Vec3& pa, const Vec3& na, const Vec3& pb, const Vec3& nb);

// Solves the field on the active points of `graph` (inactive points get their frame's t1).
// `normals` oriented unit N, `curvature` N, `spacing` N. kInvalidArgument, kDegenerateInput (the
// solve failed), kCancelled.
StatusOr<CrossField> solve_cross_field(const std::vector<Vec3>& points, const std::vector<Vec3>& normals,
                                       const KnnGraph& graph, const std::vector<PrincipalCurvature>& curvature,
                                       const std::vector<double>& spacing, const CrossFieldOptions& options,
                                       Progress* progress = nullptr);

}  // namespace quadcloud

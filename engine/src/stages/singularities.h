// Stage 6: singularities of the cross field. A local surrogate triangulation (each point's
// tangent-plane Delaunay fan over its nearest neighbours on the same sheet; a triangle is kept when
// all three of its points' fans contain it) gives small cycles; the rotation index of the field around each kept
// triangle and around each small hole between kept triangles is summed from the per-edge angle
// changes and the transport holonomy. Nearby opposite pairs (noise) are cancelled.
#pragma once

#include <cstdint>
#include <vector>

#include "quadcloud/engine/point_cloud.h"
#include "quadcloud/engine/progress.h"
#include "quadcloud/engine/status.h"
#include "stages/cross_field.h"
#include "stages/knn_graph.h"

namespace quadcloud {

struct SingularityOptions {
  int fan_k = 14;                       // nearest neighbours considered for each point's fan (<= neighborhoods.k)
  double fan_max_normal_angle_deg = 100;  // fan neighbours with a normal further off are on another sheet
  double fan_max_plane_angle_deg = 60;    // fan neighbours whose offset leaves the tangent plane more: idem
  int max_hole_edges = 64;              // loops between kept triangles up to this many edges are measured;
                                        // longer ones only if none of their points is on an open boundary
  double cancel_distance_spacings = 3.0;  // +1/4 and -1/4 closer than this * local spacing cancel
};

struct Singularity {
  Vec3 position;        // centroid of the cycle's points, units of the points
  int index_quarters;   // rotation index in quarter turns: +1 = +1/4, -1 = -1/4, others possible
  int32_t nearest_point;  // a point of the cycle (index into the cloud)
};

struct SingularityResult {
  std::vector<Singularity> singularities;  // after cancellation
  int count_plus = 0;                      // index +1/4
  int count_minus = 0;                     // index -1/4
  int count_other = 0;                     // any other non-zero index
  int index_sum_quarters = 0;              // sum of indices in quarters; Poincare-Hopf: 4 chi on a closed surface
  int cancelled_pairs = 0;                 // +1/4 / -1/4 pairs removed as noise
  int64_t triangles = 0;                   // kept surrogate triangles
  int64_t holes_measured = 0;              // small holes whose cycle was measured
  int64_t holes_skipped = 0;               // long loops through open-boundary points (the cloud's boundaries)
  int64_t loops_unclosed = 0;              // hole tracings that did not close (non-manifold spots): not measured
};

// Finds the singularities of `field` (from solve_cross_field on the same graph; `neighborhoods` of
// the same points). Points of dropped components take no part. kInvalidArgument, kCancelled.
StatusOr<SingularityResult> find_singularities(const std::vector<Vec3>& points, const std::vector<Vec3>& normals,
                                               const KnnGraph& graph, const Neighborhoods& neighborhoods,
                                               const CrossField& field, const std::vector<double>& spacing,
                                               const SingularityOptions& options, Progress* progress = nullptr);

// Rotation index in quarter turns of the field (per-point angles in the tangent_basis frames)
// around the closed cycle of points `cycle` (counter-clockwise seen from the normals' side).
int cycle_index_quarters(const std::vector<Vec3>& points, const std::vector<Vec3>& normals,
                         const std::vector<double>& angle, const int32_t* cycle, int length);

}  // namespace quadcloud

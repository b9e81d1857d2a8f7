// Stage 6: singularities of the cross field. A local surrogate triangulation (each point's
// tangent-plane Delaunay fan over its graph neighbours; a triangle is kept when all three of its
// points' fans contain it) gives small cycles; the rotation index of the field around each kept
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
  int max_hole_edges = 64;              // loops between kept triangles up to this many edges are measured
                                        // (longer ones are open boundaries)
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
  int64_t holes_skipped = 0;               // hole / boundary loops longer than max_hole_edges (open boundaries)
};

// Finds the singularities of `field` (from solve_cross_field on the same graph). kCancelled.
StatusOr<SingularityResult> find_singularities(const std::vector<Vec3>& points, const std::vector<Vec3>& normals,
                                               const KnnGraph& graph, const CrossField& field,
                                               const std::vector<double>& spacing,
                                               const SingularityOptions& options, Progress* progress = nullptr);

// Rotation index in quarter turns of the field (per-point angles in the tangent_basis frames)
// around the closed cycle of points `cycle` (counter-clockwise seen from the normals' side).
int cycle_index_quarters(const std::vector<Vec3>& points, const std::vector<Vec3>& normals,
                         const std::vector<double>& angle, const int32_t* cycle, int length);

}  // namespace quadcloud

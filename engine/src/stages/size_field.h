// size_field: a wanted edge length per vertex of a triangle mesh that shrinks where the surface is
// thin (ENGINE.md "Topology at any size: a size field"), for the topology guard's graded run.
//
// The local feature size of vertex p (unit normal n) is half the distance to the nearest vertex q
// across a thin part: q's normal opposed to n (n_q . n < opposed_cos) and q along the normal line
// (|n . (q - p)| >= across_cos |q - p|). That is the medial radius of a tube (a handle's), of a
// plate (its half thickness), of a hole's wall across the hole and of the gap between two sheets;
// unlike the shrinking ball it does not see sharp edges (their two sides are not opposed) nor the
// sampling noise near p (only vertices beyond `exclude` count). The size is
//   h(p) = clamp(feature_factor * lfs(p), min_edge, max_edge),
// then graded: h(v) <= h(u) + gradation |u - v| along the mesh edges (a Dijkstra pass from the small
// sizes), so the size grows by at most a factor 1 + gradation over one edge of its own length.
#pragma once

#include <vector>

#include "quadcloud/engine/mesh.h"
#include "quadcloud/engine/point_cloud.h"
#include "quadcloud/engine/progress.h"
#include "quadcloud/engine/status.h"

namespace quadcloud {

struct SizeFieldOptions {
  double min_edge = 0;            // h': the size never goes below (> 0)
  double max_edge = 0;            // h: the size where nothing is thin (>= min_edge)
  double feature_factor = 1.0;    // c in h = c lfs
  double gradation = 0.5;         // growth of the size per unit distance
  double opposed_cos = -0.5;      // a vertex across a thin part has its normal opposed below this
  double across_cos = 0.5;        // ... and lies within acos(across_cos) of the normal line
  double exclude = 0;             // vertices closer than this to p never count (sampling noise)
};

struct SizeField {
  std::vector<double> vertex_size;  // V, mesh units, in [min_edge, max_edge]
  int vertices_fine = 0;            // at most 1.05 min_edge
  int vertices_thin = 0;            // whose own feature size (before grading) set a size below max_edge
  int thin_regions = 0;             // connected regions of vertices below 0.9 max_edge (after grading)
  double min_size = 0, max_size = 0;
};

// The size field of `mesh` (triangles; `normals` V unit, oriented). Errors: kInvalidArgument on bad
// options or sizes; cancellation through `progress` (may be null).
StatusOr<SizeField> compute_size_field(const Mesh& mesh, const std::vector<Vec3>& normals,
                                       const SizeFieldOptions& options, Progress* progress);

// Per face: the mean of its corners' sizes over `unit` (what SeamlessOptions::face_scale takes when
// the parameterization's edge is `unit`).
std::vector<double> size_face_scale(const Mesh& mesh, const SizeField& field, double unit);

}  // namespace quadcloud

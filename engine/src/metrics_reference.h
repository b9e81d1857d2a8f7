// The metrics' distances against a reference that is not a whole PointCloud: the engine measures
// against the search tree it already built over the (normalized) cleaned cloud and against a set of
// probe points (an evenly strided subset of the input, or a reservoir sample of a streamed input), so
// that a 10M-point input costs no second tree over every point.
#pragma once

#include <vector>

#include "quadcloud/engine/metrics.h"
#include "quadcloud/engine/point_cloud.h"
#include "stages/knn_graph.h"

namespace quadcloud {

struct DistanceReference {
  const std::vector<Vec3>* probes = nullptr;  // points -> mesh: each of these (input units)
  const KnnIndex* index = nullptr;            // mesh -> points: the nearest point of this tree, whose
  Vec3 centre = Vec3::Zero();                 // points are (input point - centre) / scale
  double scale = 1;
  double diagonal = 0;  // distances are fractions of this (the input's bounding-box diagonal)
  // Out, when set: the points -> mesh distance of each probe to the first mesh (input units).
  std::vector<double>* first_mesh_probe_distances = nullptr;
};

// At most 50k points evenly strided over `points` (what compute_metrics probes of a reference cloud).
std::vector<Vec3> distance_probes(const std::vector<Vec3>& points);

// How many of `points` lie within `gap` of two separate pieces (connected components) of `mesh` at
// once (their distances to the two nearest pieces summed: under `gap`, the pieces pass closer than
// it to each other there); `min_gap`, when set, the least such sum (infinite with one piece).
int points_between_pieces(const Mesh& mesh, const std::vector<Vec3>& points, double gap, double* min_gap);

// compute_metrics() against such a reference.
std::vector<MeshMetrics> compute_metrics(const std::vector<const Mesh*>& meshes, const DistanceReference& reference);

}  // namespace quadcloud

// Stage 2: neighbourhoods. Over a KnnIndex (knn_index.h), the k nearest neighbours
// of every point for fitting, and the pruned symmetric graph the cross field and the
// parameterization work on (ENGINE.md stage 2).
#pragma once

#include <cstdint>
#include <memory>
#include <vector>

#include "quadcloud/engine/point_cloud.h"
#include "quadcloud/engine/progress.h"
#include "quadcloud/engine/status.h"
#include "knn_index.h"

namespace quadcloud {

// The k nearest neighbours of every point of the index, the point itself excluded.
struct Neighborhoods {
  int k = 0;                     // neighbours per point (fewer only if the cloud has <= k points)
  std::vector<int32_t> indices;  // N*k; row i = neighbours of i by increasing distance; -1 pads short rows
  std::vector<double> sqdist;    // N*k squared distances, units of the points squared
  const int32_t* row(std::size_t i) const { return indices.data() + i * k; }
};

// Queries all points of `index` in parallel. kCancelled through `progress` (stage "neighborhoods").
// With `wide` and `wide_k` > k: also each point's wide_k nearest, itself included, as index.knn()
// gives them (N*wide_k indices, -1 padding short rows), from the same queries (the k nearest are
// the first of the wide_k but where a tie of distances straddles the k-th, which is queried again).
StatusOr<Neighborhoods> compute_neighborhoods(const KnnIndex& index, int k, Progress* progress = nullptr,
                                              int wide_k = 0, std::vector<int32_t>* wide = nullptr);

// Local sampling spacing per point: mean distance to its `m` nearest neighbours (units of the points).
std::vector<double> local_spacing(const Neighborhoods& neighborhoods, int m = 6);

struct KnnGraphOptions {
  int k = 10;                           // nearest neighbours considered per point (<= neighborhoods.k)
  double max_normal_angle_deg = 30.0;   // prune edges whose normals disagree by more (degrees)
  double max_length_spacings = 2.5;     // prune edges longer than this * max(spacing_i, spacing_j)
  double max_tangent_angle_deg = 30.0;  // prune edges leaving either tangent plane by more (degrees)
  bool normals_oriented = false;        // false: the normal test uses |n_i . n_j| (orientation unknown)
  int min_component_points = 20;        // components smaller than max(this, fraction * N) are dropped
  double min_component_fraction = 0.001;
};

// A symmetric graph over N points in CSR form. No self loops, no duplicate edges; every edge (i, j)
// appears in row i and in row j. Points of dropped components keep their index but have no edges.
struct KnnGraph {
  std::vector<int32_t> offsets;    // N+1; row i is neighbors[offsets[i] .. offsets[i+1])
  std::vector<int32_t> neighbors;  // 2E entries; each row sorted by increasing index
  std::vector<int32_t> component;  // N; component id in [0, num_components), or -1 if dropped
  int num_components = 0;          // components kept
  int dropped_components = 0;      // tiny components dropped (isolated points count as components)
  int64_t dropped_points = 0;      // points in dropped components
  int64_t largest_dropped = 0;     // points in the largest dropped component
  int64_t min_component_size = 0;  // a component needs this many points to be kept
  int64_t pruned_normal = 0;       // candidate directed edges pruned by each rule
  int64_t pruned_length = 0;
  int64_t pruned_tangent = 0;

  std::size_t num_points() const { return offsets.empty() ? 0 : offsets.size() - 1; }
  int64_t num_edges() const { return static_cast<int64_t>(neighbors.size() / 2); }
  int degree(std::size_t i) const { return offsets[i + 1] - offsets[i]; }
  bool active(std::size_t i) const { return component[i] >= 0; }
  // Position of j in row i (an index into neighbors), or -1.
  int64_t find_edge(int32_t i, int32_t j) const;
};

// The pruned symmetric kNN graph of ENGINE.md stage 2: candidate edges are each point's `options.k`
// nearest neighbours (symmetrized by union); an edge is pruned when its normals disagree, it is long
// against the local spacing, or it leaves a tangent plane (a shortcut across a thin part). Then tiny
// components are dropped. `points`, `normals` (unit), `spacing` all N long; `normals` unoriented
// unless options.normals_oriented. kInvalidArgument on mismatched sizes; kCancelled.
StatusOr<KnnGraph> build_knn_graph(const std::vector<Vec3>& points, const Neighborhoods& neighborhoods,
                                   const std::vector<Vec3>& normals, const std::vector<double>& spacing,
                                   const KnnGraphOptions& options, Progress* progress = nullptr);

}  // namespace quadcloud

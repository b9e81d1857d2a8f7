// Stage 2: neighbourhoods. A kd-tree over points (nanoflann, hidden here), the k nearest neighbours
// of every point for fitting, and the pruned symmetric graph the cross field and the
// parameterization work on (ENGINE.md stage 2).
#pragma once

#include <cstdint>
#include <memory>
#include <vector>

#include "quadcloud/engine/point_cloud.h"
#include "quadcloud/engine/progress.h"
#include "quadcloud/engine/status.h"

namespace quadcloud {

// Exact nearest-neighbour queries over a fixed set of points (a kd-tree, nanoflann 1.4). Built once;
// all queries are const and safe to call from many threads at once. Robust to duplicate points
// (queries return them; nothing hangs), although callers should deduplicate for good neighbourhoods.
class KnnIndex {
 public:
  // Builds the tree over a copy of `points`. kInvalidArgument on a non-finite coordinate.
  static StatusOr<KnnIndex> build(std::vector<Vec3> points);

  KnnIndex(KnnIndex&&) noexcept;
  KnnIndex& operator=(KnnIndex&&) noexcept;
  ~KnnIndex();

  std::size_t size() const;
  const std::vector<Vec3>& points() const;

  // The min(k, size()) nearest points to `query` (the query itself included if it is in the set),
  // sorted by increasing distance, ties by index. Writes indices and squared distances (units of
  // the points, squared) to the first entries of the outputs (each with room for k); returns the count.
  int knn(const Vec3& query, int k, int32_t* out_indices, double* out_sqdist) const;
  // The min(k, size()) nearest points with squared distance below r^2 (1 + 1e-12) from `query` (so
  // those at distance r too, but none when r is 0), like knn() otherwise; fewer than k when fewer lie
  // that close. A bounded search visits far fewer tree cells than knn() when most of the k nearest
  // lie beyond r.
  int knn_within(const Vec3& query, int k, double r, int32_t* out_indices, double* out_sqdist) const;
  // Same into vectors (resized to the count).
  void knn(const Vec3& query, int k, std::vector<int32_t>& out_indices, std::vector<double>& out_sqdist) const;
  // All points within distance `r` (inclusive) of `query`, sorted by increasing distance.
  void radius(const Vec3& query, double r, std::vector<int32_t>& out_indices) const;

 private:
  struct Impl;
  explicit KnnIndex(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// The k nearest neighbours of every point of the index, the point itself excluded.
struct Neighborhoods {
  int k = 0;                     // neighbours per point (fewer only if the cloud has <= k points)
  std::vector<int32_t> indices;  // N*k; row i = neighbours of i by increasing distance; -1 pads short rows
  std::vector<double> sqdist;    // N*k squared distances, units of the points squared
  const int32_t* row(std::size_t i) const { return indices.data() + i * k; }
};

// Queries all points of `index` in parallel. kCancelled through `progress` (stage "neighborhoods").
StatusOr<Neighborhoods> compute_neighborhoods(const KnnIndex& index, int k, Progress* progress = nullptr);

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

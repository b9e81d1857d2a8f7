// Nearest-neighbour queries over a point set: a kd-tree (nanoflann, hidden here). Used by the
// pipeline's stages and by the metrics.
#pragma once

#include <cstdint>
#include <memory>
#include <vector>

#include "quadcloud/engine/point_cloud.h"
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
  // The points' indices in the tree's spatial (Morton) order; empty when the tree is over the
  // points as given (small sets). A loop of queries from the points themselves that walks this
  // order finds the tree's cells in the cache, one query after the other.
  const std::vector<uint32_t>& spatial_order() const;

  // The min(k, size()) nearest points to `query` (the query itself included if it is in the set),
  // sorted by increasing distance, ties by index. Writes indices and squared distances (units of
  // the points, squared) to the first entries of the outputs (each with room for k); returns the count.
  // With `out_points` (room for k), also the points themselves, read from the tree's own copy that
  // the search has just visited (cheaper than points()[index] when the points' order is not spatial).
  int knn(const Vec3& query, int k, int32_t* out_indices, double* out_sqdist, Vec3* out_points = nullptr) const;
  // The min(k, size()) nearest points with squared distance below r^2 (1 + 1e-12) from `query` (so
  // those at distance r too, but none when r is 0), like knn() otherwise; fewer than k when fewer lie
  // that close. A bounded search visits far fewer tree cells than knn() when most of the k nearest
  // lie beyond r.
  int knn_within(const Vec3& query, int k, double r, int32_t* out_indices, double* out_sqdist,
                 Vec3* out_points = nullptr) const;
  // Same into vectors (resized to the count).
  void knn(const Vec3& query, int k, std::vector<int32_t>& out_indices, std::vector<double>& out_sqdist) const;
  // All points within distance `r` (inclusive) of `query`, sorted by increasing distance.
  void radius(const Vec3& query, double r, std::vector<int32_t>& out_indices) const;

  struct Impl;  // knn_index.cpp's

 private:
  explicit KnnIndex(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// For every point of `from`, the index of its nearest point in `to` (ties by index; 0 when `to` is
// empty), as to.knn(p, 1) gives it; the queries run on every core in from's spatial order.
std::vector<int32_t> nearest_of_each(const KnnIndex& from, const KnnIndex& to);

}  // namespace quadcloud

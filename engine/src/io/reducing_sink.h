// ReducingSink: a PointSink that keeps a bounded cloud of what streams through it, so that a cloud
// larger than memory can be meshed at the density its target needs.
//
// Voxel thinning: of every voxel of a grid of edge `cell` the first point in file order is kept,
// in file order. The voxels are cubes of a power-of-two edge aligned at the origin, so the grid at
// twice the edge nests the current one: when more than `max_points` are kept the edge doubles and
// of each new voxel the first of its kept points stays, which is the first point of that voxel in
// the file. The result is therefore exactly the voxel thinning of the whole file at the final edge,
// the smallest edge (from the starting one up) at which it keeps at most `max_points` points,
// whatever the batches. A reservoir (Vitter's algorithm R, seeded) keeps a uniform sample of all
// finite points for the metrics, and the bounding box of all of them is exact.
#pragma once

#include <cstdint>
#include <vector>

#include "huge_pages.h"
#include "io/point_sink.h"
#include "quadcloud/engine/point_cloud.h"

namespace quadcloud::io {

struct ReduceOptions {
  int64_t max_points = 4'000'000;  // kept points, at most (plus one batch between checks); 8 at least
  double min_cell = 0;             // smallest voxel edge (input units; rounded down to a power of two);
                                   // 0: 2^-16 of the first batch's bounding-box diagonal
  int64_t probes = 50'000;         // reservoir size
  uint64_t seed = 1;
};

class ReducingSink final : public PointSink {
 public:
  explicit ReducingSink(const ReduceOptions& options);
  Status begin(const CloudHeader& header) override;
  Status add(const PointBatch& batch) override;

  const CloudHeader& header() const { return header_; }
  int64_t points_read() const { return points_read_; }
  int64_t non_finite() const { return non_finite_; }
  double cell() const { return cell_; }
  const BoundingBox& box() const { return box_; }
  // The kept points (normals when every batch had them), in file order; moves them out.
  PointCloud take();
  std::vector<Vec3> take_probes() { return std::move(probes_); }

 private:
  struct Key {
    int64_t x, y, z;
    bool operator==(const Key&) const = default;
  };
  bool key_of(const Vec3& p, Key* key) const;  // false when the coordinates overflow the grid
  static uint64_t hash_of(const Key& key);
  void set_cell(double cell) {
    cell_ = cell;
    inv_cell_ = 1 / cell;
  }
  void insert(const Vec3& p, const Vec3* normal);
  // The same with the point's voxel and its hash known (on this edge); `s` starts the probe.
  void insert_keyed(const Vec3& p, const Vec3* normal, const Key& key, uint64_t h);
  void grow_table();
  void rebuild(double cell);  // re-thin the kept points on a grid of this edge

  ReduceOptions options_;
  CloudHeader header_;
  double cell_ = 0, inv_cell_ = 0;
  std::vector<Vec3> positions_, normals_;
  std::vector<Key, HugePageAllocator<Key>> keys_;  // each kept point's voxel on the current edge
  bool normals_ok_ = true;
  std::vector<uint64_t, HugePageAllocator<uint64_t>> table_;  // open addressing (see insert())
  uint64_t mask_ = 0;
  std::vector<Key> batch_keys_;  // a batch's voxels and hashes, computed on every core
  std::vector<uint64_t> batch_hashes_;
  std::vector<char> batch_ok_;
  std::vector<Vec3> probes_;
  uint64_t rng_ = 0;
  int64_t finite_ = 0, points_read_ = 0, non_finite_ = 0;
  BoundingBox box_;
};

}  // namespace quadcloud::io

// SummarySink: what `quadcloud info` reports of a cloud (counts, bounding box, attributes, exact
// duplicates) from one streamed pass, without holding the points. Each finite point is hashed by
// its exact coordinates (position_hash, 63 bits) and only the hash kept (8 bytes a point); at the
// end the hashes are partitioned by their top bits and each partition is searched for repeats in a
// table that fits the cache, on every core. The repeated hashes are the only candidates for
// duplicates: RepeatSink, in a second pass over the same file (only when there is any), collects
// the points with those hashes and counts the exact duplicates among them by their coordinates.
// The count is exact; a hash collision only costs the second pass.
#pragma once

#include <cstdint>
#include <vector>

#include "io/point_sink.h"
#include "quadcloud/engine/point_cloud.h"

namespace quadcloud::io {

// A growable array of hashes in anonymous memory advised for transparent huge pages: the 8 bytes a
// point of a 10M-point file are 20k fresh 4 KiB pages otherwise, whose faults (and a vector's
// zeroing) took longer than hashing the points.
class HashBuffer {
 public:
  HashBuffer() = default;
  HashBuffer(const HashBuffer&) = delete;
  HashBuffer& operator=(const HashBuffer&) = delete;
  ~HashBuffer();
  void reserve(std::size_t n);
  void grow_by(std::size_t n);  // size() += n, the new entries unset
  void clear();                 // frees the memory
  std::size_t size() const { return size_; }
  uint64_t* data() { return data_; }
  uint64_t& operator[](std::size_t i) { return data_[i]; }

 private:
  uint64_t* data_ = nullptr;
  std::size_t size_ = 0, capacity_ = 0;  // entries
};

class SummarySink final : public PointSink {
 public:
  Status begin(const CloudHeader& header) override;
  Status add(const PointBatch& batch) override;

  const CloudHeader& header() const { return header_; }
  int64_t points() const { return points_; }        // all, the non-finite included
  int64_t non_finite() const { return non_finite_; }
  const BoundingBox& box() const { return box_; }    // of the finite points
  // Whether every point came with normals / colours / an intensity (and there was one).
  bool normals() const { return points_ > 0 && with_normals_ == points_; }
  bool colors() const { return points_ > 0 && with_colors_ == points_; }
  bool intensities() const { return points_ > 0 && with_intensity_ == points_; }
  // The hashes that more than one finite point has, sorted; frees the per-point hashes.
  std::vector<uint64_t> repeated_hashes();
  // A finite point's hash as both sinks compute it: position_hash with the low bit clear.
  static uint64_t hash(const Vec3& p);

 private:
  CloudHeader header_;
  HashBuffer hashes_;  // per point in file order; kNonFinite for a non-finite one
  BoundingBox box_;
  int64_t points_ = 0, non_finite_ = 0, with_normals_ = 0, with_colors_ = 0, with_intensity_ = 0;
};

// The second pass: of the finite points whose hash is in `hashes` (sorted), how many equal an
// earlier one exactly.
class RepeatSink final : public PointSink {
 public:
  explicit RepeatSink(std::vector<uint64_t> hashes) : hashes_(std::move(hashes)) {}
  Status begin(const CloudHeader&) override { return Status::ok(); }
  Status add(const PointBatch& batch) override;
  int64_t duplicates();

 private:
  std::vector<uint64_t> hashes_;
  std::vector<std::pair<uint64_t, Vec3>> points_;
};

}  // namespace quadcloud::io

// The seam between readers and what consumes their points. A reader that can stream hands its
// points to a PointSink in batches, in file order, with every transform of the file (LAS scale and
// offset, PTX/E57 scan poses) already applied: a sink sees world coordinates only. A sink may keep
// the points (CollectingSink, which builds a ParsedGeometry) or reduce them as they arrive, so that
// a cloud larger than memory can be read through a memory map.
#pragma once

#include <array>
#include <cstdint>
#include <span>
#include <utility>

#include "io/geometry.h"
#include "quadcloud/engine/point_cloud.h"
#include "quadcloud/engine/status.h"

namespace quadcloud::io {

// What a file says about its points before they come. Counts are what the file declares (-1: it
// does not say); a multi-scan file announces its total.
struct CloudHeader {
  int64_t declared_points = -1;
  int scans = 1;
  bool has_normals = false;
  bool has_colors = false;
  bool has_intensity = false;
};

// One batch of points. Each attribute span is empty or as long as `positions`.
struct PointBatch {
  std::span<const Vec3> positions;
  std::span<const Vec3> normals;
  std::span<const std::array<uint8_t, 3>> colors;
  std::span<const float> intensities;
  std::span<const uint32_t> scans;  // of a file of several scans: each point's scan (0, 1, ...)
};

class PointSink {
 public:
  virtual ~PointSink() = default;
  // Once, before the first batch.
  virtual Status begin(const CloudHeader& header) = 0;
  // A non-ok status stops the reader, which returns it unchanged.
  virtual Status add(const PointBatch& batch) = 0;
};

// Keeps every point: the whole cloud as a ParsedGeometry (intensities are counted, not kept).
class CollectingSink final : public PointSink {
 public:
  Status begin(const CloudHeader& header) override {
    header_ = header;
    if (header.declared_points > 0) geometry_.cloud.positions.reserve(static_cast<std::size_t>(header.declared_points));
    return Status::ok();
  }
  Status add(const PointBatch& batch) override {
    PointCloud& c = geometry_.cloud;
    c.positions.insert(c.positions.end(), batch.positions.begin(), batch.positions.end());
    if (!batch.normals.empty()) c.normals.insert(c.normals.end(), batch.normals.begin(), batch.normals.end());
    if (!batch.colors.empty()) c.colors.insert(c.colors.end(), batch.colors.begin(), batch.colors.end());
    if (!batch.scans.empty()) c.scan_index.insert(c.scan_index.end(), batch.scans.begin(), batch.scans.end());
    if (!batch.intensities.empty()) points_with_intensity_ += static_cast<int64_t>(batch.intensities.size());
    return Status::ok();
  }
  const CloudHeader& header() const { return header_; }
  int64_t points_with_intensity() const { return points_with_intensity_; }
  // The collected points; attributes that not every batch had are dropped.
  ParsedGeometry take() {
    PointCloud& c = geometry_.cloud;
    if (c.normals.size() != c.positions.size()) c.normals.clear();
    if (c.colors.size() != c.positions.size()) c.colors.clear();
    if (c.scan_index.size() != c.positions.size()) c.scan_index.clear();
    return std::move(geometry_);
  }

 private:
  CloudHeader header_;
  ParsedGeometry geometry_;
  int64_t points_with_intensity_ = 0;
};

}  // namespace quadcloud::io

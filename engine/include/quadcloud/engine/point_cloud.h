// PointCloud: the engine's input, an unorganized set of 3D points.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <vector>

namespace quadcloud {

using Vec3 = Eigen::Vector3d;

struct PointCloud {
  std::vector<Vec3> positions;                 // N points, input units
  std::vector<Vec3> normals;                   // empty, or N unit vectors (may be unoriented)
  std::vector<std::array<uint8_t, 3>> colors;  // empty, or N RGB colours
  // empty, or N scan numbers: which of several scans (files given together, a PTX/E57 file's scans)
  // each point came from; quadrangulate() registers the scans to each other (register_scans.h)
  std::vector<uint32_t> scan_index;

  std::size_t size() const { return positions.size(); }
  bool empty() const { return positions.empty(); }
  bool has_normals() const { return !normals.empty() && normals.size() == positions.size(); }
  bool has_colors() const { return !colors.empty() && colors.size() == positions.size(); }
  bool has_scan_index() const { return !scan_index.empty() && scan_index.size() == positions.size(); }
};

// Axis-aligned bounding box. For an empty set min > max (both infinite).
struct BoundingBox {
  Vec3 min = Vec3::Constant(std::numeric_limits<double>::infinity());
  Vec3 max = Vec3::Constant(-std::numeric_limits<double>::infinity());

  bool empty() const { return !(min.x() <= max.x()); }
  double diagonal() const { return empty() ? 0.0 : (max - min).norm(); }
  void extend(const Vec3& p) {
    min = min.cwiseMin(p);
    max = max.cwiseMax(p);
  }
};

inline BoundingBox bounding_box(const std::vector<Vec3>& points) {
  BoundingBox box;
  for (const Vec3& p : points) box.extend(p);
  return box;
}

}  // namespace quadcloud

#include "stages/subsample.h"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <string>
#include <unordered_map>
#include <utility>

#include "morton.h"
#include "parallel.h"

namespace quadcloud {
namespace {

constexpr const char* kStage = "subsample";
constexpr int64_t kMaxCellsPerAxis = int64_t{1} << 21;  // Morton code: 21 bits per axis
constexpr std::size_t kProgressEvery = 1 << 16;


// A dense grid of cell heads is used up to this many cells per point (or this many in all).
constexpr int64_t kDenseCellsPerPoint = 4;
constexpr int64_t kDenseCellsMin = int64_t{1} << 21;

// Cells along an axis of this extent (units of the cell size): indices 0 .. floor(extent).
int64_t cells_per_axis(double extent) { return static_cast<int64_t>(extent) + 1; }

struct Cell {
  int64_t x, y, z;
};

}  // namespace

StatusOr<std::vector<int32_t>> subsample_poisson(const PointCloud& cloud, const SubsampleOptions& options,
                                                 Progress* progress) {
  const double s = options.spacing;
  if (!(s > 0) || !std::isfinite(s)) {
    return Status(StatusCode::kInvalidArgument, kStage, "spacing must be a positive finite length");
  }
  if (cloud.empty()) return Status(StatusCode::kDegenerateInput, kStage, "empty point cloud");
  const BoundingBox box = bounding_box(cloud.positions);
  const Vec3 extent = (box.max - box.min) / s;
  if (!(extent.maxCoeff() < static_cast<double>(kMaxCellsPerAxis - 2))) {
    return Status(StatusCode::kInvalidArgument, kStage,
                  "spacing " + std::to_string(s) + " is too small for the cloud's extent");
  }
  const bool use_normals = cloud.has_normals() && options.max_normal_angle_deg < 180;
  const double min_cos = std::cos(options.max_normal_angle_deg * std::numbers::pi / 180);

  // Visit points in Morton order of their grid cell, ties by index.
  const std::size_t n = cloud.size();
  std::vector<Cell> cells(n);
  std::vector<std::pair<uint64_t, int32_t>> order(n);
  parallel_for(static_cast<int64_t>(n), [&](int64_t i) {
    const Vec3 g = (cloud.positions[i] - box.min) / s;
    cells[i] = {static_cast<int64_t>(g.x()), static_cast<int64_t>(g.y()), static_cast<int64_t>(g.z())};
    order[i] = {morton_code(cells[i].x, cells[i].y, cells[i].z), static_cast<int32_t>(i)};
  });
  std::sort(order.begin(), order.end());
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 0.1));

  // Kept samples by grid cell (cell size = spacing, so conflicts are in the 27 cells around), as
  // linked lists: the cell's last kept sample, then next_kept[sample]. The cells' heads are a dense
  // grid when it is small (array reads), else a hash map of the cells that have one.
  const int64_t nx = cells_per_axis(extent.x()), ny = cells_per_axis(extent.y()), nz = cells_per_axis(extent.z());
  const bool dense = static_cast<double>(nx) * static_cast<double>(ny) * static_cast<double>(nz) <=
                     static_cast<double>(std::max<int64_t>(kDenseCellsPerPoint * static_cast<int64_t>(n), kDenseCellsMin));
  std::vector<int32_t> dense_head(dense ? nx * ny * nz : 0, -1);
  std::unordered_map<uint64_t, int32_t> sparse_head;
  auto key = [](int64_t x, int64_t y, int64_t z) {
    return static_cast<uint64_t>(x + 1) | static_cast<uint64_t>(y + 1) << 22 | static_cast<uint64_t>(z + 1) << 44;
  };
  auto head = [&](int64_t x, int64_t y, int64_t z) -> int32_t {
    if (dense) {
      if (x < 0 || y < 0 || z < 0 || x >= nx || y >= ny || z >= nz) return -1;
      return dense_head[(z * ny + y) * nx + x];
    }
    const auto it = sparse_head.find(key(x, y, z));
    return it == sparse_head.end() ? -1 : it->second;
  };
  std::vector<int32_t> samples, next_kept;
  const double s2 = s * s;
  for (std::size_t k = 0; k < n; ++k) {
    if (k % kProgressEvery == 0 && k > 0) {
      QC_RETURN_IF_ERROR(check_progress(progress, kStage, 0.1 + 0.9 * static_cast<double>(k) / n));
    }
    const int32_t i = order[k].second;
    const Vec3& p = cloud.positions[i];
    const Cell c = cells[i];
    // Whether a kept sample in cell (x, y, z) suppresses the point.
    auto suppresses = [&](int64_t x, int64_t y, int64_t z) {
      for (int32_t m = head(x, y, z); m >= 0; m = next_kept[m]) {
        const int32_t j = samples[m];
        if ((cloud.positions[j] - p).squaredNorm() >= s2) continue;
        if (use_normals && cloud.normals[j].dot(cloud.normals[i]) < min_cos) continue;
        return true;
      }
      return false;
    };
    // The point's own cell first: on a dense cloud most points fall to a sample there.
    bool suppressed = suppresses(c.x, c.y, c.z);
    for (int64_t dz = -1; dz <= 1 && !suppressed; ++dz) {
      for (int64_t dy = -1; dy <= 1 && !suppressed; ++dy) {
        for (int64_t dx = -1; dx <= 1 && !suppressed; ++dx) {
          if (dx != 0 || dy != 0 || dz != 0) suppressed = suppresses(c.x + dx, c.y + dy, c.z + dz);
        }
      }
    }
    if (suppressed) continue;
    const auto m = static_cast<int32_t>(samples.size());
    int32_t& cell_head =
        dense ? dense_head[(c.z * ny + c.y) * nx + c.x] : sparse_head.try_emplace(key(c.x, c.y, c.z), -1).first->second;
    next_kept.push_back(cell_head);
    cell_head = m;
    samples.push_back(i);
  }
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 1.0));
  return samples;
}

}  // namespace quadcloud

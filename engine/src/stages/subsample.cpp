#include "stages/subsample.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <numbers>
#include <string>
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

// Heads of the cells' lists of kept samples by cell key: open addressing, linear probing, grown at
// half load (a std::unordered_map cost a heap node and a pointer chase per cell).
class CellHeads {
 public:
  int32_t find(uint64_t key) const {
    if (slots_.empty()) return -1;
    for (std::size_t s = slot_of(key);; s = (s + 1) & mask_) {
      if (slots_[s].key == key) return slots_[s].head;
      if (slots_[s].key == kEmpty) return -1;
    }
  }
  int32_t& at(uint64_t key) {
    if (2 * (used_ + 1) > slots_.size()) grow();
    std::size_t s = slot_of(key);
    for (; slots_[s].key != key; s = (s + 1) & mask_) {
      if (slots_[s].key == kEmpty) {
        slots_[s] = {key, -1};
        ++used_;
        break;
      }
    }
    return slots_[s].head;
  }

 private:
  static constexpr uint64_t kEmpty = ~uint64_t{0};  // never a key (its fields are 22 bits, offset by 1)
  struct Slot {
    uint64_t key;
    int32_t head;
  };
  // The top bits of a multiplicative hash: they depend on every bit of the key.
  std::size_t slot_of(uint64_t key) const { return static_cast<std::size_t>((key * 0x9e3779b97f4a7c15ULL) >> shift_); }
  void grow() {
    std::vector<Slot> old = std::move(slots_);
    slots_.assign(std::max<std::size_t>(1024, 2 * old.size()), {kEmpty, -1});
    mask_ = slots_.size() - 1;
    shift_ = 64 - std::countr_zero(slots_.size());
    for (const Slot& o : old) {
      if (o.key == kEmpty) continue;
      std::size_t s = slot_of(o.key);
      while (slots_[s].key != kEmpty) s = (s + 1) & mask_;
      slots_[s] = o;
    }
  }
  std::vector<Slot> slots_;
  std::size_t mask_ = 0, used_ = 0;
  int shift_ = 64;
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
  auto cell_of = [&](const Vec3& p) {
    const Vec3 g = (p - box.min) / s;
    return Cell{static_cast<int64_t>(g.x()), static_cast<int64_t>(g.y()), static_cast<int64_t>(g.z())};
  };
  std::vector<int32_t> order;
  {
    std::vector<uint64_t> code(n);
    parallel_for(static_cast<int64_t>(n), [&](int64_t i) {
      const Cell c = cell_of(cloud.positions[i]);
      code[i] = morton_code(c.x, c.y, c.z);
    });
    order = order_by_code(code);
  }
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 0.1));
  // The points (and normals) in visit order: the greedy pass below then reads the input in order,
  // and a kept sample's own copy next to the samples kept just before it (spatial neighbours). An
  // input in spatially random order (a shuffled scan, the generated tubes) made every read of it a
  // cache miss.
  std::vector<Vec3> visit_pos(n), visit_nrm(use_normals ? n : 0);
  parallel_for(static_cast<int64_t>(n), [&](int64_t k) {
    visit_pos[k] = cloud.positions[order[k]];
    if (use_normals) visit_nrm[k] = cloud.normals[order[k]];
  });

  // Kept samples by grid cell (cell size = spacing, so conflicts are in the 27 cells around), as
  // linked lists: the cell's last kept sample, then next_kept[sample]. The cells' heads are a dense
  // grid when it is small (array reads), else a hash table of the cells that have one.
  const int64_t nx = cells_per_axis(extent.x()), ny = cells_per_axis(extent.y()), nz = cells_per_axis(extent.z());
  const bool dense = static_cast<double>(nx) * static_cast<double>(ny) * static_cast<double>(nz) <=
                     static_cast<double>(std::max<int64_t>(kDenseCellsPerPoint * static_cast<int64_t>(n), kDenseCellsMin));
  std::vector<int32_t> dense_head(dense ? nx * ny * nz : 0, -1);
  CellHeads sparse_head;
  auto key = [](int64_t x, int64_t y, int64_t z) {
    return static_cast<uint64_t>(x + 1) | static_cast<uint64_t>(y + 1) << 22 | static_cast<uint64_t>(z + 1) << 44;
  };
  auto head = [&](int64_t x, int64_t y, int64_t z) -> int32_t {
    if (dense) {
      if (x < 0 || y < 0 || z < 0 || x >= nx || y >= ny || z >= nz) return -1;
      return dense_head[(z * ny + y) * nx + x];
    }
    return sparse_head.find(key(x, y, z));
  };
  std::vector<int32_t> samples, next_kept;
  std::vector<Vec3> kept_pos, kept_nrm;  // per sample, copies in the order kept
  const double s2 = s * s;
  for (std::size_t k = 0; k < n; ++k) {
    if (k % kProgressEvery == 0 && k > 0) {
      QC_RETURN_IF_ERROR(check_progress(progress, kStage, 0.1 + 0.9 * static_cast<double>(k) / n));
    }
    const Vec3& p = visit_pos[k];
    const Cell c = cell_of(p);
    // Whether a kept sample in cell (x, y, z) suppresses the point.
    auto suppresses = [&](int64_t x, int64_t y, int64_t z) {
      for (int32_t m = head(x, y, z); m >= 0; m = next_kept[m]) {
        if ((kept_pos[m] - p).squaredNorm() >= s2) continue;
        if (use_normals && kept_nrm[m].dot(visit_nrm[k]) < min_cos) continue;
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
    int32_t& cell_head = dense ? dense_head[(c.z * ny + c.y) * nx + c.x] : sparse_head.at(key(c.x, c.y, c.z));
    next_kept.push_back(cell_head);
    cell_head = m;
    samples.push_back(order[k]);
    kept_pos.push_back(p);
    if (use_normals) kept_nrm.push_back(visit_nrm[k]);
  }
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 1.0));
  return samples;
}

}  // namespace quadcloud

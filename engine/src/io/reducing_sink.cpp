#include "io/reducing_sink.h"

#include <algorithm>
#include <cmath>
#include <string>

namespace quadcloud::io {
namespace {

constexpr double kMaxCellIndex = 4.0e18;  // |coordinate / cell| beyond this does not fit an int64

uint64_t splitmix(uint64_t& state) {
  uint64_t z = (state += 0x9e3779b97f4a7c15ULL);
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}

double power_of_two_below(double x) { return std::ldexp(1.0, static_cast<int>(std::floor(std::log2(x)))); }

}  // namespace

ReducingSink::ReducingSink(const ReduceOptions& options) : options_(options), rng_(options.seed) {
  if (options_.max_points < 1) options_.max_points = 1;
  if (options_.probes < 0) options_.probes = 0;
  if (options_.min_cell > 0 && std::isfinite(options_.min_cell)) set_cell(power_of_two_below(options_.min_cell));
}

Status ReducingSink::begin(const CloudHeader& header) {
  header_ = header;
  return Status::ok();
}

bool ReducingSink::key_of(const Vec3& p, Key* key) const {
  const Vec3 g = p * inv_cell_;  // exact: the edge is a power of two
  if (!(g.cwiseAbs().maxCoeff() < kMaxCellIndex)) return false;
  *key = {static_cast<int64_t>(std::floor(g.x())), static_cast<int64_t>(std::floor(g.y())),
          static_cast<int64_t>(std::floor(g.z()))};
  return true;
}

uint64_t ReducingSink::hash_of(const Key& k) {
  uint64_t h = static_cast<uint64_t>(k.x) * 0x9e3779b97f4a7c15ULL;
  h ^= static_cast<uint64_t>(k.y) * 0xc2b2ae3d27d4eb4fULL;
  h ^= static_cast<uint64_t>(k.z) * 0x165667b19e3779f9ULL;
  h ^= h >> 29;
  h *= 0xbf58476d1ce4e5b9ULL;
  h ^= h >> 32;
  return h;
}

// A table slot: the kept point's index + 1 in the low 32 bits (0: empty), the high 32 bits of its
// voxel's hash above them, so that most probes compare no positions.
void ReducingSink::insert(const Vec3& p, const Vec3* normal) {
  Key key{};
  while (!key_of(p, &key)) rebuild(cell_ * 2);  // a point far out: a coarser grid (rare)
  // Grow the table at half load (capacity a power of two).
  if (2 * (positions_.size() + 1) > table_.size()) {
    std::vector<uint64_t> old = std::move(table_);
    table_.assign(std::max<std::size_t>(1024, old.size() * 2), 0);
    mask_ = table_.size() - 1;
    for (uint64_t entry : old) {
      if (entry == 0) continue;
      Key k{};
      key_of(positions_[(entry & 0xffffffffu) - 1], &k);
      uint64_t s = hash_of(k) & mask_;
      while (table_[s] != 0) s = (s + 1) & mask_;
      table_[s] = entry;
    }
  }
  const uint64_t h = hash_of(key);
  const uint64_t tag = h >> 32 << 32;
  uint64_t s = h & mask_;
  while (table_[s] != 0) {
    if ((table_[s] & ~uint64_t{0xffffffffu}) == tag) {
      Key other{};
      key_of(positions_[(table_[s] & 0xffffffffu) - 1], &other);
      if (other == key) return;  // the voxel has its point
    }
    s = (s + 1) & mask_;
  }
  table_[s] = tag | static_cast<uint64_t>(positions_.size() + 1);
  positions_.push_back(p);
  if (normals_ok_) normals_.push_back(normal != nullptr ? *normal : Vec3::Zero());
}

void ReducingSink::rebuild(double cell) {
  set_cell(cell);
  std::fill(table_.begin(), table_.end(), 0);
  std::vector<Vec3> positions = std::move(positions_), normals = std::move(normals_);
  positions_.clear();
  normals_.clear();
  for (std::size_t i = 0; i < positions.size(); ++i) insert(positions[i], normals_ok_ ? &normals[i] : nullptr);
}

Status ReducingSink::add(const PointBatch& batch) {
  const std::size_t n = batch.positions.size();
  if (n == 0) return Status::ok();
  if (batch.normals.empty() && normals_ok_) {
    normals_ok_ = false;
    normals_.clear();
  }
  if (cell_ == 0) {
    // The starting edge: 2^-16 of the first batch's extent (a finer grid would keep nearly all).
    BoundingBox b;
    double largest = 0;
    for (const Vec3& p : batch.positions) {
      if (!p.allFinite()) continue;
      b.extend(p);
      largest = std::max(largest, p.cwiseAbs().maxCoeff());
    }
    const double extent = std::max({b.diagonal(), largest * 1e-12, 1e-300});
    set_cell(power_of_two_below(extent * std::ldexp(1.0, -16)));
  }
  for (std::size_t i = 0; i < n; ++i) {
    const Vec3& p = batch.positions[i];
    ++points_read_;
    if (!p.allFinite()) {
      ++non_finite_;
      continue;
    }
    box_.extend(p);
    // Reservoir: the t-th finite point replaces a random probe with probability R / (t + 1).
    const uint64_t t = static_cast<uint64_t>(finite_++);
    if (t < static_cast<uint64_t>(options_.probes)) {
      probes_.push_back(p);
    } else if (options_.probes > 0) {
      const uint64_t j = static_cast<uint64_t>((static_cast<unsigned __int128>(splitmix(rng_)) * (t + 1)) >> 64);
      if (j < static_cast<uint64_t>(options_.probes)) probes_[j] = p;
    }
    insert(p, normals_ok_ ? &batch.normals[i] : nullptr);
  }
  while (static_cast<int64_t>(positions_.size()) > options_.max_points) rebuild(cell_ * 2);
  if (positions_.size() >= 0xfffffffeu) return Status(StatusCode::kTooLarge, "stream", "too many points kept");
  return Status::ok();
}

PointCloud ReducingSink::take() {
  PointCloud cloud;
  cloud.positions = std::move(positions_);
  if (normals_ok_) cloud.normals = std::move(normals_);
  positions_.clear();
  normals_.clear();
  table_.clear();
  table_.shrink_to_fit();
  return cloud;
}

}  // namespace quadcloud::io

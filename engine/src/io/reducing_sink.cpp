#include "io/reducing_sink.h"

#include <algorithm>
#include <cmath>
#include <string>

#include "parallel.h"

namespace quadcloud::io {
namespace {

constexpr double kMaxCellIndex = 4.0e18;  // |coordinate / cell| beyond this does not fit an int64
constexpr int64_t kMinKept = 8;           // the least max_points (see the constructor)

uint64_t splitmix(uint64_t& state) {
  uint64_t z = (state += 0x9e3779b97f4a7c15ULL);
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}

double power_of_two_below(double x) { return std::ldexp(1.0, static_cast<int>(std::floor(std::log2(x)))); }

}  // namespace

ReducingSink::ReducingSink(const ReduceOptions& options) : options_(options), rng_(options.seed) {
  // The voxels are aligned at the origin, so a cloud around it keeps a point in each of the 8
  // octants whatever the edge: a smaller budget would double the edge to infinity (the fuzzer's find).
  options_.max_points = std::max<int64_t>(options_.max_points, kMinKept);
  if (options_.probes < 0) options_.probes = 0;
  if (options_.min_cell > 0 && std::isfinite(options_.min_cell)) set_cell(power_of_two_below(options_.min_cell));
}

Status ReducingSink::begin(const CloudHeader& header) {
  header_ = header;
  return Status::ok();
}

// floor(coordinate / edge), with g = coordinate * (1 / edge): exact for a power-of-two edge but where
// the product underflows to -0 (a negative coordinate smaller than 2^-1074 edges), whose floor is -1.
static int64_t cell_index(double coordinate, double g) {
  return g == 0 && coordinate < 0 ? -1 : static_cast<int64_t>(std::floor(g));
}

bool ReducingSink::key_of(const Vec3& p, Key* key) const {
  const Vec3 g = p * inv_cell_;
  if (!(g.cwiseAbs().maxCoeff() < kMaxCellIndex)) return false;
  *key = {cell_index(p.x(), g.x()), cell_index(p.y(), g.y()), cell_index(p.z(), g.z())};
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
// voxel's hash above them, so that most probes compare no voxels. The kept points' voxels are
// stored (`keys_`), so a probe reads no position and a coarser edge shifts them (floor(floor(x / c)
// / 2) = floor(x / 2c), and x / c is exact for a power-of-two edge).
void ReducingSink::grow_table() {
  std::vector<uint64_t, HugePageAllocator<uint64_t>> old = std::move(table_);
  table_.assign(std::max<std::size_t>(1024, old.size() * 2), 0);
  mask_ = table_.size() - 1;
  for (uint64_t entry : old) {
    if (entry == 0) continue;
    uint64_t s = hash_of(keys_[(entry & 0xffffffffu) - 1]) & mask_;
    while (table_[s] != 0) s = (s + 1) & mask_;
    table_[s] = entry;
  }
}

void ReducingSink::insert_keyed(const Vec3& p, const Vec3* normal, const Key& key, uint64_t h) {
  const uint64_t tag = h >> 32 << 32;
  uint64_t s = h & mask_;
  while (table_[s] != 0) {
    if ((table_[s] & ~uint64_t{0xffffffffu}) == tag && keys_[(table_[s] & 0xffffffffu) - 1] == key) {
      return;  // the voxel has its point
    }
    s = (s + 1) & mask_;
  }
  table_[s] = tag | static_cast<uint64_t>(positions_.size() + 1);
  positions_.push_back(p);
  keys_.push_back(key);
  if (normals_ok_) normals_.push_back(normal != nullptr ? *normal : Vec3::Zero());
}

void ReducingSink::insert(const Vec3& p, const Vec3* normal) {
  Key key{};
  while (!key_of(p, &key)) rebuild(cell_ * 2);  // a point far out: a coarser grid (rare)
  if (2 * (positions_.size() + 1) > table_.size()) grow_table();  // half load at most
  insert_keyed(p, normal, key, hash_of(key));
}

void ReducingSink::rebuild(double cell) {
  // Only ever doubles the edge (from set_cell's power of two): the voxels halve their indices.
  const double factor = cell / cell_;
  set_cell(cell);
  std::fill(table_.begin(), table_.end(), 0);
  std::vector<Vec3> positions = std::move(positions_), normals = std::move(normals_);
  std::vector<Key, HugePageAllocator<Key>> keys = std::move(keys_);
  positions_.clear();
  normals_.clear();
  keys_.clear();
  for (std::size_t i = 0; i < positions.size(); ++i) {
    Key key = keys[i];
    if (factor == 2) {
      key = {key.x >> 1, key.y >> 1, key.z >> 1};
    } else {
      key_of(positions[i], &key);
    }
    if (2 * (positions_.size() + 1) > table_.size()) grow_table();
    insert_keyed(positions[i], normals_ok_ ? &normals[i] : nullptr, key, hash_of(key));
  }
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
    // (The diagonal of coordinates near the largest double overflows: their size instead. A start
    // from an infinite extent had no finite edge and doubled forever: the fuzzer's find.)
    const double diagonal = std::isfinite(b.diagonal()) ? b.diagonal() : largest;
    const double extent = std::max({diagonal, largest * 1e-12, 1e-300});
    set_cell(power_of_two_below(extent * std::ldexp(1.0, -16)));
  }
  // The voxels and their hashes on every core; the table is filled in order (the first point of a
  // voxel in file order is the one kept), its slots fetched a few points ahead.
  batch_keys_.resize(n);
  batch_hashes_.resize(n);
  batch_ok_.resize(n);
  parallel_for(static_cast<int64_t>(n), [&](int64_t i) {
    const Vec3& p = batch.positions[i];
    batch_ok_[i] = p.allFinite() && key_of(p, &batch_keys_[i]);
    batch_hashes_[i] = batch_ok_[i] ? hash_of(batch_keys_[i]) : 0;
  }, 4096);
  const double keyed_cell = cell_;
  // Two misses a point otherwise: its table slot, then (a voxel seen before, most points) the kept
  // point's voxel that the slot names. The slot is fetched kAhead points ahead, and kKeyAhead points
  // ahead, the slot being in the cache by then, the voxel it names.
  constexpr std::size_t kAhead = 16, kKeyAhead = 8;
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
    const Vec3* normal = normals_ok_ ? &batch.normals[i] : nullptr;
    if (!batch_ok_[i] || cell_ != keyed_cell) {
      insert(p, normal);  // far out (the grid coarsens) or keyed on a finer grid
      continue;
    }
    if (2 * (positions_.size() + 1) > table_.size()) grow_table();
    if (i + kAhead < n) __builtin_prefetch(&table_[batch_hashes_[i + kAhead] & mask_]);
    if (i + kKeyAhead < n) {
      const uint64_t entry = table_[batch_hashes_[i + kKeyAhead] & mask_];
      if (entry != 0) __builtin_prefetch(&keys_[(entry & 0xffffffffu) - 1]);
    }
    insert_keyed(p, normal, batch_keys_[i], batch_hashes_[i]);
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
  keys_.clear();
  keys_.shrink_to_fit();
  table_.clear();
  table_.shrink_to_fit();
  return cloud;
}

}  // namespace quadcloud::io

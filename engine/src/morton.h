// Morton codes (z-order) of 3-D grid cells, 21 bits per axis, and the order they sort points in:
// the spatial sort of the subsampling stage, of KnnIndex's tree and of the surface projection's
// queries.
#pragma once

#include <algorithm>
#include <cstdint>
#include <utility>
#include <vector>

#include "parallel.h"
#include "quadcloud/engine/point_cloud.h"

namespace quadcloud {

// Interleave the low 21 bits of x with two zero bits between each.
inline uint64_t spread_bits(uint64_t x) {
  x &= 0x1fffff;
  x = (x | x << 32) & 0x1f00000000ffffULL;
  x = (x | x << 16) & 0x1f0000ff0000ffULL;
  x = (x | x << 8) & 0x100f00f00f00f00fULL;
  x = (x | x << 4) & 0x10c30c30c30c30c3ULL;
  x = (x | x << 2) & 0x1249249249249249ULL;
  return x;
}

inline uint64_t morton_code(uint64_t x, uint64_t y, uint64_t z) {
  return spread_bits(x) | spread_bits(y) << 1 | spread_bits(z) << 2;
}

// The indices 0..n-1 ordered by (code, index): a stable least-significant-digit radix sort of
// (code, index) pairs, 11 bits a pass, over as many passes as the largest code needs (std::sort of
// the pairs gives the same order, several times slower at 1M points).
inline std::vector<int32_t> order_by_code(const std::vector<uint64_t>& code) {
  const std::size_t n = code.size();
  uint64_t all = 0;
  for (uint64_t c : code) all |= c;
  constexpr int kBits = 11;
  constexpr std::size_t kBuckets = std::size_t{1} << kBits;
  if (all >> 32 == 0 && n <= std::size_t{1} << 31) {
    // Codes of 32 bits or fewer (a coarse grid: the subsampling's): (code, index) packed in one
    // word, code above, sorted on the code's digits; half the memory and the traffic of the pairs.
    std::vector<uint64_t> packed(n), scratch(n);
    for (std::size_t i = 0; i < n; ++i) packed[i] = code[i] << 32 | i;
    std::vector<std::size_t> start(kBuckets);
    for (int shift = 0; shift < 32 && (all >> shift) != 0; shift += kBits) {
      std::fill(start.begin(), start.end(), 0);
      for (const uint64_t k : packed) ++start[(k >> (32 + shift)) & (kBuckets - 1)];
      std::size_t total = 0;
      for (std::size_t& s : start) {
        const std::size_t c = s;
        s = total;
        total += c;
      }
      for (const uint64_t k : packed) scratch[start[(k >> (32 + shift)) & (kBuckets - 1)]++] = k;
      std::swap(packed, scratch);
    }
    std::vector<int32_t> order(n);
    for (std::size_t i = 0; i < n; ++i) order[i] = static_cast<int32_t>(packed[i] & 0xffffffffu);
    return order;
  }
  std::vector<std::pair<uint64_t, int32_t>> keys(n), scratch(n);
  for (std::size_t i = 0; i < n; ++i) keys[i] = {code[i], static_cast<int32_t>(i)};
  std::vector<std::size_t> start(kBuckets);
  for (int shift = 0; shift < 64 && (all >> shift) != 0; shift += kBits) {
    std::fill(start.begin(), start.end(), 0);
    for (const auto& k : keys) ++start[(k.first >> shift) & (kBuckets - 1)];
    std::size_t total = 0;
    for (std::size_t& s : start) {
      const std::size_t c = s;
      s = total;
      total += c;
    }
    for (const auto& k : keys) scratch[start[(k.first >> shift) & (kBuckets - 1)]++] = k;
    std::swap(keys, scratch);
  }
  std::vector<int32_t> order(n);
  for (std::size_t i = 0; i < n; ++i) order[i] = keys[i].second;
  return order;
}

// The indices of `points` in Morton order of a 2^21 grid over their bounding box, ties by index.
inline std::vector<int32_t> spatial_order(const std::vector<Vec3>& points) {
  BoundingBox box;
  for (const Vec3& p : points) box.extend(p);
  const Vec3 extent = (box.max - box.min).cwiseMax(Vec3::Constant(1e-300));
  const double cells = static_cast<double>((1 << 21) - 1);
  const Vec3 scale = Vec3::Constant(cells).cwiseQuotient(extent);
  std::vector<uint64_t> code(points.size());
  parallel_for(static_cast<int64_t>(points.size()), [&](int64_t i) {
    const Vec3 g = (points[i] - box.min).cwiseProduct(scale).cwiseMax(Vec3::Zero()).cwiseMin(Vec3::Constant(cells));
    code[i] = morton_code(static_cast<uint64_t>(g.x()), static_cast<uint64_t>(g.y()), static_cast<uint64_t>(g.z()));
  });
  return order_by_code(code);
}

}  // namespace quadcloud

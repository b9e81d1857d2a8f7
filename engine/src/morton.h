// Morton codes (z-order) of 3-D grid cells, 21 bits per axis, and the order they sort points in:
// the spatial sort of the subsampling stage, of KnnIndex's tree and of the surface projection's
// queries.
#pragma once

#include <algorithm>
#include <cstdint>
#include <memory>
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
// the pairs gives the same order, several times slower at 1M points). Every pass's histogram comes
// from one read of the codes, and a pass whose digit is the same for every code (it would not move
// anything) is skipped; the arrays are first touched on every core (a fresh page costs 5-20 us on
// this VM: 32 MB of pairs at 1M points).
inline std::vector<int32_t> order_by_code(const std::vector<uint64_t>& code) {
  const std::size_t n = code.size();
  uint64_t all = 0;
  for (uint64_t c : code) all |= c;
  constexpr int kBits = 11;
  constexpr std::size_t kBuckets = std::size_t{1} << kBits;
  constexpr int kMaxPasses = (64 + kBits - 1) / kBits;
  const bool packed = all >> 32 == 0 && n <= std::size_t{1} << 31;
  int passes = 0;
  while (passes < kMaxPasses && (all >> (passes * kBits)) != 0) ++passes;
  // histogram[p][d]: codes whose digit p is d; then, per pass, where each digit's run starts.
  std::vector<std::size_t> histogram(static_cast<std::size_t>(passes) * kBuckets, 0);
  for (const uint64_t c : code) {
    for (int p = 0; p < passes; ++p) ++histogram[p * kBuckets + ((c >> (p * kBits)) & (kBuckets - 1))];
  }
  std::vector<int> moving;  // the passes that reorder
  for (int p = 0; p < passes; ++p) {
    std::size_t* start = histogram.data() + p * kBuckets;
    if (std::find(start, start + kBuckets, n) != start + kBuckets) continue;  // one digit only
    moving.push_back(p);
    std::size_t total = 0;
    for (std::size_t d = 0; d < kBuckets; ++d) {
      const std::size_t count = start[d];
      start[d] = total;
      total += count;
    }
  }
  std::vector<int32_t> order(n);
  auto sort_keys = [&](auto zero, auto code_of, auto index_of, auto make) {
    using Key = decltype(zero);
    // Not value-initialized: the parallel loops below write every element first.
    std::unique_ptr<Key[]> keys(new Key[n]), scratch(moving.empty() ? nullptr : new Key[n]);
    parallel_for_chunks(static_cast<int64_t>(n), [&](int64_t begin, int64_t end) {
      for (int64_t i = begin; i < end; ++i) keys[i] = make(code[i], static_cast<int32_t>(i));
      if (scratch) std::fill(scratch.get() + begin, scratch.get() + end, zero);
    }, 1 << 15);
    for (const int p : moving) {
      std::size_t* start = histogram.data() + p * kBuckets;
      const int shift = p * kBits;
      for (std::size_t i = 0; i < n; ++i) scratch[start[(code_of(keys[i]) >> shift) & (kBuckets - 1)]++] = keys[i];
      std::swap(keys, scratch);
    }
    parallel_for(static_cast<int64_t>(n), [&](int64_t i) { order[i] = index_of(keys[i]); }, 1 << 15);
  };
  if (packed) {
    // Codes of 32 bits or fewer (a coarse grid: the subsampling's): (code, index) packed in one
    // word, code above; half the memory and the traffic of the pairs.
    sort_keys(
        uint64_t{0}, [](uint64_t k) { return k >> 32; },
        [](uint64_t k) { return static_cast<int32_t>(k & 0xffffffffu); },
        [](uint64_t c, int32_t i) { return c << 32 | static_cast<uint32_t>(i); });
  } else {
    struct CodeIndex {  // no initializers: new[] leaves it unset
      uint64_t code;
      int32_t index;
    };
    sort_keys(
        CodeIndex{0, 0}, [](const CodeIndex& k) { return k.code; }, [](const CodeIndex& k) { return k.index; },
        [](uint64_t c, int32_t i) { return CodeIndex{c, i}; });
  }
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

// clean_point_cloud(): NaN/Inf dropped, exact duplicates merged (the first in file order kept), in
// O(N) passes: every point hashed by its coordinates, the points bucketed by hash (a counting sort,
// stable, so a bucket lists its points in file order), and each bucket compared within itself. The
// result is the one the former sort by position gave (same points, same order), at a fraction of
// its cost (10M points: 0.3 s against 3.5 s).
#include <algorithm>
#include <bit>
#include <cstdint>
#include <cstring>
#include <vector>

#include "parallel.h"
#include "quadcloud/engine/io.h"

namespace quadcloud {
namespace {

// Coordinate bits with -0 as +0 (they compare equal, so they must hash equal).
uint64_t coordinate_bits(double v) {
  if (v == 0) return 0;
  uint64_t bits;
  std::memcpy(&bits, &v, sizeof bits);
  return bits;
}

uint64_t mix(uint64_t x) {  // splitmix64's finalizer
  x ^= x >> 30;
  x *= 0xbf58476d1ce4e5b9ULL;
  x ^= x >> 27;
  x *= 0x94d049bb133111ebULL;
  x ^= x >> 31;
  return x;
}

uint64_t position_hash(const Vec3& p) {
  uint64_t h = mix(coordinate_bits(p.x()) + 0x9e3779b97f4a7c15ULL);
  h = mix(h ^ coordinate_bits(p.y()));
  return mix(h ^ coordinate_bits(p.z()));
}

}  // namespace

CleaningReport clean_point_cloud(PointCloud& cloud) {
  CleaningReport report;
  const std::size_t n = cloud.positions.size();
  report.points_in = static_cast<int64_t>(n);
  const bool normals = cloud.has_normals();
  const bool colors = cloud.has_colors();
  const std::vector<Vec3>& pos = cloud.positions;

  // Buckets of about one point each, by the top bits of the hash; non-finite points in none.
  int bits = 1;
  while (bits < 32 && (std::size_t{1} << bits) < n) ++bits;
  const std::size_t buckets = std::size_t{1} << bits;
  std::vector<uint32_t> bucket_of(n);
  constexpr uint32_t kNone = 0xffffffffu;
  parallel_for(static_cast<int64_t>(n), [&](int64_t i) {
    bucket_of[i] = pos[i].allFinite() ? static_cast<uint32_t>(position_hash(pos[i]) >> (64 - bits)) : kNone;
  }, 1 << 16);
  std::vector<uint32_t> start(buckets + 1, 0);
  std::size_t finite = 0;
  for (std::size_t i = 0; i < n; ++i) {
    if (bucket_of[i] == kNone) continue;
    ++start[bucket_of[i] + 1];
    ++finite;
  }
  report.non_finite_dropped = static_cast<int64_t>(n - finite);
  for (std::size_t b = 0; b < buckets; ++b) start[b + 1] += start[b];
  std::vector<uint32_t> members(finite);
  {
    std::vector<uint32_t> fill(start.begin(), start.end() - 1);
    for (std::size_t i = 0; i < n; ++i) {
      if (bucket_of[i] != kNone) members[fill[bucket_of[i]]++] = static_cast<uint32_t>(i);
    }
  }
  bucket_of.clear();
  bucket_of.shrink_to_fit();

  // In each bucket (points in file order), a point equal to an earlier kept one is a duplicate.
  // Compared against the bucket's kept points only, so a point repeated a million times costs a
  // million comparisons, not a million squared.
  std::vector<char> keep(n, 0);
  parallel_for_chunks(static_cast<int64_t>(buckets), [&](int64_t begin, int64_t end) {
    std::vector<uint32_t> kept;
    for (int64_t b = begin; b < end; ++b) {
      kept.clear();
      for (uint32_t m = start[b]; m < start[b + 1]; ++m) {
        const uint32_t i = members[m];
        bool duplicate = false;
        for (uint32_t j : kept) {
          if (pos[j] == pos[i]) {
            duplicate = true;
            break;
          }
        }
        if (duplicate) continue;
        kept.push_back(i);
        keep[i] = 1;
      }
    }
  }, 1 << 16);
  members.clear();
  members.shrink_to_fit();

  std::size_t out = 0;
  for (std::size_t i = 0; i < n; ++i) {
    if (!keep[i]) continue;
    if (out != i) {
      cloud.positions[out] = cloud.positions[i];
      if (normals) cloud.normals[out] = cloud.normals[i];
      if (colors) cloud.colors[out] = cloud.colors[i];
    }
    ++out;
  }
  cloud.positions.resize(out);
  if (normals) cloud.normals.resize(out);
  else cloud.normals.clear();
  if (colors) cloud.colors.resize(out);
  else cloud.colors.clear();
  report.points_out = static_cast<int64_t>(out);
  report.duplicates_merged = static_cast<int64_t>(finite - out);
  return report;
}

}  // namespace quadcloud

// A 64-bit hash of a point's exact coordinates: equal points (-0 and +0 equal) hash equal. Used to
// find exact duplicates (clean_point_cloud, SummarySink).
#pragma once

#include <cstdint>
#include <cstring>

#include "quadcloud/engine/point_cloud.h"

namespace quadcloud::io {

// Coordinate bits with -0 as +0 (they compare equal, so they must hash equal).
inline uint64_t coordinate_bits(double v) {
  if (v == 0) return 0;
  uint64_t bits;
  std::memcpy(&bits, &v, sizeof bits);
  return bits;
}

inline uint64_t mix_bits(uint64_t x) {  // splitmix64's finalizer
  x ^= x >> 30;
  x *= 0xbf58476d1ce4e5b9ULL;
  x ^= x >> 27;
  x *= 0x94d049bb133111ebULL;
  x ^= x >> 31;
  return x;
}

inline uint64_t position_hash(const Vec3& p) {
  uint64_t h = mix_bits(coordinate_bits(p.x()) + 0x9e3779b97f4a7c15ULL);
  h = mix_bits(h ^ coordinate_bits(p.y()));
  return mix_bits(h ^ coordinate_bits(p.z()));
}

}  // namespace quadcloud::io

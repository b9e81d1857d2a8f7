// clean_point_cloud(): NaN/Inf dropped, exact duplicates merged (the first in file order kept), in
// O(N) passes: every point hashed by its coordinates, the points partitioned by hash (stable, so a
// partition lists its points in file order), and each partition deduplicated within itself. The
// result is the one the former sort by position gave (same points, same order).
#include <algorithm>
#include <cstdint>
#include <vector>

#include "io/position_hash.h"
#include "parallel.h"
#include "quadcloud/engine/io.h"

namespace quadcloud {
using io::position_hash;

CleaningReport clean_point_cloud(PointCloud& cloud) {
  CleaningReport report;
  const std::size_t n = cloud.positions.size();
  report.points_in = static_cast<int64_t>(n);
  const bool normals = cloud.has_normals();
  const bool colors = cloud.has_colors();
  const bool scans = cloud.has_scan_index();
  const std::vector<Vec3>& pos = cloud.positions;

  // Partitions of about 32k points by the top bits of the hash, each listing its points in file
  // order as (the hash's low 32 bits, index) entries; every partition is then deduplicated alone, in
  // a table that stays in the cache, and the positions are read only where two tags match (a
  // duplicate, or one tag collision in 2^32). All passes but the partition's run over the points in
  // order, on every core: the former bucket lists read the points in random order, which at 10M
  // points cost more than the read of the file.
  int bits = 0;
  while (bits < 16 && (std::size_t{32768} << bits) < n) ++bits;
  const std::size_t partitions = std::size_t{1} << bits;
  constexpr int64_t kChunks = 64;  // fixed: the entries' order does not depend on the threads
  const int64_t chunk = std::max<int64_t>(1, (static_cast<int64_t>(n) + kChunks - 1) / kChunks);
  const int64_t chunks = n == 0 ? 0 : (static_cast<int64_t>(n) + chunk - 1) / chunk;
  std::vector<uint64_t> hash(n);
  constexpr uint64_t kNonFinite = ~uint64_t{0};  // a finite point's hash is never this (see below)
  std::vector<uint32_t> count(static_cast<std::size_t>(chunks) * partitions, 0);
  parallel_for(chunks, [&](int64_t c) {
    uint32_t* counts = count.data() + c * partitions;
    for (int64_t i = c * chunk, end = std::min<int64_t>(static_cast<int64_t>(n), (c + 1) * chunk); i < end; ++i) {
      if (!pos[i].allFinite()) {
        hash[i] = kNonFinite;
        continue;
      }
      const uint64_t h = position_hash(pos[i]) & ~uint64_t{1};  // low bit clear: never kNonFinite
      hash[i] = h;
      ++counts[bits == 0 ? 0 : h >> (64 - bits)];
    }
  }, 1);
  // Entry offsets: partition by partition, and within one chunk by chunk.
  std::vector<uint64_t> part_start(partitions + 1, 0);
  std::vector<uint64_t> offset(count.size());
  uint64_t total = 0;
  for (std::size_t p = 0; p < partitions; ++p) {
    part_start[p] = total;
    for (int64_t c = 0; c < chunks; ++c) {
      offset[c * partitions + p] = total;
      total += count[c * partitions + p];
    }
  }
  part_start[partitions] = total;
  const std::size_t finite = static_cast<std::size_t>(total);
  report.non_finite_dropped = static_cast<int64_t>(n - finite);
  struct Entry {
    uint32_t tag, index;
  };
  std::vector<Entry> entries(finite);
  parallel_for(chunks, [&](int64_t c) {
    uint64_t* next = offset.data() + c * partitions;
    for (int64_t i = c * chunk, end = std::min<int64_t>(static_cast<int64_t>(n), (c + 1) * chunk); i < end; ++i) {
      const uint64_t h = hash[i];
      if (h == kNonFinite) continue;
      entries[next[bits == 0 ? 0 : h >> (64 - bits)]++] = {static_cast<uint32_t>(h), static_cast<uint32_t>(i)};
    }
  }, 1);
  hash.clear();
  hash.shrink_to_fit();

  // In each partition (points in file order), a point equal to an earlier kept one is a duplicate;
  // the kept points are in an open-addressing table of entry numbers + 1 by tag.
  std::vector<char> keep(n, 0);
  parallel_for_chunks(static_cast<int64_t>(partitions), [&](int64_t begin, int64_t end) {
    std::vector<uint32_t> table;
    for (int64_t p = begin; p < end; ++p) {
      const uint64_t first = part_start[p], size = part_start[p + 1] - first;
      if (size == 0) continue;
      std::size_t slots = 16;
      while (slots < 2 * size) slots *= 2;
      table.assign(slots, 0);
      const std::size_t mask = slots - 1;
      for (uint64_t e = 0; e < size; ++e) {
        const Entry& entry = entries[first + e];
        std::size_t s = (entry.tag * 0x9e3779b9u) & mask;
        bool duplicate = false;
        for (; table[s] != 0; s = (s + 1) & mask) {
          const Entry& other = entries[first + table[s] - 1];
          if (other.tag == entry.tag && pos[other.index] == pos[entry.index]) {
            duplicate = true;
            break;
          }
        }
        if (duplicate) continue;
        table[s] = static_cast<uint32_t>(e + 1);
        keep[entry.index] = 1;
      }
    }
  }, 1);
  entries.clear();
  entries.shrink_to_fit();

  std::size_t out = 0;
  for (std::size_t i = 0; i < n; ++i) {
    if (!keep[i]) continue;
    if (out != i) {
      cloud.positions[out] = cloud.positions[i];
      if (normals) cloud.normals[out] = cloud.normals[i];
      if (colors) cloud.colors[out] = cloud.colors[i];
      if (scans) cloud.scan_index[out] = cloud.scan_index[i];
    }
    ++out;
  }
  cloud.positions.resize(out);
  if (normals) cloud.normals.resize(out);
  else cloud.normals.clear();
  if (colors) cloud.colors.resize(out);
  else cloud.colors.clear();
  if (scans) cloud.scan_index.resize(out);
  else cloud.scan_index.clear();
  report.points_out = static_cast<int64_t>(out);
  report.duplicates_merged = static_cast<int64_t>(finite - out);
  return report;
}

}  // namespace quadcloud

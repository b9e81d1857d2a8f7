#include "io/summary_sink.h"

#include <sys/mman.h>

#include <algorithm>
#include <new>
#include <tuple>

#include "io/position_hash.h"
#include "parallel.h"

namespace quadcloud::io {
namespace {

constexpr uint64_t kNonFinite = 1;  // odd: never a finite point's hash
// Partitions of about this many hashes (their table fits the cache), at most 2^16 of them.
constexpr std::size_t kPartitionHashes = 16384;
constexpr int kMaxPartitionBits = 16;
constexpr int64_t kChunks = 64;  // fixed, so that the result does not depend on the threads

}  // namespace

HashBuffer::~HashBuffer() { clear(); }

void HashBuffer::clear() {
  if (data_ != nullptr) ::munmap(data_, capacity_ * sizeof(uint64_t));
  data_ = nullptr;
  size_ = capacity_ = 0;
}

void HashBuffer::reserve(std::size_t n) {
  if (n <= capacity_) return;
  constexpr std::size_t kHugePage = std::size_t{2} << 20;
  const std::size_t bytes = (n * sizeof(uint64_t) + kHugePage - 1) / kHugePage * kHugePage;
  void* p = data_ == nullptr ? ::mmap(nullptr, bytes, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0)
                             : ::mremap(data_, capacity_ * sizeof(uint64_t), bytes, MREMAP_MAYMOVE);
  if (p == MAP_FAILED) throw std::bad_alloc();
  ::madvise(p, bytes, MADV_HUGEPAGE);
  data_ = static_cast<uint64_t*>(p);
  capacity_ = bytes / sizeof(uint64_t);
}

void HashBuffer::grow_by(std::size_t n) {
  if (size_ + n > capacity_) reserve(std::max(size_ + n, 2 * capacity_));
  size_ += n;
}

uint64_t SummarySink::hash(const Vec3& p) { return position_hash(p) & ~uint64_t{1}; }

Status SummarySink::begin(const CloudHeader& header) {
  header_ = header;
  if (header.declared_points > 0) hashes_.reserve(static_cast<std::size_t>(header.declared_points));
  return Status::ok();
}

Status SummarySink::add(const PointBatch& batch) {
  const std::size_t n = batch.positions.size();
  if (n == 0) return Status::ok();
  points_ += static_cast<int64_t>(n);
  if (!batch.normals.empty()) with_normals_ += static_cast<int64_t>(n);
  if (!batch.colors.empty()) with_colors_ += static_cast<int64_t>(n);
  if (!batch.intensities.empty()) with_intensity_ += static_cast<int64_t>(n);
  const std::size_t base = hashes_.size();
  hashes_.grow_by(n);
  // The hashes, and per part of the batch its box and non-finite count, on every core.
  constexpr int64_t kParts = 16;
  const int64_t part = (static_cast<int64_t>(n) + kParts - 1) / kParts;
  BoundingBox boxes[kParts];
  int64_t non_finite[kParts] = {};
  parallel_for(kParts, [&](int64_t k) {
    const auto end = static_cast<std::size_t>(std::min<int64_t>(static_cast<int64_t>(n), (k + 1) * part));
    for (auto i = static_cast<std::size_t>(k * part); i < end; ++i) {
      const Vec3& p = batch.positions[i];
      if (!p.allFinite()) {
        hashes_[base + i] = kNonFinite;
        ++non_finite[k];
        continue;
      }
      boxes[k].extend(p);
      hashes_[base + i] = hash(p);
    }
  }, 1);
  for (int64_t k = 0; k < kParts; ++k) {
    non_finite_ += non_finite[k];
    if (!boxes[k].empty()) {
      box_.extend(boxes[k].min);
      box_.extend(boxes[k].max);
    }
  }
  return Status::ok();
}

std::vector<uint64_t> SummarySink::repeated_hashes() {
  // The finite points' hashes to the front, then partitioned in place by their top bits (American
  // flag sort): no second array of fresh pages, which cost more here than the partitioning itself.
  std::size_t n = 0;
  for (std::size_t i = 0; i < hashes_.size(); ++i) {
    if (hashes_[i] != kNonFinite) hashes_[n++] = hashes_[i];
  }
  uint64_t* sorted = hashes_.data();
  int bits = 0;
  while (bits < kMaxPartitionBits && (kPartitionHashes << bits) < n) ++bits;
  const std::size_t partitions = std::size_t{1} << bits;
  auto partition_of = [bits](uint64_t h) { return bits == 0 ? std::size_t{0} : static_cast<std::size_t>(h >> (64 - bits)); };
  const int64_t chunk = std::max<int64_t>(1, (static_cast<int64_t>(n) + kChunks - 1) / kChunks);
  const int64_t chunks = n == 0 ? 0 : (static_cast<int64_t>(n) + chunk - 1) / chunk;
  std::vector<uint32_t> count(static_cast<std::size_t>(chunks) * partitions, 0);
  parallel_for(chunks, [&](int64_t c) {
    uint32_t* counts = count.data() + c * partitions;
    for (int64_t i = c * chunk, end = std::min<int64_t>(static_cast<int64_t>(n), (c + 1) * chunk); i < end; ++i) {
      ++counts[partition_of(sorted[i])];
    }
  }, 1);
  std::vector<uint64_t> part_start(partitions + 1, 0);
  uint64_t total = 0;
  for (std::size_t p = 0; p < partitions; ++p) {
    part_start[p] = total;
    for (int64_t c = 0; c < chunks; ++c) total += count[c * partitions + p];
  }
  part_start[partitions] = total;
  std::vector<uint64_t> next(part_start.begin(), part_start.end() - 1);
  for (std::size_t p = 0; p < partitions; ++p) {
    while (next[p] < part_start[p + 1]) {
      uint64_t v = sorted[next[p]];
      std::size_t q = partition_of(v);
      while (q != p) {  // carry v to its partition, taking what was there, until one belongs here
        std::swap(v, sorted[next[q]++]);
        q = partition_of(v);
      }
      sorted[next[p]++] = v;
    }
  }
  // Repeats within each partition, through an open-addressing table of hash | 1 (never 0, empty).
  std::vector<std::vector<uint64_t>> repeated(partitions);
  parallel_for_chunks(static_cast<int64_t>(partitions), [&](int64_t begin, int64_t end) {
    std::vector<uint64_t> table;
    for (int64_t p = begin; p < end; ++p) {
      const uint64_t first = part_start[p], size = part_start[p + 1] - first;
      if (size < 2) continue;
      std::size_t slots = 16;
      while (slots < 2 * size) slots *= 2;
      table.assign(slots, 0);
      const std::size_t mask = slots - 1;
      for (uint64_t e = first; e < first + size; ++e) {
        const uint64_t key = sorted[e] | 1;
        std::size_t s = static_cast<std::size_t>(key * 0x9e3779b97f4a7c15ULL >> 32) & mask;
        for (; table[s] != 0 && table[s] != key; s = (s + 1) & mask) {
        }
        if (table[s] == key) repeated[p].push_back(sorted[e]);
        else table[s] = key;
      }
      std::sort(repeated[p].begin(), repeated[p].end());
      repeated[p].erase(std::unique(repeated[p].begin(), repeated[p].end()), repeated[p].end());
    }
  }, 1);
  hashes_.clear();
  std::vector<uint64_t> out;
  for (const std::vector<uint64_t>& r : repeated) out.insert(out.end(), r.begin(), r.end());
  std::sort(out.begin(), out.end());
  return out;
}

Status RepeatSink::add(const PointBatch& batch) {
  for (const Vec3& p : batch.positions) {
    if (!p.allFinite()) continue;
    const uint64_t h = SummarySink::hash(p);
    if (std::binary_search(hashes_.begin(), hashes_.end(), h)) points_.emplace_back(h, p);
  }
  return Status::ok();
}

int64_t RepeatSink::duplicates() {
  // -0 and +0 compare equal: make them one value before sorting by coordinates.
  for (auto& [h, p] : points_) {
    for (int k = 0; k < 3; ++k) {
      if (p[k] == 0) p[k] = 0;
    }
  }
  std::sort(points_.begin(), points_.end(), [](const auto& a, const auto& b) {
    return std::tie(a.first, a.second.x(), a.second.y(), a.second.z()) <
           std::tie(b.first, b.second.x(), b.second.y(), b.second.z());
  });
  int64_t duplicates = 0;
  for (std::size_t i = 1; i < points_.size(); ++i) {
    if (points_[i].first == points_[i - 1].first && points_[i].second == points_[i - 1].second) ++duplicates;
  }
  return duplicates;
}

}  // namespace quadcloud::io

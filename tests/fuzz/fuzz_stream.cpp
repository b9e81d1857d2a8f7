// libFuzzer target: the streaming path over arbitrary bytes. The first byte picks the mode and the
// reduction's options; the rest is either a file for the streaming readers (sniffed, or PLY, LAS,
// PCD, PTX, E57 forced) reduced as stream_point_cloud_file() does, or raw doubles fed straight to the
// reducing sink in batches of odd sizes (NaN, infinities and coordinates past the grid's range
// included). Beyond not crashing, the reduction's promises are checked and a broken one aborts: at
// most max_points kept, the counts add up, the probes bounded, and (raw mode) the kept points are
// exactly one per occupied voxel of the final edge, each the first of its voxel in input order.
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <map>
#include <span>
#include <tuple>
#include <vector>

#include "io/reducing_sink.h"
#include "io/stream_bytes.h"

namespace {

using quadcloud::Vec3;

void check_at(bool ok, int line) {
  if (ok) return;
  std::fprintf(stderr, "fuzz_stream: a promise of the reduction failed (fuzz_stream.cpp:%d)\n", line);
  std::abort();
}
#define check(ok) check_at((ok), __LINE__)

// floor(x / cell) of the exact quotient: a negative x whose quotient underflows to -0 is in cell -1.
int64_t index_of(double x, double cell) {
  const double q = x / cell;
  return q == 0 && x < 0 ? -1 : static_cast<int64_t>(std::floor(q));
}

std::tuple<int64_t, int64_t, int64_t> voxel(const Vec3& p, double cell) {
  return {index_of(p.x(), cell), index_of(p.y(), cell), index_of(p.z(), cell)};
}

void raw(const uint8_t* data, size_t size, uint8_t mode) {
  quadcloud::io::ReduceOptions options;
  options.max_points = 1 + (mode & 0x1f);
  options.probes = (mode >> 5) & 3;
  options.min_cell = (mode & 0x80) ? 0.25 : 0;
  std::vector<Vec3> points(size / 24);
  for (size_t i = 0; i < points.size(); ++i) {
    double v[3];
    std::memcpy(v, data + 24 * i, 24);
    points[i] = Vec3(v[0], v[1], v[2]);
  }
  const bool with_normals = (mode & 0x40) != 0;
  std::vector<Vec3> normals(with_normals ? points.size() : 0, Vec3(0, 0, 1));
  quadcloud::io::ReducingSink sink(options);
  check(sink.begin({}).is_ok());
  size_t first = 0, step = 1;
  while (first < points.size()) {
    const size_t count = std::min(step, points.size() - first);
    quadcloud::io::PointBatch batch;
    batch.positions = std::span<const Vec3>(points.data() + first, count);
    if (with_normals) batch.normals = std::span<const Vec3>(normals.data() + first, count);
    if (!sink.add(batch).is_ok()) return;
    first += count;
    step = step * 3 % 7 + 1;
  }
  const double cell = sink.cell();
  const int64_t non_finite = sink.non_finite();
  check(sink.points_read() == static_cast<int64_t>(points.size()));
  std::vector<Vec3> probes = sink.take_probes();
  quadcloud::PointCloud kept = sink.take();
  check(static_cast<int64_t>(kept.size()) <= std::max<int64_t>(options.max_points, 8));  // 8: see the sink
  check(static_cast<int64_t>(probes.size()) <= options.probes);
  check(kept.normals.size() == (with_normals ? kept.size() : 0));
  // The voxel thinning of the whole input at the final edge: of each occupied voxel its first point.
  std::map<std::tuple<int64_t, int64_t, int64_t>, Vec3> first_of;
  int64_t finite = 0;
  for (const Vec3& p : points) {
    if (!p.allFinite()) continue;
    ++finite;
    if (cell > 0 && (p / cell).cwiseAbs().maxCoeff() < 4.0e18) first_of.emplace(voxel(p, cell), p);
  }
  check(finite + non_finite == static_cast<int64_t>(points.size()));
  check(static_cast<int64_t>(probes.size()) == std::min<int64_t>(finite, options.probes));
  if (finite == 0) {
    check(kept.positions.empty());
    return;
  }
  check(cell > 0);  // infinite when coordinates near the largest double fill more than max_points voxels
  check(kept.size() == first_of.size());
  for (const Vec3& p : kept.positions) {
    auto it = first_of.find(voxel(p, cell));
    check(it != first_of.end() && it->second == p);
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1) return 0;
  const uint8_t mode = data[0];
  const uint8_t* rest = data + 1;
  const size_t n = size - 1;
  if ((mode & 7) == 7) {
    if (n >= 1) raw(rest + 1, n - 1, rest[0]);
    return 0;
  }
  static constexpr quadcloud::FileFormat kFormats[] = {
      quadcloud::FileFormat::kUnknown, quadcloud::FileFormat::kPly, quadcloud::FileFormat::kLas,
      quadcloud::FileFormat::kPcd,     quadcloud::FileFormat::kPtx, quadcloud::FileFormat::kE57,
      quadcloud::FileFormat::kUnknown};
  quadcloud::StreamOptions options;
  options.max_points = 1 + ((mode >> 3) & 0xf) * 4;
  options.probes = (mode >> 7) ? 3 : 0;
  options.limits.max_points = 1 << 20;
  options.limits.max_faces = 1 << 21;
  options.limits.max_decoder_bytes = 64 << 20;
  auto s = quadcloud::io::stream_point_cloud_bytes(std::span<const uint8_t>(rest, n), kFormats[mode & 7], options);
  if (!s.is_ok()) return 0;
  check(static_cast<int64_t>(s->cloud.size()) <= std::max<int64_t>(options.max_points, 8));
  check(static_cast<int64_t>(s->summary.probes.size()) <= options.probes);
  check(s->cleaning.points_in == s->summary.points);
  check(s->cleaning.points_out == static_cast<int64_t>(s->cloud.size()));
  check(s->cleaning.duplicates_merged >= 0 && s->cleaning.non_finite_dropped >= 0);
  check(s->cloud.normals.empty() || s->cloud.normals.size() == s->cloud.size());
  for (const Vec3& p : s->cloud.positions) check(p.allFinite());
  return 0;
}

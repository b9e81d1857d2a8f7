// gen_cloud SHAPE N OUT.ply [--seed S] [--noise F] [--float32]: write a generated cloud (no normals)
// for the benchmarks.
// SHAPE: sphere (r 1), torus (R 1, r 0.4), double_torus, cylinder (r 1, h 2, open), plane (2 x 2), and
// saddle (z = (x^2 - y^2) / 2 over 2 x 2, open), tube (r 0.5, length 4, open), and
// the failure classes of issue 13: holey_plate (1 x 1 x 0.1, 4 x 4 holes of radius 0.025 / 0.04),
// pretzel (unit sphere, 3 handles of tube radius 0.06), pretzel_thin (the same with 5 handles of tube
// radius 0.035), sheets (two unit squares 2 spacings apart), folded_sheet (the same joined along a side),
// noisy_ellipsoid (semi-axes 1, 0.7, 0.5, noise sigma 0.05).
// --float32 writes float coordinates (12 bytes a point, what scanners' PLY exports hold) instead of
// double. Above kChunk points the cloud is generated and written kChunk points at a time (chunk c
// with seed S + c), so that a 100M-point cloud needs no more memory than a 10M one.
#include <cstdio>
#include <cstdlib>
#include <cmath>
#include <cstring>
#include <string>
#include <vector>

#include "quadcloud/engine/io.h"
#include "support/shapes.h"

namespace {

constexpr int64_t kChunk = 10'000'000;

bool generate(const std::string& shape, int n, uint64_t seed, double noise, quadcloud::PointCloud* cloud) {
  namespace t = quadcloud::testing;
  if (shape == "sphere") *cloud = t::sample_sphere(n, 1.0, seed);
  else if (shape == "torus") *cloud = t::sample_torus(n, 1.0, 0.4, seed);
  else if (shape == "double_torus") *cloud = t::sample_double_torus(n, seed);
  else if (shape == "cylinder") *cloud = t::sample_cylinder(n, 1.0, 2.0, seed);
  else if (shape == "plane") *cloud = t::sample_plane(n, 2.0, 2.0, seed);
  else if (shape == "saddle") *cloud = t::sample_saddle(n, 2.0, 0.5, seed);
  else if (shape == "tube") *cloud = t::sample_cylinder(n, 0.5, 4.0, seed);
  else if (shape == "holey_plate") *cloud = t::sample_holey_plate(n, 1.0, 0.1, 4, 0.025, 0.04, seed);
  else if (shape == "pretzel") *cloud = t::sample_pretzel(n, 3, 0.06, seed);
  else if (shape == "pretzel_thin") *cloud = t::sample_pretzel(n, 5, 0.035, seed);
  else if (shape == "sheets") *cloud = t::sample_parallel_sheets(n, 1.0, 2.0 * std::sqrt(2.0 / n), seed);
  else if (shape == "folded_sheet") *cloud = t::sample_folded_sheet(n, 1.0, 2.0 * std::sqrt(2.0 / n), seed);
  else if (shape == "noisy_ellipsoid") *cloud = t::sample_noisy_ellipsoid(n, 1.0, 0.7, 0.5, 0.05, seed);
  else return false;
  if (noise > 0) t::add_noise(*cloud, noise, seed + 1);
  cloud->normals.clear();
  return true;
}

// Binary little-endian PLY, written chunk by chunk.
int write_chunked(const std::string& shape, int64_t n, uint64_t seed, double noise, bool float32, const char* path) {
  FILE* f = std::fopen(path, "wb");
  if (f == nullptr) {
    std::fprintf(stderr, "gen_cloud: cannot create %s\n", path);
    return 1;
  }
  const char* type = float32 ? "float" : "double";
  std::fprintf(f, "ply\nformat binary_little_endian 1.0\ncomment written by gen_cloud\nelement vertex %lld\n"
               "property %s x\nproperty %s y\nproperty %s z\nend_header\n", static_cast<long long>(n), type, type, type);
  std::vector<char> buffer;
  for (int64_t done = 0, c = 0; done < n; done += kChunk, ++c) {
    quadcloud::PointCloud cloud;
    const int count = static_cast<int>(std::min<int64_t>(kChunk, n - done));
    if (!generate(shape, count, seed + static_cast<uint64_t>(c), noise, &cloud)) {
      std::fprintf(stderr, "gen_cloud: unknown shape '%s'\n", shape.c_str());
      std::fclose(f);
      return 2;
    }
    buffer.clear();
    for (const quadcloud::Vec3& p : cloud.positions) {
      for (int a = 0; a < 3; ++a) {
        if (float32) {
          const float v = static_cast<float>(p[a]);
          buffer.insert(buffer.end(), reinterpret_cast<const char*>(&v), reinterpret_cast<const char*>(&v) + 4);
        } else {
          const double v = p[a];
          buffer.insert(buffer.end(), reinterpret_cast<const char*>(&v), reinterpret_cast<const char*>(&v) + 8);
        }
      }
    }
    if (std::fwrite(buffer.data(), 1, buffer.size(), f) != buffer.size()) {
      std::fprintf(stderr, "gen_cloud: cannot write %s\n", path);
      std::fclose(f);
      return 1;
    }
  }
  return std::fclose(f) == 0 ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 4) {
    std::fprintf(stderr, "usage: gen_cloud SHAPE N OUT.ply [--seed S] [--noise FRACTION_OF_DIAGONAL] [--float32]\n");
    return 2;
  }
  const std::string shape = argv[1];
  const long long n = std::atoll(argv[2]);
  uint64_t seed = 1;
  double noise = 0;
  bool float32 = false;
  for (int i = 4; i < argc; ++i) {
    if (std::strcmp(argv[i], "--float32") == 0) float32 = true;
    if (i + 1 >= argc) continue;
    if (std::strcmp(argv[i], "--seed") == 0) seed = std::strtoull(argv[i + 1], nullptr, 10);
    if (std::strcmp(argv[i], "--noise") == 0) noise = std::atof(argv[i + 1]);
  }
  if (n <= 0) {
    std::fprintf(stderr, "gen_cloud: N must be positive\n");
    return 2;
  }
  if (n > kChunk) return write_chunked(shape, n, seed, noise, float32, argv[3]);
  quadcloud::PointCloud cloud;
  if (!generate(shape, static_cast<int>(n), seed, noise, &cloud)) {
    std::fprintf(stderr, "gen_cloud: unknown shape '%s'\n", shape.c_str());
    return 2;
  }
  quadcloud::WriteOptions options;
  options.ply_float64 = !float32;
  quadcloud::Status s = quadcloud::write_point_cloud_file(cloud, argv[3], quadcloud::FileFormat::kUnknown, options);
  if (!s.is_ok()) {
    std::fprintf(stderr, "gen_cloud: %s\n", s.to_string().c_str());
    return 1;
  }
  return 0;
}

// gen_cloud SHAPE N OUT.ply [--seed S] [--noise F]: write a generated cloud (no normals) for the benchmarks.
// SHAPE: sphere (r 1), torus (R 1, r 0.4), double_torus, cylinder (r 1, h 2, open), plane (2 x 2), and
// saddle (z = (x^2 - y^2) / 2 over 2 x 2, open), tube (r 0.5, length 4, open), and
// the failure classes of issue 13: holey_plate (1 x 1 x 0.1, 4 x 4 holes of radius 0.025 / 0.04),
// pretzel (unit sphere, 3 handles of tube radius 0.06), sheets (two unit squares 2 spacings apart),
// noisy_ellipsoid (semi-axes 1, 0.7, 0.5, noise sigma 0.05).
#include <cstdio>
#include <cstdlib>
#include <cmath>
#include <cstring>
#include <string>

#include "quadcloud/engine/io.h"
#include "support/shapes.h"

int main(int argc, char** argv) {
  if (argc < 4) {
    std::fprintf(stderr, "usage: gen_cloud SHAPE N OUT.ply [--seed S] [--noise FRACTION_OF_DIAGONAL]\n");
    return 2;
  }
  const std::string shape = argv[1];
  const int n = std::atoi(argv[2]);
  uint64_t seed = 1;
  double noise = 0;
  for (int i = 4; i + 1 < argc; i += 2) {
    if (std::strcmp(argv[i], "--seed") == 0) seed = std::strtoull(argv[i + 1], nullptr, 10);
    if (std::strcmp(argv[i], "--noise") == 0) noise = std::atof(argv[i + 1]);
  }
  namespace t = quadcloud::testing;
  quadcloud::PointCloud cloud;
  if (shape == "sphere") cloud = t::sample_sphere(n, 1.0, seed);
  else if (shape == "torus") cloud = t::sample_torus(n, 1.0, 0.4, seed);
  else if (shape == "double_torus") cloud = t::sample_double_torus(n, seed);
  else if (shape == "cylinder") cloud = t::sample_cylinder(n, 1.0, 2.0, seed);
  else if (shape == "plane") cloud = t::sample_plane(n, 2.0, 2.0, seed);
  else if (shape == "saddle") cloud = t::sample_saddle(n, 2.0, 0.5, seed);
  else if (shape == "tube") cloud = t::sample_cylinder(n, 0.5, 4.0, seed);
  else if (shape == "holey_plate") cloud = t::sample_holey_plate(n, 1.0, 0.1, 4, 0.025, 0.04, seed);
  else if (shape == "pretzel") cloud = t::sample_pretzel(n, 3, 0.06, seed);
  else if (shape == "sheets") cloud = t::sample_parallel_sheets(n, 1.0, 2.0 * std::sqrt(2.0 / n), seed);
  else if (shape == "noisy_ellipsoid") cloud = t::sample_noisy_ellipsoid(n, 1.0, 0.7, 0.5, 0.05, seed);
  else {
    std::fprintf(stderr, "gen_cloud: unknown shape '%s'\n", shape.c_str());
    return 2;
  }
  if (noise > 0) t::add_noise(cloud, noise, seed + 1);
  cloud.normals.clear();
  quadcloud::Status s = quadcloud::write_point_cloud_file(cloud, argv[3]);
  if (!s.is_ok()) {
    std::fprintf(stderr, "gen_cloud: %s\n", s.to_string().c_str());
    return 1;
  }
  return 0;
}

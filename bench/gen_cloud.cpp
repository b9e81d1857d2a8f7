// gen_cloud SHAPE N OUT.ply [--seed S] [--noise F]: write a generated cloud (no normals) for the benchmarks.
// SHAPE: sphere (r 1), torus (R 1, r 0.4), double_torus, cylinder (r 1, h 2, open), plane (2 x 2).
#include <cstdio>
#include <cstdlib>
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

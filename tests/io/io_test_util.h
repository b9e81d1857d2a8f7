// Helpers shared by the geometry I/O tests.
#pragma once

#include <gtest/gtest.h>

#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <random>
#include <span>
#include <string>
#include <vector>

#include "quadcloud/engine/io.h"

namespace quadcloud::testing {

inline std::span<const uint8_t> as_bytes(const std::string& s) {
  return {reinterpret_cast<const uint8_t*>(s.data()), s.size()};
}

// A cloud of `n` distinct random points with unit normals and colours, seeded.
inline PointCloud random_cloud(int n, uint64_t seed, bool normals = true, bool colors = true) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-10.0, 10.0);
  PointCloud c;
  for (int i = 0; i < n; ++i) {
    c.positions.emplace_back(u(rng), u(rng), u(rng));
    if (normals) c.normals.push_back(Vec3(u(rng), u(rng), u(rng)).normalized());
    if (colors) c.colors.push_back({static_cast<uint8_t>(rng()), static_cast<uint8_t>(rng()), static_cast<uint8_t>(rng())});
  }
  return c;
}

// A mixed mesh: a 4 x 3 grid of quads (one of them split into two triangles), plus a pentagon.
inline Mesh mixed_mesh() {
  Mesh m;
  const int nx = 5, ny = 4;
  for (int j = 0; j < ny; ++j) {
    for (int i = 0; i < nx; ++i) m.vertices.emplace_back(0.5 * i, 0.25 * j + 0.01 * i * i, 0.1 * i * j);
  }
  for (int j = 0; j + 1 < ny; ++j) {
    for (int i = 0; i + 1 < nx; ++i) {
      const int a = j * nx + i, b = a + 1, c = a + nx + 1, d = a + nx;
      if (i == 1 && j == 1) {
        m.add_face({a, b, c});
        m.add_face({a, c, d});
      } else {
        m.add_face({a, b, c, d});
      }
    }
  }
  // A convex pentagon beside the grid, sharing the grid's right edge (vertices 4 -> 9).
  const int base = static_cast<int>(m.vertices.size());
  m.vertices.emplace_back(2.6, 0.1, 0.0);
  m.vertices.emplace_back(2.8, 0.3, 0.0);
  m.vertices.emplace_back(2.5, 0.6, 0.0);
  m.add_face({4, base, base + 1, base + 2, 9});
  return m;
}

inline int count_faces_of_size(const Mesh& m, int size) {
  int n = 0;
  for (std::size_t f = 0; f < m.face_count(); ++f) n += m.face_size(f) == size;
  return n;
}

// Each face as its corner positions, rotated to start at the smallest position, the list sorted:
// equal for two meshes with the same polygons whatever the vertex and face order.
inline std::vector<std::vector<std::array<double, 3>>> canonical_faces(const Mesh& m) {
  std::vector<std::vector<std::array<double, 3>>> faces;
  for (std::size_t f = 0; f < m.face_count(); ++f) {
    std::vector<std::array<double, 3>> face;
    for (int32_t v : m.face(f)) face.push_back({m.vertices[v].x(), m.vertices[v].y(), m.vertices[v].z()});
    std::rotate(face.begin(), std::min_element(face.begin(), face.end()), face.end());
    faces.push_back(face);
  }
  std::sort(faces.begin(), faces.end());
  return faces;
}

inline std::string temp_dir() {
  const char* base = std::getenv("TMPDIR");
  std::string dir = std::string(base ? base : "/tmp") + "/quadcloud_io_test_" + std::to_string(::getpid());
  std::filesystem::create_directories(dir);
  return dir;
}

inline void write_text(const std::string& path, const std::string& data) {
  std::ofstream out(path, std::ios::binary);
  out << data;
}

inline std::string read_text(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

inline bool have_program(const std::string& name) {
  return std::system(("command -v " + name + " >/dev/null 2>&1").c_str()) == 0;
}

}  // namespace quadcloud::testing

// Point clouds as upload bytes for service tests, written by hand (ASCII PLY) so they do not
// depend on the I/O library under test elsewhere.
#pragma once

#include <cstdio>
#include <fstream>
#include <string>

#include "quadcloud/engine/point_cloud.h"

namespace quadcloud::testing {

inline std::string ascii_ply(const PointCloud& cloud) {
  std::string out = "ply\nformat ascii 1.0\ncomment quadcloud test cloud\nelement vertex " +
                    std::to_string(cloud.size()) + "\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
  char line[96];
  for (const Vec3& p : cloud.positions) {
    std::snprintf(line, sizeof line, "%.6f %.6f %.6f\n", p.x(), p.y(), p.z());
    out += line;
  }
  return out;
}

inline void write_text_file(const std::string& path, const std::string& bytes) {
  std::ofstream(path, std::ios::binary) << bytes;
}

inline std::string read_text_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

}  // namespace quadcloud::testing

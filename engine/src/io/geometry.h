// What every reader in engine/src/io hands back to the facade (io.cpp): the points with their
// attributes, and the faces when the file has them.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "quadcloud/engine/mesh.h"
#include "quadcloud/engine/point_cloud.h"
#include "quadcloud/engine/status.h"

namespace quadcloud::io {

struct ParsedGeometry {
  PointCloud cloud;                      // every vertex of the file, in file order
  std::vector<int32_t> face_offsets{0};  // F + 1 offsets into face_indices (filled only when asked)
  std::vector<int32_t> face_indices;     // 0-based indices into cloud.positions
  int64_t faces_in_file = 0;             // faces the file holds (counted even when not kept)
  int scans = 1;                         // scans merged (PTX, E57)
  bool has_intensity = false;            // every point had an intensity (not kept)
};

// kInvalidArgument unless every face has 3+ corners with indices in [0, V) and offsets are sane.
Status validate_mesh(const Mesh& mesh, const std::string& stage);

// A Mesh over the parsed points and faces (moves them out of `geometry`).
Mesh to_mesh(ParsedGeometry&& geometry);

}  // namespace quadcloud::io

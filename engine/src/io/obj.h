// Wavefront OBJ reading (untrusted text) and writing.
//
// Reads `v x y z [w]` and `v x y z r g b` (colours 0..1), `vn`, and polygon faces `f` in the forms
// `a`, `a/b`, `a//c`, `a/b/c`, with 1-based or negative (relative) indices. Other statements are
// ignored. Per-vertex normals are taken when the file has exactly as many `vn` as `v` lines.
#pragma once

#include <cstdint>
#include <span>
#include <vector>

#include "io/geometry.h"
#include "quadcloud/engine/io.h"
#include "quadcloud/engine/mesh.h"
#include "quadcloud/engine/status.h"

namespace quadcloud::io {

StatusOr<ParsedGeometry> read_obj(std::span<const uint8_t> bytes, const ReadLimits& limits, bool keep_faces);

// `v` lines (%.17g, so the round trip is exact), `vn` lines when the cloud has normals and
// `v x y z r g b` when it has colours.
std::vector<uint8_t> write_obj_cloud(const PointCloud& cloud);
// `v` lines and one `f` line per polygon (quads stay quads).
StatusOr<std::vector<uint8_t>> write_obj_mesh(const Mesh& mesh);

}  // namespace quadcloud::io

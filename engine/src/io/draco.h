// Draco (.drc) decoding from untrusted bytes and encoding, through libdraco.
//
// Point clouds and triangle meshes of bitstreams 1.x to 2.3 (sequential, kd-tree, Edgebreaker). A
// mesh gives its points (one per distinct position-attribute value) and its faces; quads encoded
// through Draco's `added_edges` polygon convention (per-corner GENERIC uint8 attribute whose
// metadata has name = "added_edges"; a corner is 1 when the edge opposite it is an added diagonal)
// come back as quads. Before libdraco sees the bytes, the header and the declared counts are
// checked against the limits and the size of the input, so a hostile stream cannot make it allocate
// without bound.
#pragma once

#include <cstdint>
#include <span>
#include <vector>

#include "io/geometry.h"
#include "quadcloud/engine/io.h"
#include "quadcloud/engine/mesh.h"
#include "quadcloud/engine/status.h"

namespace quadcloud::io {

// Decode a Draco point cloud or mesh. Errors: kParseError (malformed, truncated), kUnsupported
// (unknown bitstream version or geometry type), kTooLarge (counts over `limits`).
StatusOr<ParsedGeometry> read_draco(std::span<const uint8_t> bytes, const ReadLimits& limits, bool keep_faces);

// A triangle/quad/polygon mesh; polygons are fanned from their first corner and flagged through
// `added_edges`, encoded with Edgebreaker. options.draco_position_bits > 0 quantizes positions,
// 0 keeps them as float32 (Edgebreaker has no float64 path that survives quantization-free decoding
// in every tool).
StatusOr<std::vector<uint8_t>> write_draco_mesh(const Mesh& mesh, const WriteOptions& options);
// A point cloud with its normals and colours. options.draco_position_bits == 0 is lossless: float64
// positions and normals, sequential encoding, point order kept (bit-exact round trip). Otherwise
// quantized and kd-tree encoded (points reordered).
StatusOr<std::vector<uint8_t>> write_draco_cloud(const PointCloud& cloud, const WriteOptions& options);

}  // namespace quadcloud::io

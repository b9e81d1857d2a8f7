// PLY (Stanford polygon file format) reading from untrusted bytes, and writing.
//
// Reads ascii 1.0, binary_little_endian 1.0 and binary_big_endian 1.0; x/y/z (and nx/ny/nz,
// red/green/blue) in any order and of any scalar type; other properties and elements, lists
// included, are skipped; `comment` and `obj_info` lines are ignored; LF or CRLF header lines.
// Faces come from the `face` element's `vertex_indices` (or `vertex_index`) list. Every count is
// checked against the bytes left before anything is allocated.
#pragma once

#include <cstdint>
#include <functional>
#include <span>
#include <vector>

#include "io/geometry.h"
#include "io/point_sink.h"
#include "quadcloud/engine/io.h"
#include "quadcloud/engine/mesh.h"
#include "quadcloud/engine/status.h"

namespace quadcloud::io {

// Parse a PLY file. Faces are validated always (indices in range, at least 3 corners) and kept in
// the result only when `keep_faces`. Errors: kParseError, kUnsupported (other format versions),
// kTooLarge (more than `limits` allow).
StatusOr<ParsedGeometry> read_ply(std::span<const uint8_t> bytes, const ReadLimits& limits, bool keep_faces);

// The same, the vertices handed to `sink` in batches of 65536 in file order (faces validated and
// counted, not kept); `on_batch`, when set, is told after each batch how many bytes of `bytes` were
// read (progress, and releasing the pages of a memory map behind them); a non-ok status from it or
// from the sink stops the read and is returned. Returns the number of faces in the file.
StatusOr<int64_t> stream_ply(std::span<const uint8_t> bytes, const ReadLimits& limits, PointSink& sink,
                             const std::function<Status(std::size_t)>& on_batch = {});

// Write a cloud (no faces) or a mesh's vertices and faces, binary little endian or ascii. With
// `float64` coordinates and normals are doubles (ascii %.17g), so round trips are bit-exact; else
// floats (ascii %.9g). Colours are uchar; faces `list uchar int vertex_indices` (`list int int`
// when a face has more than 255 corners).
std::vector<uint8_t> write_ply_cloud(const PointCloud& cloud, bool binary, bool float64);
StatusOr<std::vector<uint8_t>> write_ply_mesh(const Mesh& mesh, bool binary, bool float64);

}  // namespace quadcloud::io

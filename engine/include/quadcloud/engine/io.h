// Geometry I/O: reading point clouds and meshes from untrusted bytes, writing meshes and clouds.
//
// Formats: PLY (ascii, binary little and big endian), Draco (.drc point clouds and meshes; a mesh
// gives its points), OBJ, XYZ/PTS text. Every reader checks each size against the bytes left
// before allocating, and never hands untrusted PLY to Draco's own PLY reader.
#pragma once

#include <cstdint>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "quadcloud/engine/diagnostics.h"
#include "quadcloud/engine/mesh.h"
#include "quadcloud/engine/point_cloud.h"
#include "quadcloud/engine/status.h"

namespace quadcloud {

enum class FileFormat { kUnknown, kPly, kDraco, kObj, kXyz };

std::string_view file_format_name(FileFormat format);  // "ply", "draco", "obj", "xyz", "unknown"

// Format from the first bytes ("ply" line, "DRACO" magic); kUnknown if neither (OBJ/XYZ are not sniffed).
FileFormat sniff_format(std::span<const uint8_t> head);
// Format from a path's extension (.ply, .drc, .obj, .xyz, .pts); kUnknown otherwise.
FileFormat format_from_extension(std::string_view path);

struct ReadLimits {
  int64_t max_points = 50'000'000;  // more declared points than this is kTooLarge
  int64_t max_faces = 100'000'000;  // more declared faces than this is kTooLarge
  // Heap libdraco may hold while decoding one stream: the smaller of this and 256 MiB + 512 bytes
  // per input byte. A stream that needs more fails with kTooLarge (decompression bombs).
  int64_t max_decoder_bytes = int64_t{4} << 30;
};

// A point cloud as read, with what cleaning did and what the file held.
struct LoadedCloud {
  PointCloud cloud;
  FileFormat format = FileFormat::kUnknown;
  CleaningReport cleaning;
  int64_t faces_in_file = 0;  // faces present (and ignored) in a mesh file
};

// Read a point cloud from bytes; `format` kUnknown sniffs it. Cleans (drops NaN/Inf, merges exact
// duplicates) and reports it. Errors: kParseError (malformed), kUnsupported, kTooLarge.
StatusOr<LoadedCloud> read_point_cloud(std::span<const uint8_t> bytes, FileFormat format = FileFormat::kUnknown,
                                       const ReadLimits& limits = {});
// Same from a file; the format from sniffing, then the extension. kNotFound / kIoError for the file.
StatusOr<LoadedCloud> read_point_cloud_file(const std::string& path, const ReadLimits& limits = {});

// Drop points with a non-finite coordinate, merge exact duplicates (keep the first); keeps normals
// and colours aligned. Deterministic.
CleaningReport clean_point_cloud(PointCloud& cloud);

// Read a polygon mesh (PLY with faces, OBJ, Draco; Draco quads restored through `added_edges`).
StatusOr<Mesh> read_mesh(std::span<const uint8_t> bytes, FileFormat format = FileFormat::kUnknown,
                         const ReadLimits& limits = {});
StatusOr<Mesh> read_mesh_file(const std::string& path, const ReadLimits& limits = {});

struct WriteOptions {
  bool binary = true;             // PLY: binary little endian (true) or ascii
  int draco_position_bits = 14;   // Draco quantization of positions; 0 = lossless (float64; clouds sequential)
  int draco_speed = 5;            // Draco encoder speed 0 (best) .. 10 (fastest)
  bool ply_float64 = true;        // PLY: float64 coordinates and normals (bit-exact round trip) or
                                  // float32 (what most tools, draco_encoder among them, read)
};

// Encode a mesh (quads kept: PLY/OBJ natively, Draco by `added_edges`) or a point cloud to bytes.
StatusOr<std::vector<uint8_t>> encode_mesh(const Mesh& mesh, FileFormat format, const WriteOptions& options = {});
StatusOr<std::vector<uint8_t>> encode_point_cloud(const PointCloud& cloud, FileFormat format,
                                                  const WriteOptions& options = {});
// Write to a file, format by `format` or (kUnknown) by extension. Written to a temporary name and
// renamed, so a reader never sees half a file.
Status write_mesh_file(const Mesh& mesh, const std::string& path, FileFormat format = FileFormat::kUnknown,
                       const WriteOptions& options = {});
Status write_point_cloud_file(const PointCloud& cloud, const std::string& path,
                              FileFormat format = FileFormat::kUnknown, const WriteOptions& options = {});

}  // namespace quadcloud

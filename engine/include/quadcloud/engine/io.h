// Geometry I/O: reading point clouds and meshes from untrusted bytes, writing meshes and clouds.
//
// Formats: PLY (ascii, binary little and big endian), Draco (.drc point clouds and meshes; a mesh
// gives its points), OBJ, XYZ/PTS text, and the scanners' formats (read only): LAS 1.0-1.4 (not
// LAZ), PCD, PTX and E57, whose several scans are merged with their poses. Every reader checks each
// size against the bytes left before allocating, and never hands untrusted PLY to Draco's own PLY
// reader.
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

enum class FileFormat { kUnknown, kPly, kDraco, kObj, kXyz, kLas, kPcd, kPtx, kE57 };

// "ply", "draco", "obj", "xyz", "las", "pcd", "ptx", "e57", "unknown"
std::string_view file_format_name(FileFormat format);

// Format from the first bytes ("ply" line, "DRACO", "LASF" or "ASTM-E57" magic, a PCD header's
// "# .PCD" or "VERSION" line, a PTX scan's numeric header lines); kUnknown otherwise (OBJ/XYZ/PTS are
// not sniffed). PTX needs its first ten lines or so in `head`: pass at least kSniffBytes.
FileFormat sniff_format(std::span<const uint8_t> head);
inline constexpr std::size_t kSniffBytes = 4096;
// Format from a path's extension (.ply, .drc, .obj, .xyz, .pts, .las, .laz, .pcd, .ptx, .e57);
// kUnknown otherwise. (.laz is kLas: its reader refuses compressed LAS with a message.)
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
  int scans = 1;               // scans merged into the cloud (PTX and E57 files may hold several)
  bool has_intensity = false;  // the file gave intensities (read, then dropped: the engine uses none)
};

// Read a point cloud from bytes; `format` kUnknown sniffs it. Cleans (drops NaN/Inf, merges exact
// duplicates) and reports it. Errors: kParseError (malformed), kUnsupported, kTooLarge.
StatusOr<LoadedCloud> read_point_cloud(std::span<const uint8_t> bytes, FileFormat format = FileFormat::kUnknown,
                                       const ReadLimits& limits = {});
// Same from a file; the format from sniffing, then the extension. kNotFound / kIoError for the file.
// A `.conf` path is a Stanford scan set (the Stanford 3D Scanning Repository's registration files):
// lines `bmesh FILE tx ty tz qx qy qz qw` name scans (FILE relative to the .conf) and their poses,
// each scan read, posed (p_world = R(q)^T p + t, the repository's convention; normals turned alike)
// and merged as by merge_clouds; `camera` and other lines are ignored.
StatusOr<LoadedCloud> read_point_cloud_file(const std::string& path, const ReadLimits& limits = {});

// Several clouds (scans of one object, already in one frame) as one: points concatenated in order,
// normals and colours kept only when every part has them, cleaned again so that points repeated
// across parts are merged; the cleaning report adds up the parts' and the merge's. `format` is the
// first part's, `scans` the sum.
LoadedCloud merge_clouds(std::vector<LoadedCloud>&& parts);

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

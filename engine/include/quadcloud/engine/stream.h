// Streaming ingest: a point cloud file read through a memory map in batches and reduced as it
// streams, so that a cloud larger than memory allows (100M points, 1.2 GB of PLY) meshes within a
// bounded footprint. What is kept: a voxel thinning of the cloud (of each voxel the first point in
// file order; the voxel edge the smallest power of two, from `min_cell` up, that keeps at most
// `max_points`), a uniform reservoir sample of every point for the metrics, and the exact bounding
// box. Binary and ascii PLY stream; the other formats are read whole (within `limits`) and then
// reduced the same way (libdraco decodes a whole bitstream at once).
#pragma once

#include <cstdint>
#include <functional>
#include <string>

#include "quadcloud/engine/io.h"
#include "quadcloud/engine/point_cloud.h"
#include "quadcloud/engine/quadrangulate.h"
#include "quadcloud/engine/status.h"

namespace quadcloud {

struct StreamOptions {
  int64_t max_points = 4'000'000;  // points kept, at most (8 at least: a voxel per octant about the origin)
  double min_cell = 0;             // smallest voxel edge, input units (0: 2^-16 of the first batch's extent)
  int64_t probes = 50'000;         // reservoir sample for the metrics
  uint64_t seed = 1;
  // For the formats read whole. A streamed PLY may declare any number of points (its size is
  // bounded by the file's); its faces are counted against max_faces.
  ReadLimits limits;
};

struct StreamedCloud {
  PointCloud cloud;      // the kept points (and normals when the file has them), in file order
  InputSummary summary;  // reservoir sample, bounding box and number of the points read
  FileFormat format = FileFormat::kUnknown;
  CleaningReport cleaning;  // points_in read, non_finite_dropped, duplicates_merged = finite points not
                            // kept (exact duplicates and the thinned), points_out kept
  int64_t faces_in_file = 0;
  double cell = 0;          // the voxel edge used (input units)
  bool has_colors = false;  // the file has colours (not kept)
};

// `progress(bytes_read, bytes_total)` is called now and then; a non-ok status from it stops the read
// and is returned (cancellation). Errors as read_point_cloud_file's.
StatusOr<StreamedCloud> stream_point_cloud_file(const std::string& path, const StreamOptions& options = {},
                                                const std::function<Status(int64_t, int64_t)>& progress = {});

// What a point cloud file holds, as `quadcloud info` reports it: the counts and the cleaning that
// read_point_cloud_file() would do (NaN/Inf dropped, exact duplicates counted), the bounding box of
// the finite points and the attributes. PLY, LAS, PCD, PTX and E57 are streamed through the file's
// memory map without holding the points (8 bytes a point of hashes; a second pass over the map only
// when two points hash alike, to compare them); the other formats (and .conf scan sets) are read
// whole and cleaned. Errors as read_point_cloud_file's.
struct CloudSummary {
  FileFormat format = FileFormat::kUnknown;
  int scans = 1;
  bool normals = false, colors = false, intensities = false;
  BoundingBox box;  // of the points left (empty when none)
  int64_t faces_in_file = 0;
  CleaningReport cleaning;
  bool streamed = false;  // read by the streamed pass
};
StatusOr<CloudSummary> summarize_point_cloud_file(const std::string& path, const ReadLimits& limits = {});

// The streaming policy of `quadcloud mesh --stream auto` and of the service: the points kept for
// this target (`max_kept` when positive, else 64 per target quad within 1M to 8M; 8M and a voxel of
// at least an eighth of the edge when `target_edge_length` is set), and a file is streamed when it
// holds more points than that (by estimate_point_count()).
StreamOptions stream_options_for(const QuadrangulateOptions& options, int64_t max_kept = 0);
bool should_stream(const std::string& path, const StreamOptions& options);

// Points a file holds, cheaply: a PLY's declared vertex count; otherwise its size over 12 bytes (a
// float32 point). kNotFound / kIoError when it cannot be opened.
StatusOr<int64_t> estimate_point_count(const std::string& path);

}  // namespace quadcloud

// Checks a Draco stream's header and declared sizes before libdraco decodes it.
//
// libdraco trusts the counts it reads (points, faces, attribute values) and sizes its buffers from
// them, so a few hostile bytes can ask it for gigabytes. This reads the header, the metadata and the
// first counts of the geometry the same way libdraco does, and refuses counts that exceed the limits
// or that the bytes left cannot possibly hold.
#pragma once

#include <cstdint>
#include <span>

#include "quadcloud/engine/io.h"
#include "quadcloud/engine/status.h"

namespace quadcloud::io {

struct DracoPreflight {
  bool is_mesh = false;        // a triangular mesh (else a point cloud)
  int version_major = 0;
  int version_minor = 0;
  int method = 0;              // point cloud: 0 sequential, 1 kd-tree; mesh: 0 sequential, 1 Edgebreaker
  int64_t points = -1;         // declared points (vertices for Edgebreaker), -1 if not read
  int64_t faces = -1;          // declared faces, -1 if not read
};

StatusOr<DracoPreflight> preflight_draco(std::span<const uint8_t> bytes, const ReadLimits& limits);

}  // namespace quadcloud::io

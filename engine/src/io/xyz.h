// XYZ / PTS text point clouds: one point per line.
//
// Columns by the first data line: 3 `x y z`; 4 `x y z intensity`; 6 or more (not 7)
// `x y z nx ny nz ...`; 7 `x y z intensity r g b` (Leica PTS, colours 0..255). Blank lines and lines
// starting with `#` or `//` are skipped, as are PTS count lines (a single integer; a PTS file may hold
// several sections, each after its count). A later line with fewer columns than the first is an error.
#pragma once

#include <cstdint>
#include <span>
#include <vector>

#include "io/geometry.h"
#include "quadcloud/engine/io.h"
#include "quadcloud/engine/status.h"

namespace quadcloud::io {

StatusOr<ParsedGeometry> read_xyz(std::span<const uint8_t> bytes, const ReadLimits& limits);

// `x y z [nx ny nz]` with %.17g (exact round trip); colours are not written.
std::vector<uint8_t> write_xyz_cloud(const PointCloud& cloud);

}  // namespace quadcloud::io

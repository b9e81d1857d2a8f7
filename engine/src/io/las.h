// LAS (ASPRS LIDAR data exchange format) 1.0-1.4 reading from untrusted bytes.
//
// Point data record formats 0-10, uncompressed; a record may be longer than its format (extra
// bytes are skipped). Positions are the records' integers times the header's scale plus its
// offset; colours (formats 2, 3, 5, 7, 8, 10) are read, scaled from 16 to 8 bits unless no value
// passes 255; intensities are read. LAZ (compressed LAS: bit 7 or 6 of the point format byte set)
// is refused with kUnsupported and a message saying to convert it. The header's point count and
// record length are checked against the bytes after the point data offset before anything is
// allocated.
#pragma once

#include <cstdint>
#include <span>

#include "io/point_sink.h"
#include "quadcloud/engine/io.h"
#include "quadcloud/engine/status.h"

namespace quadcloud::io {

// Hands the points to `sink` in batches. Errors: kParseError (malformed or truncated), kUnsupported
// (LAZ, an unknown point format or version), kTooLarge (more points than `limits.max_points`), or a
// sink's own status.
Status read_las(std::span<const uint8_t> bytes, const ReadLimits& limits, PointSink& sink);

}  // namespace quadcloud::io

// E57 (ASTM E2807, 3D imaging data exchange) reading from untrusted bytes.
//
// The physical layout: 1024-byte pages, each 1020 bytes of data and a CRC-32C of them (stored big
// endian), checked on every page read; the 48-byte header ('ASTM-E57', version 1, the XML section's
// place). The XML section (parsed with pugixml) gives the data3D scans: each one's pose (a unit
// quaternion w x y z and a translation; p_world = R p + t) and its points, a CompressedVector whose
// binary section holds data packets of bytestreams, one per prototype field, bit-packed as the
// standard's bitpack codec writes them: Integer and ScaledInteger fields in ceil(log2(max - min + 1))
// bits each (value = raw + minimum; times scale plus offset), Float fields as IEEE single or double.
// Read: cartesianX/Y/Z or sphericalRange/Azimuth/Elevation (radians), cartesianInvalidState and
// sphericalInvalidState (points not 0 are dropped), intensity (with isIntensityInvalid), colorRed/
// Green/Blue (with isColorInvalid; scaled to 0..255 by colorLimits or the field's range). Every scan's
// points are posed and merged. Other codecs, String fields and nested prototypes are kUnsupported.
// Memory: the XML, one 64 KiB packet, and bounded queues of decoded values per field.
#pragma once

#include <cstdint>
#include <span>

#include "io/point_sink.h"
#include "quadcloud/engine/io.h"
#include "quadcloud/engine/status.h"

namespace quadcloud::io {

// Errors: kParseError (malformed, bad checksum, truncated, counts the file cannot hold),
// kUnsupported (see above), kTooLarge (more points than `limits.max_points`), or the sink's status.
Status read_e57(std::span<const uint8_t> bytes, const ReadLimits& limits, PointSink& sink);

// CRC-32C (Castagnoli, reflected, init and final xor 0xFFFFFFFF) of `data`: 0xE3069283 for "123456789".
uint32_t crc32c(std::span<const uint8_t> data);

}  // namespace quadcloud::io

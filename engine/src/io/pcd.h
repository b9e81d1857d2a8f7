// PCD (the Point Cloud Library's format) v0.5-0.7 reading from untrusted bytes.
//
// DATA ascii, binary and binary_compressed (LZF, field-major after decompression). Fields x y z,
// normal_x normal_y normal_z, rgb or rgba (packed 0x00RRGGBB, as float or unsigned bits) and
// intensity are read, of any TYPE/SIZE (F 4/8, I and U 1/2/4/8); other fields, and COUNT > 1
// fields, are skipped. VIEWPOINT is not applied (as in PCL: it describes the sensor, the points are
// stored as they are). Organized clouds' NaN points come through (cleaning drops them). Every size
// is checked against the bytes left, and the decompressed size against the compressed one's bound,
// before anything is allocated.
#pragma once

#include <cstdint>
#include <span>
#include <vector>

#include "io/point_sink.h"
#include "quadcloud/engine/io.h"
#include "quadcloud/engine/status.h"

namespace quadcloud::io {

// Errors: kParseError, kUnsupported (other DATA kinds), kTooLarge (points or decompressed bytes over
// `limits`), or the sink's status.
Status read_pcd(std::span<const uint8_t> bytes, const ReadLimits& limits, PointSink& sink);

// LZF (liblzf's format) decompression of `in` into exactly `out.size()` bytes; false when the
// stream is malformed, refers before the start of the output, or does not fill `out` exactly.
bool lzf_decompress(std::span<const uint8_t> in, std::span<uint8_t> out);

}  // namespace quadcloud::io

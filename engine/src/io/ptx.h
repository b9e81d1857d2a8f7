// PTX (Leica's text export of gridded scans) reading from untrusted bytes.
//
// A file is one or more scans, each: a line with the column count, one with the row count, the
// scanner's position and its three axes (four lines of 3 numbers, not used: they repeat the
// matrix), a 4x4 matrix on four lines whose last line is the translation (a point p goes to
// [p 1] * M), then columns x rows lines `x y z intensity [r g b]`. Each scan's matrix is applied,
// so all scans land in one world frame. Points at exactly (0, 0, 0) are the grid's missing
// returns and are dropped. Every declared count is checked against the lines the file has before
// anything is read.
#pragma once

#include <cstdint>
#include <span>

#include "io/point_sink.h"
#include "quadcloud/engine/io.h"
#include "quadcloud/engine/status.h"

namespace quadcloud::io {

// Errors: kParseError (malformed, truncated, counts that the file does not hold), kTooLarge (more
// points in all scans than `limits.max_points`), or the sink's status.
Status read_ptx(std::span<const uint8_t> bytes, const ReadLimits& limits, PointSink& sink);

// True when `head` (the first bytes of a file) starts like a PTX scan: two positive integer lines,
// then four lines of 3 numbers and at least the first line of 4 numbers of the matrix.
bool looks_like_ptx(std::span<const uint8_t> head);

}  // namespace quadcloud::io

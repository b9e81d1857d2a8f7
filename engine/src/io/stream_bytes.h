// The reduction of stream_point_cloud_file() over bytes in memory (the streaming fuzzer's entry):
// the same readers, sink and report, without the file's map. `format` kUnknown sniffs the bytes.
#pragma once

#include <cstdint>
#include <span>

#include "quadcloud/engine/stream.h"

namespace quadcloud::io {

StatusOr<StreamedCloud> stream_point_cloud_bytes(std::span<const uint8_t> bytes, FileFormat format,
                                                 const StreamOptions& options);

}  // namespace quadcloud::io

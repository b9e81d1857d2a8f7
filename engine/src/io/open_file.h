// Opening an input file for reading, the same way for every reader (read whole or memory-mapped).
#pragma once

#include <cstddef>
#include <string>

#include "quadcloud/engine/status.h"

namespace quadcloud::io {

struct OpenFile {
  int fd = -1;           // the caller closes it
  std::size_t size = 0;  // bytes
};

// `path` opened read-only; kNotFound when it does not exist, kIoError (stage `stage`) when it cannot
// be opened or is not a regular file (a directory, a pipe).
StatusOr<OpenFile> open_regular_file(const std::string& path, const char* stage);

}  // namespace quadcloud::io

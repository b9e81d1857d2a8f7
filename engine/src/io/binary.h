// Little-endian loads from untrusted bytes, for the binary readers (LAS, PCD, E57). Each load reads
// at an offset the caller has checked against the span's size.
#pragma once

#include <cstdint>
#include <cstring>
#include <span>

namespace quadcloud::io {

template <typename T>
inline T load_le(const uint8_t* p) {
  T v;
  std::memcpy(&v, p, sizeof(T));  // the hosts we build for are little endian
  return v;
}

// True when [offset, offset + length) lies inside a buffer of `size` bytes (no overflow).
inline bool in_bounds(uint64_t offset, uint64_t length, uint64_t size) {
  return offset <= size && length <= size - offset;
}

}  // namespace quadcloud::io

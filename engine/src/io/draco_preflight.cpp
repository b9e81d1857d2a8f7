#include "io/draco_preflight.h"

#include <cstring>
#include <string>

namespace quadcloud::io {
namespace {

constexpr const char* kStage = "read_draco";
constexpr int kMaxMetadataDepth = 32;
// However well a stream compresses, it declares at most this many points or faces per byte, plus
// kCountAllowance (a kd-tree of identical points reaches ~10^4 per byte: such bombs are refused).
constexpr int64_t kCountsPerByte = 64;
constexpr int64_t kCountAllowance = 1 << 17;

Status parse_error(const std::string& message) { return Status(StatusCode::kParseError, kStage, message); }

// A bounds-checked little-endian cursor, decoding the way libdraco's DecoderBuffer does.
class Cursor {
 public:
  explicit Cursor(std::span<const uint8_t> bytes) : bytes_(bytes) {}
  std::size_t remaining() const { return bytes_.size() - pos_; }

  bool u8(uint32_t* out) {
    if (remaining() < 1) return false;
    *out = bytes_[pos_++];
    return true;
  }
  bool u32(uint32_t* out) {
    if (remaining() < 4) return false;
    const uint8_t* p = bytes_.data() + pos_;
    *out = uint32_t{p[0]} | uint32_t{p[1]} << 8 | uint32_t{p[2]} << 16 | uint32_t{p[3]} << 24;
    pos_ += 4;
    return true;
  }
  // LEB128 as in draco/core/varint_decoding.h: at most 5 bytes for 32 bits.
  bool varint(uint32_t* out) {
    uint64_t value = 0;
    for (int i = 0; i < 5; ++i) {
      uint32_t byte = 0;
      if (!u8(&byte)) return false;
      value |= static_cast<uint64_t>(byte & 0x7f) << (7 * i);
      if ((byte & 0x80) == 0) {
        if (value > 0xffffffffULL) return false;
        *out = static_cast<uint32_t>(value);
        return true;
      }
    }
    return false;
  }
  bool skip(std::size_t n) {
    if (remaining() < n) return false;
    pos_ += n;
    return true;
  }

 private:
  std::span<const uint8_t> bytes_;
  std::size_t pos_ = 0;
};

// One metadata block: entries (key, value) and named sub-blocks, nested at most kMaxMetadataDepth.
bool skip_metadata(Cursor& c, int depth) {
  if (depth > kMaxMetadataDepth) return false;
  uint32_t entries = 0;
  if (!c.varint(&entries) || entries > c.remaining()) return false;
  for (uint32_t e = 0; e < entries; ++e) {
    uint32_t key = 0, value = 0;
    if (!c.u8(&key) || !c.skip(key) || !c.u8(&value) || !c.skip(value)) return false;
  }
  uint32_t subs = 0;
  if (!c.varint(&subs) || subs > c.remaining()) return false;
  for (uint32_t s = 0; s < subs; ++s) {
    uint32_t name = 0;
    if (!c.u8(&name) || !c.skip(name) || !skip_metadata(c, depth + 1)) return false;
  }
  return true;
}

// The geometry metadata: per-attribute blocks, then the geometry's own block.
bool skip_geometry_metadata(Cursor& c) {
  uint32_t attributes = 0;
  if (!c.varint(&attributes) || attributes > c.remaining()) return false;
  for (uint32_t a = 0; a < attributes; ++a) {
    uint32_t unique_id = 0;
    if (!c.varint(&unique_id) || !skip_metadata(c, 0)) return false;
  }
  return skip_metadata(c, 0);
}

Status check_count(const char* what, int64_t count, int64_t limit, std::size_t bytes_left) {
  if (count > limit) {
    return Status(StatusCode::kTooLarge, kStage, "the Draco stream declares " + std::to_string(count) + " " + what +
                                                     ", more than the limit of " + std::to_string(limit));
  }
  if (count > kCountAllowance + kCountsPerByte * static_cast<int64_t>(bytes_left)) {
    return parse_error("the Draco stream declares " + std::to_string(count) + " " + what + " in " +
                       std::to_string(bytes_left) + " bytes, more than any encoding holds");
  }
  return Status::ok();
}

}  // namespace

StatusOr<DracoPreflight> preflight_draco(std::span<const uint8_t> bytes, const ReadLimits& limits) {
  if (bytes.size() < 5 || std::memcmp(bytes.data(), "DRACO", 5) != 0) return parse_error("not a Draco stream (no DRACO magic)");
  if (bytes.size() < 11) return parse_error("the Draco header is truncated");
  DracoPreflight out;
  out.version_major = bytes[5];
  out.version_minor = bytes[6];
  const int type = bytes[7];
  out.method = bytes[8];
  const uint32_t flags = bytes[9] | (bytes[10] << 8);
  if (type != 0 && type != 1) {
    return Status(StatusCode::kUnsupported, kStage, "Draco geometry type " + std::to_string(type) + " (only point clouds and meshes)");
  }
  out.is_mesh = type == 1;
  const int max_minor = out.is_mesh ? 2 : 3;
  if (out.version_major < 1 || out.version_major > 2 || (out.version_major == 2 && out.version_minor > max_minor)) {
    return Status(StatusCode::kUnsupported, kStage, "Draco bitstream version " + std::to_string(out.version_major) + "." +
                                                        std::to_string(out.version_minor) + " (this build reads up to 2." +
                                                        std::to_string(max_minor) + ")");
  }
  if (out.method != 0 && out.method != 1) {
    return Status(StatusCode::kUnsupported, kStage, "Draco encoding method " + std::to_string(out.method));
  }
  const int version = out.version_major * 256 + out.version_minor;
  auto at_least = [&](int major, int minor) { return version >= major * 256 + minor; };
  Cursor c(bytes.subspan(11));
  const Status truncated = parse_error("the Draco stream is truncated or malformed");
  if (at_least(1, 3) && (flags & 0x8000) && !skip_geometry_metadata(c)) return parse_error("the Draco metadata is malformed or truncated");
  // 32-bit counts before 2.0 (2.2 for sequential meshes), LEB128 varints after.
  auto count = [&](bool fixed, uint32_t* v) { return fixed ? c.u32(v) : c.varint(v); };
  if (!out.is_mesh) {
    uint32_t points = 0;
    if (!c.u32(&points)) return truncated;
    if (points > 0x7fffffffu) return parse_error("the Draco stream declares a negative number of points");
    out.points = points;
    QC_RETURN_IF_ERROR(check_count("points", out.points, limits.max_points, c.remaining()));
    return out;
  }
  uint32_t faces = 0, points = 0;
  if (out.method == 0) {
    if (!count(!at_least(2, 2), &faces) || !count(!at_least(2, 2), &points)) return truncated;
  } else {
    uint32_t traversal = 0, new_vertices = 0;
    if (!c.u8(&traversal)) return truncated;
    if (!at_least(2, 2) && !count(!at_least(2, 0), &new_vertices)) return truncated;
    if (!count(!at_least(2, 0), &points) || !count(!at_least(2, 0), &faces)) return truncated;
  }
  out.points = points;
  out.faces = faces;
  QC_RETURN_IF_ERROR(check_count("faces", out.faces, limits.max_faces, c.remaining()));
  QC_RETURN_IF_ERROR(check_count("points", out.points, limits.max_points, c.remaining()));
  return out;
}

}  // namespace quadcloud::io

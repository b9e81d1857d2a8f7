#include "io/las.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <string>
#include <vector>

#include "io/binary.h"

namespace quadcloud::io {
namespace {

constexpr const char* kStage = "read_las";
constexpr std::size_t kBatch = 65536;

// Where a point format keeps its fields (byte offsets in a record; -1: absent).
struct PointLayout {
  int min_length;
  int rgb;
};

bool layout_for(int format, PointLayout* layout) {
  // Record lengths and RGB offsets of formats 0-10 (LAS 1.4 R15, tables 7-17).
  static constexpr PointLayout kLayouts[] = {
      {20, -1}, {28, -1}, {26, 20}, {34, 28}, {57, -1}, {63, 28},
      {30, -1}, {36, 30}, {38, 30}, {59, -1}, {67, 30},
  };
  if (format < 0 || format > 10) return false;
  *layout = kLayouts[format];
  return true;
}

Status parse_error(const std::string& message) { return Status(StatusCode::kParseError, kStage, message); }

}  // namespace

Status read_las(std::span<const uint8_t> bytes, const ReadLimits& limits, PointSink& sink) {
  const uint8_t* d = bytes.data();
  const uint64_t size = bytes.size();
  if (size < 4 || std::memcmp(d, "LASF", 4) != 0) return parse_error("not a LAS file (no 'LASF' signature)");
  if (size < 227) return parse_error("truncated LAS header: " + std::to_string(size) + " bytes, at least 227 needed");
  const int major = d[24], minor = d[25];
  if (major != 1 || minor > 4) {
    return Status(StatusCode::kUnsupported, kStage,
                  "LAS version " + std::to_string(major) + "." + std::to_string(minor) + " (1.0 to 1.4 are read)");
  }
  const uint16_t header_size = load_le<uint16_t>(d + 94);
  const uint32_t point_offset = load_le<uint32_t>(d + 96);
  const uint8_t format_byte = d[104];
  const uint16_t record_length = load_le<uint16_t>(d + 105);
  if (format_byte & 0xC0) {
    return Status(StatusCode::kUnsupported, kStage,
                  "this is LAZ (compressed LAS), which is not read: convert it to LAS first, e.g. with "
                  "`laszip -i in.laz -o out.las` or `pdal translate in.laz out.las`");
  }
  PointLayout layout{};
  if (!layout_for(format_byte, &layout)) {
    return Status(StatusCode::kUnsupported, kStage, "LAS point data format " + std::to_string(format_byte) + " (0 to 10 are read)");
  }
  if (header_size < 227 || header_size > size) {
    return parse_error("LAS header size " + std::to_string(header_size) + " is outside 227.." + std::to_string(size));
  }
  if (point_offset < header_size) {
    return parse_error("LAS point data offset " + std::to_string(point_offset) + " is inside the " +
                       std::to_string(header_size) + "-byte header");
  }
  if (record_length < layout.min_length) {
    return parse_error("LAS point format " + std::to_string(format_byte) + " needs records of at least " +
                       std::to_string(layout.min_length) + " bytes, the header says " + std::to_string(record_length));
  }
  uint64_t count = load_le<uint32_t>(d + 107);
  if (minor >= 4 && header_size >= 375) {
    const uint64_t count64 = load_le<uint64_t>(d + 247);
    if (count64 != 0 || count == 0) count = count64;
  }
  const double scale[3] = {load_le<double>(d + 131), load_le<double>(d + 139), load_le<double>(d + 147)};
  const double offset[3] = {load_le<double>(d + 155), load_le<double>(d + 163), load_le<double>(d + 171)};
  for (int a = 0; a < 3; ++a) {
    if (!std::isfinite(scale[a]) || scale[a] == 0.0 || !std::isfinite(offset[a])) {
      return parse_error("LAS scale or offset of axis " + std::to_string(a) + " is zero or not finite");
    }
  }
  if (count > static_cast<uint64_t>(limits.max_points)) {
    return Status(StatusCode::kTooLarge, kStage,
                  "the LAS header declares " + std::to_string(count) + " points, over the limit of " +
                      std::to_string(limits.max_points));
  }
  const uint64_t available = point_offset <= size ? size - point_offset : 0;
  if (point_offset > size || count > available / record_length) {
    return parse_error("the LAS header declares " + std::to_string(count) + " points of " + std::to_string(record_length) +
                       " bytes at offset " + std::to_string(point_offset) + ", but the file has " +
                       std::to_string(available) + " bytes there");
  }
  const uint8_t* records = d + point_offset;
  const bool has_rgb = layout.rgb >= 0;
  // 16-bit colours as the specification asks, unless every value fits in 8 bits (some writers).
  int color_shift = 0;
  if (has_rgb) {
    for (uint64_t i = 0; i < count && color_shift == 0; ++i) {
      const uint8_t* r = records + i * record_length + layout.rgb;
      if (std::max({load_le<uint16_t>(r), load_le<uint16_t>(r + 2), load_le<uint16_t>(r + 4)}) > 255) color_shift = 8;
    }
  }
  CloudHeader header;
  header.declared_points = static_cast<int64_t>(count);
  header.has_colors = has_rgb;
  header.has_intensity = true;
  QC_RETURN_IF_ERROR(sink.begin(header));
  std::vector<Vec3> positions;
  std::vector<std::array<uint8_t, 3>> colors;
  std::vector<float> intensities;
  for (uint64_t start = 0; start < count; start += kBatch) {
    const uint64_t n = std::min<uint64_t>(kBatch, count - start);
    positions.resize(n);
    intensities.resize(n);
    if (has_rgb) colors.resize(n);
    for (uint64_t k = 0; k < n; ++k) {
      const uint8_t* r = records + (start + k) * record_length;
      positions[k] = Vec3(load_le<int32_t>(r) * scale[0] + offset[0], load_le<int32_t>(r + 4) * scale[1] + offset[1],
                          load_le<int32_t>(r + 8) * scale[2] + offset[2]);
      intensities[k] = static_cast<float>(load_le<uint16_t>(r + 12));
      if (has_rgb) {
        const uint8_t* c = r + layout.rgb;
        for (int a = 0; a < 3; ++a) colors[k][a] = static_cast<uint8_t>(load_le<uint16_t>(c + 2 * a) >> color_shift);
      }
    }
    PointBatch batch;
    batch.positions = positions;
    batch.intensities = intensities;
    if (has_rgb) batch.colors = colors;
    QC_RETURN_IF_ERROR(sink.add(batch));
  }
  return Status::ok();
}

}  // namespace quadcloud::io

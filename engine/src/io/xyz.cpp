#include "io/xyz.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>
#include <string_view>

#include "io/text.h"

namespace quadcloud::io {
namespace {

constexpr const char* kStage = "read_xyz";
constexpr int kMaxColumns = 16;

enum class Layout { kPositions, kIntensity, kNormals, kPts };

Layout layout_for(int columns) {
  if (columns == 4) return Layout::kIntensity;
  if (columns == 7) return Layout::kPts;
  if (columns >= 6) return Layout::kNormals;
  return Layout::kPositions;
}

int columns_needed(Layout layout) {
  switch (layout) {
    case Layout::kPositions: return 3;
    case Layout::kIntensity: return 4;
    case Layout::kNormals: return 6;
    case Layout::kPts: return 7;
  }
  return 3;
}

bool is_count_line(std::string_view line) {
  Tokens tokens(line);
  std::string_view first, second;
  if (!tokens.next(&first) || tokens.next(&second)) return false;
  return std::all_of(first.begin(), first.end(), [](char c) { return c >= '0' && c <= '9'; });
}

}  // namespace

StatusOr<ParsedGeometry> read_xyz(std::span<const uint8_t> bytes, const ReadLimits& limits) {
  const std::string_view text(reinterpret_cast<const char*>(bytes.data()), bytes.size());
  if (text.find('\0') != std::string_view::npos) {
    return Status(StatusCode::kParseError, kStage, "not a text XYZ file (it holds NUL bytes)");
  }
  ParsedGeometry out;
  bool have_layout = false;
  Layout layout = Layout::kPositions;
  LineReader lines(text);
  std::string_view line;
  while (lines.next(&line)) {
    Tokens tokens(line);
    std::string_view token;
    if (!Tokens(line).next(&token) || token[0] == '#' || token.substr(0, 2) == "//") continue;
    if (is_count_line(line)) continue;  // a PTS section's point count (a file may hold several sections)
    double values[kMaxColumns];
    int n = 0;
    while (n < kMaxColumns && tokens.next(&token)) {
      if (!parse_double(token, &values[n])) {
        return Status(StatusCode::kParseError, kStage, "line " + std::to_string(lines.number()) + ": bad number '" +
                                                           std::string(token.substr(0, 40)) + "'");
      }
      ++n;
    }
    if (!have_layout) {
      if (n < 3) {
        return Status(StatusCode::kParseError, kStage,
                      "line " + std::to_string(lines.number()) + ": a point needs x y z, found " + std::to_string(n) + " values");
      }
      layout = layout_for(n);
      have_layout = true;
    }
    if (n < columns_needed(layout)) {
      return Status(StatusCode::kParseError, kStage, "line " + std::to_string(lines.number()) + ": " + std::to_string(n) +
                                                         " values, the first point had " + std::to_string(columns_needed(layout)));
    }
    if (static_cast<int64_t>(out.cloud.positions.size()) >= limits.max_points) {
      return Status(StatusCode::kTooLarge, kStage, "more points than the limit of " + std::to_string(limits.max_points));
    }
    out.cloud.positions.emplace_back(values[0], values[1], values[2]);
    if (layout == Layout::kNormals) out.cloud.normals.emplace_back(values[3], values[4], values[5]);
    if (layout == Layout::kPts) {
      std::array<uint8_t, 3> c;
      for (int a = 0; a < 3; ++a) {
        const double v = std::isfinite(values[4 + a]) ? values[4 + a] : 0.0;
        c[a] = static_cast<uint8_t>(std::clamp(std::lround(v), 0L, 255L));
      }
      out.cloud.colors.push_back(c);
    }
  }
  out.has_intensity = layout == Layout::kIntensity || layout == Layout::kPts;
  return out;
}

std::vector<uint8_t> write_xyz_cloud(const PointCloud& cloud) {
  std::vector<uint8_t> out;
  const bool normals = cloud.has_normals();
  char buffer[160];
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    const Vec3& p = cloud.positions[i];
    int len = 0;
    if (normals) {
      const Vec3& n = cloud.normals[i];
      len = std::snprintf(buffer, sizeof(buffer), "%.17g %.17g %.17g %.17g %.17g %.17g\n", p.x(), p.y(), p.z(), n.x(),
                          n.y(), n.z());
    } else {
      len = std::snprintf(buffer, sizeof(buffer), "%.17g %.17g %.17g\n", p.x(), p.y(), p.z());
    }
    out.insert(out.end(), buffer, buffer + len);
  }
  return out;
}

}  // namespace quadcloud::io

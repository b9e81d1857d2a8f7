#include "io/obj.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <string>
#include <string_view>

#include "io/text.h"

namespace quadcloud::io {
namespace {

constexpr const char* kStage = "read_obj";

Status line_error(int64_t line, const std::string& message) {
  return Status(StatusCode::kParseError, kStage, "line " + std::to_string(line) + ": " + message);
}

void append_text(std::vector<uint8_t>& out, std::string_view s) { out.insert(out.end(), s.begin(), s.end()); }

void append_numbers(std::vector<uint8_t>& out, const char* prefix, const double* v, int n) {
  append_text(out, prefix);
  char buffer[40];
  for (int i = 0; i < n; ++i) {
    const int len = std::snprintf(buffer, sizeof(buffer), i + 1 < n ? "%.17g " : "%.17g\n", v[i]);
    out.insert(out.end(), buffer, buffer + len);
  }
}

// The vertex index of a face corner token ("7", "7/2", "7//3", "-1/2/3"), resolved to 0-based.
bool parse_corner(std::string_view token, int64_t vertices_so_far, int64_t* index) {
  const std::size_t slash = token.find('/');
  if (slash != std::string_view::npos) token = token.substr(0, slash);
  int64_t value = 0;
  const auto [ptr, ec] = std::from_chars(token.data(), token.data() + token.size(), value);
  if (ec != std::errc() || ptr != token.data() + token.size() || value == 0) return false;
  *index = value > 0 ? value - 1 : vertices_so_far + value;
  return true;
}

}  // namespace

StatusOr<ParsedGeometry> read_obj(std::span<const uint8_t> bytes, const ReadLimits& limits, bool keep_faces) {
  const std::string_view text(reinterpret_cast<const char*>(bytes.data()), bytes.size());
  if (text.find('\0') != std::string_view::npos) {
    return Status(StatusCode::kParseError, kStage, "not a text OBJ file (it holds NUL bytes)");
  }
  ParsedGeometry out;
  std::vector<Vec3> normals;
  std::vector<std::array<uint8_t, 3>> colors;
  bool all_colored = true;
  std::vector<int32_t> corners;
  LineReader lines(text);
  std::string_view line;
  while (lines.next(&line)) {
    Tokens tokens(line);
    std::string_view key;
    if (!tokens.next(&key) || key[0] == '#') continue;
    if (key == "v" || key == "vn") {
      double values[7];
      int n = 0;
      std::string_view token;
      while (n < 7 && tokens.next(&token)) {
        if (!parse_double(token, &values[n])) return line_error(lines.number(), "bad number '" + std::string(token.substr(0, 40)) + "'");
        ++n;
      }
      if (n < 3) return line_error(lines.number(), "'" + std::string(key) + "' needs 3 coordinates");
      if (key == "vn") {
        normals.emplace_back(values[0], values[1], values[2]);
        continue;
      }
      if (static_cast<int64_t>(out.cloud.positions.size()) >= limits.max_points) {
        return Status(StatusCode::kTooLarge, kStage, "more vertices than the limit of " + std::to_string(limits.max_points));
      }
      out.cloud.positions.emplace_back(values[0], values[1], values[2]);
      if (n >= 6 && all_colored) {
        std::array<uint8_t, 3> c;
        for (int a = 0; a < 3; ++a) {
          const double v = std::isfinite(values[3 + a]) ? values[3 + a] : 0.0;
          c[a] = static_cast<uint8_t>(std::clamp(std::lround(v * 255.0), 0L, 255L));
        }
        colors.push_back(c);
      } else {
        all_colored = false;
      }
    } else if (key == "f") {
      corners.clear();
      std::string_view token;
      const int64_t so_far = static_cast<int64_t>(out.cloud.positions.size());
      while (tokens.next(&token)) {
        int64_t index = 0;
        if (!parse_corner(token, so_far, &index)) {
          return line_error(lines.number(), "bad face corner '" + std::string(token.substr(0, 40)) + "'");
        }
        if (index < 0 || index >= std::numeric_limits<int32_t>::max()) {
          return line_error(lines.number(), "face index '" + std::string(token.substr(0, 40)) + "' out of range");
        }
        corners.push_back(static_cast<int32_t>(index));
      }
      if (corners.size() < 3) return line_error(lines.number(), "a face needs at least 3 corners");
      if (++out.faces_in_file > limits.max_faces) {
        return Status(StatusCode::kTooLarge, kStage, "more faces than the limit of " + std::to_string(limits.max_faces));
      }
      // Forward references are checked once all vertices are known, so faces are kept until then.
      if (out.face_indices.size() + corners.size() > static_cast<std::size_t>(std::numeric_limits<int32_t>::max())) {
        return Status(StatusCode::kTooLarge, kStage, "more than 2^31 face corners");
      }
      out.face_indices.insert(out.face_indices.end(), corners.begin(), corners.end());
      out.face_offsets.push_back(static_cast<int32_t>(out.face_indices.size()));
    }
    // vt, vp, o, g, s, usemtl, mtllib, l, p and the rest carry nothing we use.
  }
  const int64_t n = static_cast<int64_t>(out.cloud.positions.size());
  for (int32_t index : out.face_indices) {
    if (index >= n) {
      return Status(StatusCode::kParseError, kStage,
                    "a face uses vertex " + std::to_string(index + 1) + " of " + std::to_string(n));
    }
  }
  if (all_colored && !colors.empty()) out.cloud.colors = std::move(colors);
  if (static_cast<int64_t>(normals.size()) == n && n > 0) out.cloud.normals = std::move(normals);
  if (!keep_faces) {
    out.face_offsets.assign(1, 0);
    out.face_indices = {};
  }
  return out;
}

std::vector<uint8_t> write_obj_cloud(const PointCloud& cloud) {
  constexpr std::string_view kHeader = "# written by quadcloud\n";
  std::vector<uint8_t> out(kHeader.begin(), kHeader.end());
  out.reserve(64 + cloud.size() * 64);
  const bool colors = cloud.has_colors();
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    double v[6] = {cloud.positions[i].x(), cloud.positions[i].y(), cloud.positions[i].z(), 0, 0, 0};
    if (colors) {
      for (int a = 0; a < 3; ++a) v[3 + a] = cloud.colors[i][a] / 255.0;
    }
    append_numbers(out, "v ", v, colors ? 6 : 3);
  }
  if (cloud.has_normals()) {
    for (const Vec3& n : cloud.normals) append_numbers(out, "vn ", n.data(), 3);
  }
  return out;
}

StatusOr<std::vector<uint8_t>> write_obj_mesh(const Mesh& mesh) {
  QC_RETURN_IF_ERROR(validate_mesh(mesh, "write_obj"));
  constexpr std::string_view kHeader = "# written by quadcloud\n";
  std::vector<uint8_t> out(kHeader.begin(), kHeader.end());
  out.reserve(64 + mesh.vertex_count() * 64 + mesh.face_indices.size() * 8);
  for (const Vec3& v : mesh.vertices) append_numbers(out, "v ", v.data(), 3);
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    out.push_back('f');
    for (int32_t v : mesh.face(f)) {
      out.push_back(' ');
      append_text(out, std::to_string(v + 1));
    }
    out.push_back('\n');
  }
  return out;
}

}  // namespace quadcloud::io

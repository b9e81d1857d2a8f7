#include "field_debug.h"

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <system_error>

#include "quadcloud/engine/io.h"

namespace quadcloud {
namespace {

Status open_file(const std::filesystem::path& path, std::ofstream& out) {
  out.open(path, std::ios::out | std::ios::trunc);
  if (!out) return Status(StatusCode::kIoError, "field_debug", "cannot write " + path.string());
  out.precision(9);
  return Status::ok();
}

Status finish(std::ofstream& out, const std::filesystem::path& path) {
  out.close();
  if (!out) return Status(StatusCode::kIoError, "field_debug", "write failed: " + path.string());
  return Status::ok();
}

// Through io/: a PLY point cloud with normals and colours.
Status write_points(const std::filesystem::path& path, const PointCloud& cloud, const FieldResult& r) {
  PointCloud out;
  out.positions = cloud.positions;
  out.normals = r.normals;
  out.colors.resize(cloud.size());
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    const double a = r.graph.active(i) ? r.field.alignment_weight[i] : 0.0;
    const auto red = static_cast<uint8_t>(r.graph.active(i) ? 160 + 95 * a : 40);
    const auto other = static_cast<uint8_t>(r.graph.active(i) ? 160 * (1 - a) : 40);
    out.colors[i] = {red, other, other};
  }
  return write_point_cloud_file(out, path.string(), FileFormat::kPly);
}

// Line segments (PLY edge elements, which io/ does not write), hand-written.
Status write_crosses(const std::filesystem::path& path, const PointCloud& cloud, const FieldResult& r,
                     const FieldDebugOptions& options) {
  std::ofstream out;
  QC_RETURN_IF_ERROR(open_file(path, out));
  const std::size_t n = cloud.size();
  const int64_t stride = std::max<int64_t>(1, (r.points_used + options.max_crosses - 1) / std::max<int64_t>(options.max_crosses, 1));
  std::vector<std::size_t> chosen;
  int64_t seen = 0;
  for (std::size_t i = 0; i < n; ++i) {
    if (r.graph.active(i) && seen++ % stride == 0) chosen.push_back(i);
  }
  out << "ply\nformat ascii 1.0\ncomment quadcloud field: cross field, d1 red, n x d1 green\n"
      << "element vertex " << 4 * chosen.size() << "\nproperty float x\nproperty float y\nproperty float z\n"
      << "property uchar red\nproperty uchar green\nproperty uchar blue\n"
      << "element edge " << 2 * chosen.size() << "\nproperty int vertex1\nproperty int vertex2\n"
      << "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n";
  for (std::size_t i : chosen) {
    const Vec3& p = cloud.positions[i];
    const double len = options.cross_size * r.spacing[i];
    const Vec3 a = r.d1[i] * len, b = r.normals[i].cross(r.d1[i]) * len;
    const Vec3 ends[4] = {p - a, p + a, p - b, p + b};
    for (int e = 0; e < 4; ++e) {
      out << ends[e].x() << ' ' << ends[e].y() << ' ' << ends[e].z() << (e < 2 ? " 255 0 0\n" : " 0 200 0\n");
    }
  }
  for (std::size_t c = 0; c < chosen.size(); ++c) {
    out << 4 * c << ' ' << 4 * c + 1 << " 255 0 0\n" << 4 * c + 2 << ' ' << 4 * c + 3 << " 0 200 0\n";
  }
  return finish(out, path);
}

// Through io/: a PLY point cloud coloured by index.
Status write_singularities(const std::filesystem::path& path, const FieldResult& r) {
  PointCloud out;
  for (const Singularity& x : r.singularities.singularities) {
    out.positions.push_back(x.position);
    out.colors.push_back(x.index_quarters == 1    ? std::array<uint8_t, 3>{255, 0, 0}
                         : x.index_quarters == -1 ? std::array<uint8_t, 3>{0, 0, 255}
                                                  : std::array<uint8_t, 3>{0, 200, 0});
  }
  return write_point_cloud_file(out, path.string(), FileFormat::kPly);
}

}  // namespace

Status write_field_debug(const std::string& directory, const PointCloud& cloud, const FieldResult& result,
                         const FieldDebugOptions& options) {
  if (result.normals.size() != cloud.size() || result.d1.size() != cloud.size()) {
    return Status(StatusCode::kInvalidArgument, "field_debug", "the result is not of this cloud");
  }
  std::error_code ec;
  const std::filesystem::path dir(directory);
  std::filesystem::create_directories(dir, ec);
  if (ec) return Status(StatusCode::kIoError, "field_debug", "cannot create " + directory + ": " + ec.message());
  QC_RETURN_IF_ERROR(write_points(dir / "field_points.ply", cloud, result));
  QC_RETURN_IF_ERROR(write_crosses(dir / "field_cross.ply", cloud, result, options));
  return write_singularities(dir / "field_singularities.ply", result);
}

}  // namespace quadcloud

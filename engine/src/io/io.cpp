// The I/O facade: format sniffing and dispatch, cleaning on load, files written atomically.
#include "quadcloud/engine/io.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <exception>
#include <new>
#include <numeric>
#include <string>

#include "io/draco.h"
#include "io/e57.h"
#include "io/geometry.h"
#include "io/las.h"
#include "io/obj.h"
#include "io/open_file.h"
#include "io/text.h"
#include "io/pcd.h"
#include "io/ply.h"
#include "io/point_sink.h"
#include "io/ptx.h"
#include "io/xyz.h"

namespace quadcloud {
namespace io {

Status validate_mesh(const Mesh& mesh, const std::string& stage) {
  if (mesh.face_offsets.empty() || mesh.face_offsets.front() != 0 ||
      static_cast<std::size_t>(mesh.face_offsets.back()) != mesh.face_indices.size()) {
    return Status(StatusCode::kInvalidArgument, stage, "mesh face offsets do not match its indices");
  }
  const int64_t n = static_cast<int64_t>(mesh.vertices.size());
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    if (mesh.face_offsets[f + 1] - mesh.face_offsets[f] < 3) {
      return Status(StatusCode::kInvalidArgument, stage, "face " + std::to_string(f) + " has fewer than 3 corners");
    }
  }
  for (int32_t v : mesh.face_indices) {
    if (v < 0 || v >= n) return Status(StatusCode::kInvalidArgument, stage, "a face index is out of range");
  }
  return Status::ok();
}

Mesh to_mesh(ParsedGeometry&& geometry) {
  Mesh mesh;
  mesh.vertices = std::move(geometry.cloud.positions);
  mesh.face_offsets = std::move(geometry.face_offsets);
  mesh.face_indices = std::move(geometry.face_indices);
  if (mesh.face_offsets.empty()) mesh.face_offsets.assign(1, 0);
  return mesh;
}

StatusOr<OpenFile> open_regular_file(const std::string& path, const char* stage) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) {
    const int err = errno;
    return Status(err == ENOENT ? StatusCode::kNotFound : StatusCode::kIoError, stage,
                  "cannot open " + path + ": " + std::strerror(err));
  }
  struct stat st {};
  if (::fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
    ::close(fd);
    return Status(StatusCode::kIoError, stage, path + " is not a regular file");
  }
  return OpenFile{fd, static_cast<std::size_t>(st.st_size)};
}

}  // namespace io

namespace {

using io::ends_with_nocase;

constexpr const char* kStage = "io";

std::span<const uint8_t> head_of(std::span<const uint8_t> bytes) {
  return bytes.subspan(0, std::min(bytes.size(), kSniffBytes));
}

// A streaming reader's points through a CollectingSink, as the other readers' ParsedGeometry.
StatusOr<io::ParsedGeometry> collect(std::span<const uint8_t> bytes, const ReadLimits& limits,
                                     Status (*reader)(std::span<const uint8_t>, const ReadLimits&, io::PointSink&)) {
  io::CollectingSink sink;
  QC_RETURN_IF_ERROR(reader(bytes, limits, sink));
  const io::CloudHeader header = sink.header();
  const int64_t with_intensity = sink.points_with_intensity();
  io::ParsedGeometry geometry = sink.take();
  geometry.scans = header.scans;
  geometry.has_intensity = with_intensity > 0 && with_intensity == static_cast<int64_t>(geometry.cloud.size());
  return geometry;
}

StatusOr<io::ParsedGeometry> parse(std::span<const uint8_t> bytes, FileFormat format, const ReadLimits& limits,
                                   bool keep_faces) {
  if (format == FileFormat::kUnknown) format = sniff_format(head_of(bytes));
  switch (format) {
    case FileFormat::kPly: return io::read_ply(bytes, limits, keep_faces);
    case FileFormat::kDraco: return io::read_draco(bytes, limits, keep_faces);
    case FileFormat::kObj: return io::read_obj(bytes, limits, keep_faces);
    case FileFormat::kXyz: return io::read_xyz(bytes, limits);
    case FileFormat::kLas: return collect(bytes, limits, io::read_las);
    case FileFormat::kPcd: return collect(bytes, limits, io::read_pcd);
    case FileFormat::kPtx: return collect(bytes, limits, io::read_ptx);
    case FileFormat::kE57: return collect(bytes, limits, io::read_e57);
    case FileFormat::kUnknown: break;
  }
  if (bytes.empty()) return Status(StatusCode::kParseError, kStage, "the input is empty");
  return Status(StatusCode::kUnsupported, kStage,
                "unrecognized format: not PLY ('ply' header), Draco ('DRACO'), LAS ('LASF'), E57 ('ASTM-E57'), PCD "
                "or PTX (their headers); OBJ, XYZ and PTS are known by their file extension");
}

// Run `body`, turning any exception that escapes a reader into a Status.
template <typename T, typename F>
StatusOr<T> guarded(F&& body) {
  try {
    return body();
  } catch (const std::bad_alloc&) {
    return Status(StatusCode::kTooLarge, kStage, "not enough memory for this input");
  } catch (const std::exception& e) {
    return Status(StatusCode::kInternal, kStage, std::string("unexpected error: ") + e.what());
  }
}

StatusOr<std::vector<uint8_t>> read_file(const std::string& path) {
  QC_ASSIGN_OR_RETURN(const io::OpenFile file, io::open_regular_file(path, kStage));
  const int fd = file.fd;
  std::vector<uint8_t> data(file.size);
  std::size_t done = 0;
  while (done < data.size()) {
    const ssize_t n = ::read(fd, data.data() + done, data.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      const int err = errno;
      ::close(fd);
      return Status(StatusCode::kIoError, kStage, "cannot read " + path + (n < 0 ? std::string(": ") + std::strerror(err) : ""));
    }
    done += static_cast<std::size_t>(n);
  }
  ::close(fd);
  return data;
}

FileFormat file_format(std::span<const uint8_t> bytes, const std::string& path) {
  const FileFormat sniffed = sniff_format(head_of(bytes));
  return sniffed != FileFormat::kUnknown ? sniffed : format_from_extension(path);
}

Status write_file(const std::string& path, const std::vector<uint8_t>& data) {
  static std::atomic<unsigned> counter{0};
  const std::string tmp = path + ".tmp-" + std::to_string(::getpid()) + "-" + std::to_string(counter++);
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) return Status(StatusCode::kIoError, kStage, "cannot create " + tmp + ": " + std::strerror(errno));
  std::size_t done = 0;
  while (done < data.size()) {
    const ssize_t n = ::write(fd, data.data() + done, data.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      const int err = errno;
      ::close(fd);
      ::unlink(tmp.c_str());
      return Status(StatusCode::kIoError, kStage, "cannot write " + tmp + ": " + std::strerror(err));
    }
    done += static_cast<std::size_t>(n);
  }
  if (::close(fd) != 0 || ::rename(tmp.c_str(), path.c_str()) != 0) {
    const int err = errno;
    ::unlink(tmp.c_str());
    return Status(StatusCode::kIoError, kStage, "cannot write " + path + ": " + std::strerror(err));
  }
  return Status::ok();
}

}  // namespace

std::string_view file_format_name(FileFormat format) {
  switch (format) {
    case FileFormat::kPly: return "ply";
    case FileFormat::kDraco: return "draco";
    case FileFormat::kObj: return "obj";
    case FileFormat::kXyz: return "xyz";
    case FileFormat::kLas: return "las";
    case FileFormat::kPcd: return "pcd";
    case FileFormat::kPtx: return "ptx";
    case FileFormat::kE57: return "e57";
    case FileFormat::kUnknown: break;
  }
  return "unknown";
}

FileFormat sniff_format(std::span<const uint8_t> head) {
  const std::string_view s(reinterpret_cast<const char*>(head.data()), head.size());
  if (s.starts_with("ply\n") || s.starts_with("ply\r\n")) return FileFormat::kPly;
  if (s.starts_with("DRACO")) return FileFormat::kDraco;
  if (s.starts_with("LASF")) return FileFormat::kLas;
  if (s.starts_with("ASTM-E57")) return FileFormat::kE57;
  if (s.starts_with("# .PCD") || s.starts_with("VERSION ")) return FileFormat::kPcd;
  if (io::looks_like_ptx(head)) return FileFormat::kPtx;
  return FileFormat::kUnknown;
}

FileFormat format_from_extension(std::string_view path) {
  if (ends_with_nocase(path, ".ply")) return FileFormat::kPly;
  if (ends_with_nocase(path, ".drc")) return FileFormat::kDraco;
  if (ends_with_nocase(path, ".obj")) return FileFormat::kObj;
  if (ends_with_nocase(path, ".xyz") || ends_with_nocase(path, ".pts")) return FileFormat::kXyz;
  if (ends_with_nocase(path, ".las") || ends_with_nocase(path, ".laz")) return FileFormat::kLas;
  if (ends_with_nocase(path, ".pcd")) return FileFormat::kPcd;
  if (ends_with_nocase(path, ".ptx")) return FileFormat::kPtx;
  if (ends_with_nocase(path, ".e57")) return FileFormat::kE57;
  return FileFormat::kUnknown;
}

// clean_point_cloud() is in clean.cpp.

LoadedCloud merge_clouds(std::vector<LoadedCloud>&& parts) {
  LoadedCloud merged;
  if (parts.empty()) return merged;
  bool normals = true, colors = true, intensity = true;
  std::size_t total = 0;
  for (const LoadedCloud& p : parts) {
    normals = normals && p.cloud.has_normals();
    colors = colors && p.cloud.has_colors();
    intensity = intensity && p.has_intensity;
    total += p.cloud.size();
  }
  merged.format = parts.front().format;
  merged.scans = 0;
  merged.cloud.positions.reserve(total);
  int scans = 0;
  for (const LoadedCloud& p : parts) scans += p.scans;
  // Which scan each point came from (a part's own scans numbered on from those before it; a part of
  // several scans that did not say which point is whose counts as its first).
  if (scans > 1) merged.cloud.scan_index.reserve(total);
  CleaningReport parts_report;
  for (LoadedCloud& p : parts) {
    PointCloud& c = merged.cloud;
    c.positions.insert(c.positions.end(), p.cloud.positions.begin(), p.cloud.positions.end());
    if (normals) c.normals.insert(c.normals.end(), p.cloud.normals.begin(), p.cloud.normals.end());
    if (colors) c.colors.insert(c.colors.end(), p.cloud.colors.begin(), p.cloud.colors.end());
    if (scans > 1) {
      const uint32_t first = static_cast<uint32_t>(merged.scans);
      for (std::size_t i = 0; i < p.cloud.size(); ++i) {
        c.scan_index.push_back(first + (p.cloud.has_scan_index() ? p.cloud.scan_index[i] : 0));
      }
    }
    merged.scans += p.scans;
    merged.faces_in_file += p.faces_in_file;
    parts_report.points_in += p.cleaning.points_in;
    parts_report.non_finite_dropped += p.cleaning.non_finite_dropped;
    parts_report.duplicates_merged += p.cleaning.duplicates_merged;
    p.cloud = PointCloud();
  }
  merged.has_intensity = intensity;
  const CleaningReport again = clean_point_cloud(merged.cloud);
  merged.cleaning = again;
  merged.cleaning.points_in = parts_report.points_in;
  merged.cleaning.non_finite_dropped = parts_report.non_finite_dropped + again.non_finite_dropped;
  merged.cleaning.duplicates_merged = parts_report.duplicates_merged + again.duplicates_merged;
  return merged;
}

StatusOr<LoadedCloud> read_point_cloud(std::span<const uint8_t> bytes, FileFormat format, const ReadLimits& limits) {
  return guarded<LoadedCloud>([&]() -> StatusOr<LoadedCloud> {
    if (format == FileFormat::kUnknown) format = sniff_format(head_of(bytes));
    QC_ASSIGN_OR_RETURN(io::ParsedGeometry geometry, parse(bytes, format, limits, false));
    LoadedCloud loaded;
    loaded.cloud = std::move(geometry.cloud);
    loaded.format = format;
    loaded.faces_in_file = geometry.faces_in_file;
    loaded.scans = geometry.scans;
    loaded.has_intensity = geometry.has_intensity;
    loaded.cleaning = clean_point_cloud(loaded.cloud);
    return loaded;
  });
}

namespace {

// A Stanford .conf scan set: each `bmesh` line's scan, posed, then all merged.
StatusOr<LoadedCloud> read_scan_set_file(const std::string& path, const ReadLimits& limits) {
  QC_ASSIGN_OR_RETURN(const std::vector<uint8_t> bytes, read_file(path));
  if (bytes.size() > (1 << 20)) return Status(StatusCode::kTooLarge, kStage, path + ": a scan set over 1 MiB");
  const std::string text(bytes.begin(), bytes.end());
  const std::size_t slash = path.find_last_of('/');
  const std::string dir = slash == std::string::npos ? "" : path.substr(0, slash + 1);
  std::vector<LoadedCloud> parts;
  std::size_t pos = 0;
  int line_no = 0;
  int64_t points = 0;
  while (pos < text.size()) {
    const std::size_t nl = std::min(text.find('\n', pos), text.size());
    const std::string line = text.substr(pos, nl - pos);
    pos = nl + 1;
    ++line_no;
    char name[4096];
    double v[7];
    if (std::sscanf(line.c_str(), " bmesh %4095s %lf %lf %lf %lf %lf %lf %lf", name, &v[0], &v[1], &v[2], &v[3], &v[4],
                    &v[5], &v[6]) != 8) {
      if (line.find("bmesh") != std::string::npos) {
        return Status(StatusCode::kParseError, kStage,
                      path + " line " + std::to_string(line_no) + ": expected `bmesh FILE tx ty tz qx qy qz qw`");
      }
      continue;
    }
    const std::string scan_path = name[0] == '/' ? std::string(name) : dir + name;
    if (ends_with_nocase(scan_path, ".conf")) {
      return Status(StatusCode::kParseError, kStage, path + ": a scan set cannot name another scan set");
    }
    ReadLimits left = limits;
    left.max_points = limits.max_points - points;
    StatusOr<LoadedCloud> part = read_point_cloud_file(scan_path, left);
    if (!part.is_ok()) {
      const Status& s = part.status();
      return Status(s.code(), s.stage(), scan_path + ": " + s.message());
    }
    const Eigen::Quaterniond q(v[6], v[3], v[4], v[5]);
    if (!(q.norm() > 1e-9)) return Status(StatusCode::kParseError, kStage, path + " line " + std::to_string(line_no) + ": a zero quaternion");
    const Eigen::Matrix3d rt = q.normalized().toRotationMatrix().transpose();
    const Vec3 t(v[0], v[1], v[2]);
    for (Vec3& p : part->cloud.positions) p = rt * p + t;
    for (Vec3& n : part->cloud.normals) n = rt * n;
    points += static_cast<int64_t>(part->cloud.size());
    parts.push_back(std::move(*part));
  }
  if (parts.empty()) return Status(StatusCode::kParseError, kStage, path + ": no `bmesh` line names a scan");
  return merge_clouds(std::move(parts));
}

}  // namespace

StatusOr<LoadedCloud> read_point_cloud_file(const std::string& path, const ReadLimits& limits) {
  if (ends_with_nocase(path, ".conf")) return read_scan_set_file(path, limits);
  QC_ASSIGN_OR_RETURN(const std::vector<uint8_t> bytes, read_file(path));
  return read_point_cloud(bytes, file_format(bytes, path), limits);
}

StatusOr<Mesh> read_mesh(std::span<const uint8_t> bytes, FileFormat format, const ReadLimits& limits) {
  return guarded<Mesh>([&]() -> StatusOr<Mesh> {
    QC_ASSIGN_OR_RETURN(io::ParsedGeometry geometry, parse(bytes, format, limits, true));
    return io::to_mesh(std::move(geometry));
  });
}

StatusOr<Mesh> read_mesh_file(const std::string& path, const ReadLimits& limits) {
  QC_ASSIGN_OR_RETURN(const std::vector<uint8_t> bytes, read_file(path));
  return read_mesh(bytes, file_format(bytes, path), limits);
}

StatusOr<std::vector<uint8_t>> encode_mesh(const Mesh& mesh, FileFormat format, const WriteOptions& options) {
  return guarded<std::vector<uint8_t>>([&]() -> StatusOr<std::vector<uint8_t>> {
    switch (format) {
      case FileFormat::kPly: return io::write_ply_mesh(mesh, options.binary, options.ply_float64);
      case FileFormat::kObj: return io::write_obj_mesh(mesh);
      case FileFormat::kDraco: return io::write_draco_mesh(mesh, options);
      case FileFormat::kXyz: {
        PointCloud cloud;
        cloud.positions = mesh.vertices;
        return io::write_xyz_cloud(cloud);
      }
      case FileFormat::kLas:
      case FileFormat::kPcd:
      case FileFormat::kPtx:
      case FileFormat::kE57:
      case FileFormat::kUnknown: break;
    }
    return Status(StatusCode::kInvalidArgument, "write", "no output format (use .ply, .drc, .obj or .xyz)");
  });
}

StatusOr<std::vector<uint8_t>> encode_point_cloud(const PointCloud& cloud, FileFormat format, const WriteOptions& options) {
  return guarded<std::vector<uint8_t>>([&]() -> StatusOr<std::vector<uint8_t>> {
    if (!cloud.normals.empty() && !cloud.has_normals()) {
      return Status(StatusCode::kInvalidArgument, "write", "the cloud has a different number of normals and points");
    }
    if (!cloud.colors.empty() && !cloud.has_colors()) {
      return Status(StatusCode::kInvalidArgument, "write", "the cloud has a different number of colours and points");
    }
    switch (format) {
      case FileFormat::kPly: return io::write_ply_cloud(cloud, options.binary, options.ply_float64);
      case FileFormat::kObj: return io::write_obj_cloud(cloud);
      case FileFormat::kXyz: return io::write_xyz_cloud(cloud);
      case FileFormat::kDraco: return io::write_draco_cloud(cloud, options);
      case FileFormat::kLas:
      case FileFormat::kPcd:
      case FileFormat::kPtx:
      case FileFormat::kE57:
      case FileFormat::kUnknown: break;
    }
    return Status(StatusCode::kInvalidArgument, "write", "no output format (use .ply, .drc, .obj or .xyz)");
  });
}

Status write_mesh_file(const Mesh& mesh, const std::string& path, FileFormat format, const WriteOptions& options) {
  if (format == FileFormat::kUnknown) format = format_from_extension(path);
  QC_ASSIGN_OR_RETURN(const std::vector<uint8_t> bytes, encode_mesh(mesh, format, options));
  return write_file(path, bytes);
}

Status write_point_cloud_file(const PointCloud& cloud, const std::string& path, FileFormat format,
                              const WriteOptions& options) {
  if (format == FileFormat::kUnknown) format = format_from_extension(path);
  QC_ASSIGN_OR_RETURN(const std::vector<uint8_t> bytes, encode_point_cloud(cloud, format, options));
  return write_file(path, bytes);
}

}  // namespace quadcloud

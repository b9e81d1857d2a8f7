// The I/O facade: format sniffing and dispatch, cleaning on load, files written atomically.
#include "quadcloud/engine/io.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <exception>
#include <new>
#include <numeric>
#include <string>

#include "io/draco.h"
#include "io/geometry.h"
#include "io/obj.h"
#include "io/ply.h"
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

}  // namespace io

namespace {

constexpr const char* kStage = "io";

bool ends_with_nocase(std::string_view s, std::string_view suffix) {
  if (s.size() < suffix.size()) return false;
  for (std::size_t i = 0; i < suffix.size(); ++i) {
    const char c = s[s.size() - suffix.size() + i];
    if (std::tolower(static_cast<unsigned char>(c)) != suffix[i]) return false;
  }
  return true;
}

StatusOr<io::ParsedGeometry> parse(std::span<const uint8_t> bytes, FileFormat format, const ReadLimits& limits,
                                   bool keep_faces) {
  if (format == FileFormat::kUnknown) format = sniff_format(bytes.subspan(0, std::min<std::size_t>(bytes.size(), 16)));
  switch (format) {
    case FileFormat::kPly: return io::read_ply(bytes, limits, keep_faces);
    case FileFormat::kDraco: return io::read_draco(bytes, limits, keep_faces);
    case FileFormat::kObj: return io::read_obj(bytes, limits, keep_faces);
    case FileFormat::kXyz: return io::read_xyz(bytes, limits);
    case FileFormat::kUnknown: break;
  }
  if (bytes.empty()) return Status(StatusCode::kParseError, kStage, "the input is empty");
  return Status(StatusCode::kUnsupported, kStage,
                "unrecognized format: neither PLY ('ply' header) nor Draco ('DRACO' magic); OBJ and XYZ are known by "
                "their file extension");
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
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) {
    const int err = errno;
    return Status(err == ENOENT ? StatusCode::kNotFound : StatusCode::kIoError, kStage,
                  "cannot open " + path + ": " + std::strerror(err));
  }
  struct stat st {};
  if (::fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
    ::close(fd);
    return Status(StatusCode::kIoError, kStage, path + " is not a regular file");
  }
  std::vector<uint8_t> data(static_cast<std::size_t>(st.st_size));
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
  const FileFormat sniffed = sniff_format(bytes.subspan(0, std::min<std::size_t>(bytes.size(), 16)));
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
    case FileFormat::kUnknown: break;
  }
  return "unknown";
}

FileFormat sniff_format(std::span<const uint8_t> head) {
  const std::string_view s(reinterpret_cast<const char*>(head.data()), head.size());
  if (s.starts_with("ply\n") || s.starts_with("ply\r\n")) return FileFormat::kPly;
  if (s.starts_with("DRACO")) return FileFormat::kDraco;
  return FileFormat::kUnknown;
}

FileFormat format_from_extension(std::string_view path) {
  if (ends_with_nocase(path, ".ply")) return FileFormat::kPly;
  if (ends_with_nocase(path, ".drc")) return FileFormat::kDraco;
  if (ends_with_nocase(path, ".obj")) return FileFormat::kObj;
  if (ends_with_nocase(path, ".xyz") || ends_with_nocase(path, ".pts")) return FileFormat::kXyz;
  return FileFormat::kUnknown;
}

// clean_point_cloud() is in clean.cpp.

StatusOr<LoadedCloud> read_point_cloud(std::span<const uint8_t> bytes, FileFormat format, const ReadLimits& limits) {
  return guarded<LoadedCloud>([&]() -> StatusOr<LoadedCloud> {
    if (format == FileFormat::kUnknown) format = sniff_format(bytes.subspan(0, std::min<std::size_t>(bytes.size(), 16)));
    QC_ASSIGN_OR_RETURN(io::ParsedGeometry geometry, parse(bytes, format, limits, false));
    LoadedCloud loaded;
    loaded.cloud = std::move(geometry.cloud);
    loaded.format = format;
    loaded.faces_in_file = geometry.faces_in_file;
    loaded.cleaning = clean_point_cloud(loaded.cloud);
    return loaded;
  });
}

StatusOr<LoadedCloud> read_point_cloud_file(const std::string& path, const ReadLimits& limits) {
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

// `quadcloud convert IN OUT`: between .ply, .drc, .obj and .xyz, by extension.
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <nlohmann/json.hpp>
#include <string>

#include "commands.h"
#include "quadcloud/engine/io.h"

namespace quadcloud::cli {
namespace {

constexpr const char* kUsage =
    "usage: quadcloud convert IN OUT [--ascii] [--draco-bits N]\n"
    "\n"
    "Converts by extension (.ply, .drc, .obj, .xyz/.pts). A file with faces stays a mesh (quads kept;\n"
    "Draco keeps them through added_edges); otherwise it is a point cloud, cleaned on load (NaN/Inf\n"
    "dropped, exact duplicates merged). Prints one JSON line describing what was written.\n"
    "  --ascii          write ascii PLY (default binary little endian, float64)\n"
    "  --draco-bits N   Draco position quantization bits, 0 = lossless (default 14)\n"
    "Exit 0; 2 for a bad command line; 3 when IN cannot be read; 1 when OUT cannot be written.\n";

int fail_read(const char* path, const Status& status) {
  std::fprintf(stderr, "quadcloud convert: %s: %s (%s)\n", path, status.to_string().c_str(),
               std::string(status_code_name(status.code())).c_str());
  return kExitBadInput;
}

}  // namespace

int run_convert(int argc, char** argv) {
  const char* paths[2] = {nullptr, nullptr};
  int n = 0;
  WriteOptions options;
  for (int i = 1; i < argc; ++i) {
    const char* a = argv[i];
    if (std::strcmp(a, "--help") == 0 || std::strcmp(a, "-h") == 0) {
      std::fputs(kUsage, stdout);
      return kExitOk;
    } else if (std::strcmp(a, "--ascii") == 0) {
      options.binary = false;
    } else if (std::strcmp(a, "--draco-bits") == 0 && i + 1 < argc) {
      char* end = nullptr;
      const long bits = std::strtol(argv[++i], &end, 10);
      if (*end != '\0' || bits < 0 || bits > 30) {
        std::fprintf(stderr, "quadcloud convert: --draco-bits takes 0..30\n");
        return kExitUsage;
      }
      options.draco_position_bits = static_cast<int>(bits);
    } else if (a[0] == '-' && a[1] != '\0') {
      std::fprintf(stderr, "quadcloud convert: unknown option '%s'\n%s", a, kUsage);
      return kExitUsage;
    } else if (n < 2) {
      paths[n++] = a;
    } else {
      std::fprintf(stderr, "quadcloud convert: too many arguments\n%s", kUsage);
      return kExitUsage;
    }
  }
  if (n != 2) {
    std::fputs(kUsage, stderr);
    return kExitUsage;
  }
  const FileFormat out_format = format_from_extension(paths[1]);
  if (out_format == FileFormat::kUnknown) {
    std::fprintf(stderr, "quadcloud convert: %s: unknown output extension (use .ply, .drc, .obj or .xyz)\n", paths[1]);
    return kExitUsage;
  }
  StatusOr<LoadedCloud> cloud = read_point_cloud_file(paths[0]);
  if (!cloud.is_ok()) return fail_read(paths[0], cloud.status());
  nlohmann::json out = {{"input", paths[0]}, {"output", paths[1]}, {"format", std::string(file_format_name(out_format))}};
  Status written;
  if (cloud->faces_in_file > 0) {
    StatusOr<Mesh> mesh = read_mesh_file(paths[0]);
    if (!mesh.is_ok()) return fail_read(paths[0], mesh.status());
    written = write_mesh_file(*mesh, paths[1], out_format, options);
    int quads = 0;
    for (std::size_t f = 0; f < mesh->face_count(); ++f) quads += mesh->face_size(f) == 4;
    out["kind"] = "mesh";
    out["vertices"] = mesh->vertex_count();
    out["faces"] = mesh->face_count();
    out["quads"] = quads;
  } else {
    written = write_point_cloud_file(cloud->cloud, paths[1], out_format, options);
    out["kind"] = "point_cloud";
    out["points"] = cloud->cloud.size();
    out["cleaning"] = {{"points_in", cloud->cleaning.points_in},
                       {"non_finite_dropped", cloud->cleaning.non_finite_dropped},
                       {"duplicates_merged", cloud->cleaning.duplicates_merged},
                       {"points_out", cloud->cleaning.points_out}};
  }
  if (!written.is_ok()) {
    std::fprintf(stderr, "quadcloud convert: %s: %s\n", paths[1], written.to_string().c_str());
    return kExitFailure;
  }
  std::printf("%s\n", out.dump().c_str());
  return kExitOk;
}

}  // namespace quadcloud::cli

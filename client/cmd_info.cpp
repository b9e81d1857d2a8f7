// `quadcloud info FILE`: what a point cloud or mesh file holds, as one JSON object on stdout.
#include <cstdio>
#include <cstring>
#include <nlohmann/json.hpp>
#include <string>

#include "commands.h"
#include "quadcloud/engine/io.h"
#include "quadcloud/engine/stream.h"

namespace quadcloud::cli {
namespace {

constexpr const char* kUsage =
    "usage: quadcloud info FILE\n"
    "\n"
    "Reads FILE (.ply .drc .obj .xyz .pts .las .pcd .ptx .e57; PLY, Draco, LAS, PCD, PTX and E57 are\n"
    "recognised by content) as a point cloud, its scans posed and merged, counts what cleaning it as the\n"
    "service does would drop (NaN/Inf points, exact duplicates), and prints one JSON object: format, scans, points,\n"
    "normals, colors, intensities (read from the file; the engine does not use them), bounding_box\n"
    "{min, max, diagonal}, faces_in_file, cleaning {points_in, non_finite_dropped, duplicates_merged,\n"
    "points_out}. PLY, LAS, PCD, PTX and E57 are read in a streamed pass that holds no points (a second\n"
    "one only when two points hash alike); the other formats are read whole and cleaned.\n"
    "A file of more points than can be held (over 50M) is streamed instead: the same object with\n"
    "\"streamed\": true, duplicates_merged null and points_out the finite points.\n"
    "Exit 0, or 3 with a one-line reason on stderr when the file cannot be read.\n";

nlohmann::json vec3(const Vec3& v) { return nlohmann::json::array({v.x(), v.y(), v.z()}); }

}  // namespace

int run_info(int argc, char** argv) {
  const char* path = nullptr;
  for (int i = 1; i < argc; ++i) {
    if (std::strcmp(argv[i], "--help") == 0 || std::strcmp(argv[i], "-h") == 0) {
      std::fputs(kUsage, stdout);
      return kExitOk;
    }
    if (argv[i][0] == '-' && argv[i][1] != '\0') {
      std::fprintf(stderr, "quadcloud info: unknown option '%s'\n%s", argv[i], kUsage);
      return kExitUsage;
    }
    if (path != nullptr) {
      std::fprintf(stderr, "quadcloud info: one FILE only\n%s", kUsage);
      return kExitUsage;
    }
    path = argv[i];
  }
  if (path == nullptr) {
    std::fputs(kUsage, stderr);
    return kExitUsage;
  }
  const ReadLimits limits;
  if (StatusOr<int64_t> estimate = estimate_point_count(path); estimate.is_ok() && *estimate > limits.max_points) {
    StreamOptions so;
    so.max_points = 1000;  // nothing kept: counts and the bounding box only
    so.probes = 0;
    StatusOr<StreamedCloud> s = stream_point_cloud_file(path, so);
    if (!s.is_ok()) {
      std::fprintf(stderr, "quadcloud info: %s: %s (%s)\n", path, s.status().to_string().c_str(),
                   std::string(status_code_name(s.status().code())).c_str());
      return kExitBadInput;
    }
    const BoundingBox& box = s->summary.box;
    nlohmann::json out;
    out["file"] = path;
    out["format"] = std::string(file_format_name(s->format));
    out["streamed"] = true;
    out["points"] = s->summary.points - s->cleaning.non_finite_dropped;
    out["normals"] = s->cloud.has_normals();
    out["colors"] = s->has_colors;
    if (box.empty()) {
      out["bounding_box"] = nullptr;
    } else {
      out["bounding_box"] = {{"min", vec3(box.min)}, {"max", vec3(box.max)}, {"diagonal", box.diagonal()}};
    }
    out["faces_in_file"] = s->faces_in_file;
    out["cleaning"] = {{"points_in", s->cleaning.points_in},
                       {"non_finite_dropped", s->cleaning.non_finite_dropped},
                       {"duplicates_merged", nullptr},
                       {"points_out", s->summary.points - s->cleaning.non_finite_dropped}};
    std::printf("%s\n", out.dump().c_str());
    return kExitOk;
  }
  // Counts, box and attributes from a streamed pass over the file's map (the whole-file read for the
  // formats that do not stream): no cloud of doubles is built, nor cleaned.
  StatusOr<CloudSummary> summary = summarize_point_cloud_file(path, limits);
  if (!summary.is_ok()) {
    std::fprintf(stderr, "quadcloud info: %s: %s (%s)\n", path, summary.status().to_string().c_str(),
                 std::string(status_code_name(summary.status().code())).c_str());
    return kExitBadInput;
  }
  const CloudSummary& l = *summary;
  const BoundingBox& box = l.box;
  nlohmann::json out;
  out["file"] = path;
  out["format"] = std::string(file_format_name(l.format));
  out["scans"] = l.scans;
  out["points"] = l.cleaning.points_out;
  out["normals"] = l.normals;
  out["colors"] = l.colors;
  out["intensities"] = l.intensities;
  if (box.empty()) {
    out["bounding_box"] = nullptr;
  } else {
    out["bounding_box"] = {{"min", vec3(box.min)}, {"max", vec3(box.max)}, {"diagonal", box.diagonal()}};
  }
  out["faces_in_file"] = l.faces_in_file;
  out["cleaning"] = {{"points_in", l.cleaning.points_in},
                     {"non_finite_dropped", l.cleaning.non_finite_dropped},
                     {"duplicates_merged", l.cleaning.duplicates_merged},
                     {"points_out", l.cleaning.points_out}};
  std::printf("%s\n", out.dump().c_str());
  return kExitOk;
}

}  // namespace quadcloud::cli

// `quadcloud mesh IN -o OUT`: run the engine locally, no server.
#include <CLI/CLI.hpp>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <fstream>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "commands.h"
#include "quadcloud/engine/io.h"
#include "quadcloud/engine/quadrangulate.h"
#include "quadcloud/engine/stream.h"
#include "quadcloud/proto/wire.h"

namespace quadcloud::cli {
namespace {

std::atomic<bool> g_interrupted{false};

void on_sigint(int) { g_interrupted.store(true); }

// Progress on stderr: one line redrawn in place on a terminal, a line per stage otherwise.
class TerminalProgress : public Progress {
 public:
  explicit TerminalProgress(bool quiet) : quiet_(quiet), tty_(isatty(STDERR_FILENO) == 1) {}

  void report(std::string_view stage, double fraction) override {
    if (quiet_) return;
    std::lock_guard<std::mutex> lock(mutex_);
    const auto now = std::chrono::steady_clock::now();
    const bool new_stage = stage != stage_;
    if (tty_) {
      if (!new_stage && now - last_draw_ < std::chrono::milliseconds(100) && fraction < 1.0) return;
      last_draw_ = now;
      const int width = 30;
      const int filled = static_cast<int>(std::clamp(fraction, 0.0, 1.0) * width);
      std::fprintf(stderr, "\r\033[K%-20.*s [%s%s] %3d%%", static_cast<int>(stage.size()), stage.data(),
                   std::string(filled, '#').c_str(), std::string(width - filled, ' ').c_str(),
                   static_cast<int>(fraction * 100));
      std::fflush(stderr);
    } else if (new_stage) {
      std::fprintf(stderr, "stage %.*s\n", static_cast<int>(stage.size()), stage.data());
    }
    if (new_stage) stage_ = std::string(stage);
  }

  bool cancelled() const override { return g_interrupted.load(); }

  void finish() {
    if (tty_ && !quiet_ && !stage_.empty()) std::fprintf(stderr, "\r\033[K");
  }

 private:
  bool quiet_;
  bool tty_;
  std::mutex mutex_;
  std::string stage_;
  std::chrono::steady_clock::time_point last_draw_{};
};

}  // namespace

int run_mesh(int argc, char** argv) {
  CLI::App app{"Point cloud -> quad mesh (and triangle mesh), locally.", "quadcloud mesh"};
  std::vector<std::string> inputs;
  std::string out, tri_out, diag_out;
  QuadrangulateOptions options;
  bool quiet = false;
  app.add_option("input", inputs,
                 "input point cloud(s) (.ply .drc .obj .xyz .pts .las .pcd .ptx .e57); several files are scans "
                 "of one object in one frame, merged into one cloud")
      ->required();
  app.add_option("-o,--output", out, "quad mesh to write (.obj, .ply, .drc)")->required();
  app.add_option("--triangles", tri_out, "also write the triangle mesh here");
  app.add_option("--diagnostics", diag_out, "write the diagnostics JSON here");
  app.add_option("--edge-length", options.target_edge_length,
                 "target edge length, input units (default: from --faces)")->check(CLI::NonNegativeNumber);
  app.add_option("--faces", options.target_faces, "target number of quads")->capture_default_str()
      ->check(CLI::PositiveNumber);
  app.add_flag("--pure-quad", options.pure_quad, "every face a quad");
  app.add_flag("--uniform-size", options.uniform_size,
               "keep the asked edge length even where it cannot resolve the cloud's topology (else: mesh finer, "
               "or fail with a reason)");
  bool uniform_refinement = false;
  app.add_flag("--uniform-refinement", uniform_refinement,
               "where the guard meshes finer, use the finer edge everywhere (else: only near the thin parts, "
               "when that keeps the topology)");
  app.add_option("--relax-rounds", options.relax_rounds, "angle relaxation rounds on the surface, 0 = none")
      ->capture_default_str()->check(CLI::NonNegativeNumber);
  app.add_option("--conformal-scale", options.conformal_scale,
                 "0-1: let the edge length vary (0.5-2x, mean kept) by this fraction of the conformal factor "
                 "that makes the quads squarest; 0 = one edge length everywhere")
      ->capture_default_str()->check(CLI::Range(0.0, 1.0));
  app.add_option("--alignment", options.alignment, "weight of principal-direction alignment, 0 = smooth only")
      ->capture_default_str()->check(CLI::NonNegativeNumber);
  app.add_option("--threads", options.threads, "worker threads, 0 = all cores")->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  bool no_register = false;
  app.add_flag("--no-register", no_register,
               "several scans: mesh them as given (else each scan is first moved rigidly onto the others, "
               "point-to-plane ICP on their overlap)");
  app.add_flag("-q,--quiet", quiet, "no progress display");
  std::string stream_mode = "auto";
  int64_t max_kept = 0;
  app.add_option("--stream", stream_mode,
                 "auto: a cloud of more points than --max-points is streamed from the file and voxel-thinned "
                 "as it is read; always; never (read whole)")
      ->capture_default_str()->check(CLI::IsMember({"auto", "always", "never"}));
  app.add_option("--max-points", max_kept,
                 "points kept of a streamed cloud (default 64 per target quad, 1M to 8M)")->check(CLI::PositiveNumber);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    int code = app.exit(e);
    return code == 0 ? kExitOk : kExitUsage;
  }
  options.graded_refinement = !uniform_refinement;
  options.register_scans = !no_register;
  if (format_from_extension(out) == FileFormat::kUnknown || format_from_extension(out) == FileFormat::kXyz ||
      (!tri_out.empty() && (format_from_extension(tri_out) == FileFormat::kUnknown ||
                            format_from_extension(tri_out) == FileFormat::kXyz))) {
    std::fprintf(stderr, "quadcloud mesh: output must end in .obj, .ply or .drc\n");
    return kExitUsage;
  }

  // Streamed and thinned: a single cloud much denser than the target needs (about 64 points per
  // quad keep 8 points per quad edge), or one too large to hold. Several files (scans of one
  // object) are read whole and merged.
  StreamOptions stream_options = stream_options_for(options, max_kept);
  bool streamed = inputs.size() == 1 && stream_mode == "always";
  if (inputs.size() == 1 && stream_mode == "auto") streamed = should_stream(inputs.front(), stream_options);

  std::signal(SIGINT, on_sigint);
  TerminalProgress progress(quiet);
  PointCloud cloud;
  CleaningReport cleaning;
  std::optional<StreamedCloud> stream;
  if (streamed) {
    const std::string& in = inputs.front();
    StatusOr<StreamedCloud> s = stream_point_cloud_file(in, stream_options, [&progress](int64_t done, int64_t total) {
      return check_progress(&progress, "read", total > 0 ? static_cast<double>(done) / static_cast<double>(total) : 1.0);
    });
    if (!s.is_ok()) {
      progress.finish();
      std::fprintf(stderr, "quadcloud mesh: %s: %s\n", in.c_str(), s.status().to_string().c_str());
      return exit_code_for(s.status());
    }
    stream.emplace(std::move(s).value());
    cloud = std::move(stream->cloud);
    cleaning = stream->cleaning;
  } else {
    std::vector<LoadedCloud> parts;
    for (const std::string& in : inputs) {
      StatusOr<LoadedCloud> part = read_point_cloud_file(in);
      if (!part.is_ok()) {
        std::fprintf(stderr, "quadcloud mesh: %s: %s\n", in.c_str(), part.status().to_string().c_str());
        return exit_code_for(part.status());
      }
      parts.push_back(std::move(*part));
    }
    LoadedCloud loaded = parts.size() == 1 ? std::move(parts.front()) : merge_clouds(std::move(parts));
    if (!quiet && loaded.scans > 1) {
      std::fprintf(stderr, "%d scans merged: %lld points after cleaning\n", loaded.scans,
                   static_cast<long long>(loaded.cloud.size()));
    }
    cloud = std::move(loaded.cloud);
    cleaning = loaded.cleaning;
  }

  StatusOr<QuadrangulateResult> result =
      quadrangulate(cloud, options, &progress, stream ? &stream->summary : nullptr);
  progress.finish();
  std::signal(SIGINT, SIG_DFL);
  if (!result.is_ok()) {
    std::fprintf(stderr, "quadcloud mesh: %s\n", result.status().to_string().c_str());
    return exit_code_for(result.status());
  }
  result->diagnostics.cleaning = cleaning;
  if (stream) {
    result->diagnostics.counts["stream_points_read"] = static_cast<double>(stream->summary.points);
    result->diagnostics.counts["stream_points_kept"] = static_cast<double>(cleaning.points_out);
    result->diagnostics.counts["stream_voxel_edge"] = stream->cell;
  }

  Status s = write_mesh_file(result->quads, out);
  if (s.is_ok() && !tri_out.empty()) s = write_mesh_file(result->triangles, tri_out);
  if (!s.is_ok()) {
    std::fprintf(stderr, "quadcloud mesh: %s\n", s.to_string().c_str());
    return kExitFailure;
  }
  if (!diag_out.empty()) {
    std::ofstream f(diag_out);
    f << proto::diagnostics_to_json(result->diagnostics).dump(1) << "\n";
    if (!f) {
      std::fprintf(stderr, "quadcloud mesh: cannot write %s\n", diag_out.c_str());
      return kExitFailure;
    }
  }
  const MeshMetrics& q = result->diagnostics.quad_metrics;
  if (!quiet) {
    std::fprintf(stderr, "%s: %d faces (%.1f%% quads), chi %d, %d boundary loops, %d irregular vertices\n",
                 out.c_str(), q.topology.faces, 100 * q.quad_fraction, q.topology.euler,
                 q.topology.boundary_loops, q.irregular_vertices);
  }
  return kExitOk;
}

}  // namespace quadcloud::cli

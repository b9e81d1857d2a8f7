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
#include <string>

#include "commands.h"
#include "quadcloud/engine/io.h"
#include "quadcloud/engine/quadrangulate.h"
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
  std::string in, out, tri_out, diag_out;
  QuadrangulateOptions options;
  bool quiet = false;
  app.add_option("input", in, "input point cloud (.ply, .drc, .xyz, .obj)")->required();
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
  app.add_option("--relax-rounds", options.relax_rounds, "angle relaxation rounds on the surface, 0 = none")
      ->capture_default_str()->check(CLI::NonNegativeNumber);
  app.add_option("--alignment", options.alignment, "weight of principal-direction alignment, 0 = smooth only")
      ->capture_default_str()->check(CLI::NonNegativeNumber);
  app.add_option("--seed", options.seed, "seed; same input + options + seed = same output")->capture_default_str();
  app.add_option("--threads", options.threads, "worker threads, 0 = all cores")->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  app.add_flag("-q,--quiet", quiet, "no progress display");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    int code = app.exit(e);
    return code == 0 ? kExitOk : kExitUsage;
  }
  if (format_from_extension(out) == FileFormat::kUnknown || format_from_extension(out) == FileFormat::kXyz ||
      (!tri_out.empty() && (format_from_extension(tri_out) == FileFormat::kUnknown ||
                            format_from_extension(tri_out) == FileFormat::kXyz))) {
    std::fprintf(stderr, "quadcloud mesh: output must end in .obj, .ply or .drc\n");
    return kExitUsage;
  }

  StatusOr<LoadedCloud> loaded = read_point_cloud_file(in);
  if (!loaded.is_ok()) {
    std::fprintf(stderr, "quadcloud mesh: %s: %s\n", in.c_str(), loaded.status().to_string().c_str());
    return exit_code_for(loaded.status());
  }

  std::signal(SIGINT, on_sigint);
  TerminalProgress progress(quiet);
  StatusOr<QuadrangulateResult> result = quadrangulate(loaded->cloud, options, &progress);
  progress.finish();
  std::signal(SIGINT, SIG_DFL);
  if (!result.is_ok()) {
    std::fprintf(stderr, "quadcloud mesh: %s\n", result.status().to_string().c_str());
    return exit_code_for(result.status());
  }
  result->diagnostics.cleaning = loaded->cleaning;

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

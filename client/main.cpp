// quadcloud: point clouds to quad meshes, locally or through a quadcloud server.
#include <malloc.h>

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string_view>

#include "commands.h"
#include "quadcloud/engine/library_threads.h"

namespace {

struct Command {
  std::string_view name;
  int (*run)(int argc, char** argv);
  std::string_view summary;
};

int run_version(int, char**) {
  std::printf("{\"name\":\"quadcloud\",\"version\":\"%s\"}\n", QUADCLOUD_VERSION);
  return quadcloud::cli::kExitOk;
}

// One row per subcommand.
constexpr Command kCommands[] = {
    {"version", run_version, "print the version as JSON"},
    {"submit", quadcloud::cli::run_submit, "upload a point cloud to a server as a job; prints the job id"},
    {"status", quadcloud::cli::run_status, "print a job's state and progress"},
    {"wait", quadcloud::cli::run_wait, "wait for a job, with progress (Ctrl-C, then run again to resume)"},
    {"get", quadcloud::cli::run_get, "download a finished job's mesh and diagnostics"},
    {"cancel", quadcloud::cli::run_cancel, "cancel a queued or running job, or delete a finished one"},
    {"info", quadcloud::cli::run_info, "describe a point cloud or mesh file as JSON"},
    {"convert", quadcloud::cli::run_convert, "convert IN OUT between .ply, .drc, .obj, .xyz"},
    {"mesh", quadcloud::cli::run_mesh, "point cloud -> quad mesh, locally (no server)"},
    {"field", quadcloud::cli::run_field, "stages 2-6 on a cloud: normals, cross field, singularities as JSON"},
};

void print_usage(std::FILE* out) {
  std::fprintf(out, "usage: quadcloud [--server URL] <command> [options]\n\ncommands:\n");
  for (const Command& c : kCommands) {
    std::fprintf(out, "  %-10.*s %.*s\n", static_cast<int>(c.name.size()), c.name.data(),
                 static_cast<int>(c.summary.size()), c.summary.data());
  }
  std::fprintf(out, "\nRun 'quadcloud <command> --help' for a command's options.\n");
}

}  // namespace

int main(int argc, char** argv) {
  // A local run is one process per mesh, and the engine frees and reallocates arrays of a few MB
  // stage after stage: with glibc's defaults each goes back to the kernel and its pages fault in
  // again. Keep them in the heap (measured, armadillo_100k at 10k quads: 47k -> 37k minor page
  // faults, system time 0.40 -> 0.31 s; peak memory +2%). The server keeps the defaults: it runs for
  // days and should hand memory back between jobs.
  mallopt(M_MMAP_THRESHOLD, 64 << 20);
  mallopt(M_TRIM_THRESHOLD, 128 << 20);
  quadcloud::limit_library_threads();
  // Options before the command, as with git and kubectl: `--server URL` (or `--server=URL`) is the
  // server of the remote commands, as if given after the command (where it also goes, and wins).
  int first = 1;
  while (first < argc) {
    const std::string_view arg = argv[first];
    if (arg == "--server") {
      if (first + 1 >= argc) {
        std::fprintf(stderr, "quadcloud: --server needs a URL\n");
        return quadcloud::cli::kExitUsage;
      }
      setenv("QUADCLOUD_SERVER", argv[first + 1], 1);
      first += 2;
    } else if (arg.starts_with("--server=")) {
      setenv("QUADCLOUD_SERVER", argv[first] + std::strlen("--server="), 1);
      first += 1;
    } else {
      break;
    }
  }
  if (first >= argc || std::strcmp(argv[first], "--help") == 0 || std::strcmp(argv[first], "-h") == 0) {
    print_usage(first >= argc ? stderr : stdout);
    return first >= argc ? quadcloud::cli::kExitUsage : quadcloud::cli::kExitOk;
  }
  for (const Command& c : kCommands) {
    if (c.name == argv[first]) return c.run(argc - first, argv + first);
  }
  std::fprintf(stderr, "quadcloud: unknown command '%s'\n", argv[first]);
  print_usage(stderr);
  return quadcloud::cli::kExitUsage;
}

// quadcloud-server: the HTTP job server, always with the real engine.
#include "quadcloud/engine/library_threads.h"
#include "quadcloud/engine/quadrangulate.h"
#include "run_server.h"

int main(int argc, char** argv) {
  quadcloud::limit_library_threads();
  auto engine = [](const quadcloud::PointCloud& cloud, const quadcloud::QuadrangulateOptions& options,
                   quadcloud::Progress* progress, const quadcloud::InputSummary* input) {
    return quadcloud::quadrangulate(cloud, options, progress, input);
  };
  return quadcloud::server::run_server(argc, argv, engine);
}

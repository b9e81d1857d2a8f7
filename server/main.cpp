// quadcloud-server: the HTTP job server, always with the real engine.
#include "quadcloud/engine/quadrangulate.h"
#include "run_server.h"

int main(int argc, char** argv) {
  auto engine = [](const quadcloud::PointCloud& cloud, const quadcloud::QuadrangulateOptions& options,
                   quadcloud::Progress* progress) { return quadcloud::quadrangulate(cloud, options, progress); };
  return quadcloud::server::run_server(argc, argv, engine);
}

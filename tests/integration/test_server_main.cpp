// quadcloud-test-server: the real server program (same flags, same HTTP, same store) with the
// box test engine (tests/server/test_engine.h) instead of quadrangulate(), so integration tests of
// the service do not depend on engine quality or speed. Engine pace from the environment:
// QUADCLOUD_TEST_ENGINE_STEPS (default 5) steps of QUADCLOUD_TEST_ENGINE_STEP_MS (default 20) ms.
#include <cstdlib>
#include <string>

#include "run_server.h"
#include "test_engine.h"

namespace {

int env_int(const char* name, int fallback) {
  const char* v = std::getenv(name);
  return v && *v ? std::atoi(v) : fallback;
}

}  // namespace

int main(int argc, char** argv) {
  quadcloud::testing::BoxEngineOptions pace;
  pace.steps = env_int("QUADCLOUD_TEST_ENGINE_STEPS", 5);
  pace.step_delay = std::chrono::milliseconds(env_int("QUADCLOUD_TEST_ENGINE_STEP_MS", 20));
  auto engine = [pace](const quadcloud::PointCloud& cloud, const quadcloud::QuadrangulateOptions& options,
                       quadcloud::Progress* progress) {
    return quadcloud::testing::box_engine(cloud, options, progress, pace);
  };
  return quadcloud::server::run_server(argc, argv, engine);
}

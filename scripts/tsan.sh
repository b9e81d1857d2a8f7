#!/usr/bin/env bash
# Build the server's tests with ThreadSanitizer in build-tsan and run them through ctest: the
# router/job-manager tests (server_test), the thread pool's (parallel_test) and the integration
# tests against real server processes, the test server under TSan. The two programs that link the
# engine (quadcloud-server for RealEngine.*, the quadcloud client) come from the Release build
# (build/, built before this runs), so the engine is not rebuilt here. Any TSan report fails the run
# and is printed.
#   scripts/tsan.sh [RELEASE_BUILD_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
release=${1:-build}
build=build-tsan
launcher=()
command -v ccache >/dev/null && launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
cmake -S . -B "$build" -DCMAKE_BUILD_TYPE=RelWithDebInfo -DQUADCLOUD_SANITIZE=thread \
  -DQUADCLOUD_BUILD_BENCH=OFF -DQUADCLOUD_INTEGRATION_ENGINE_PROGRAMS=OFF "${launcher[@]}" >/dev/null
cmake --build "$build" -j "$(nproc)" --target server_test integration_test parallel_test quadcloud-test-server >/dev/null
rm -f "$build"/tsan.*
export TSAN_OPTIONS="log_path=$PWD/$build/tsan second_deadlock_stack=1 halt_on_error=0"
export QUADCLOUD_SERVER_BIN="$PWD/$release/server/quadcloud-server"
export QUADCLOUD_CLIENT_BIN="$PWD/$release/client/quadcloud"
status=0
ctest --test-dir "$build" -L '^(server_test|integration_test|parallel_test)$' --output-on-failure \
  -j "$(nproc)" --timeout 600 || status=1
if compgen -G "$build/tsan.*" >/dev/null; then
  echo "ThreadSanitizer reports ($(cat "$build"/tsan.* | grep -c '^WARNING: ThreadSanitizer')):"
  cat "$build"/tsan.* | grep -A25 '^WARNING: ThreadSanitizer' | head -200
  status=1
fi
exit $status

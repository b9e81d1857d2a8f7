#!/usr/bin/env bash
# Set up and build quadcloud (Release, with tests), then run every test:
#   1. the I/O tests again under AddressSanitizer + UndefinedBehaviorSanitizer (scripts/sanitize.sh),
#   2. the server, thread-pool and integration tests under ThreadSanitizer (scripts/tsan.sh),
#   3. each libFuzzer target for a bounded time (scripts/fuzz.sh, QUADCLOUD_FUZZ_SECONDS, default 12),
#   4. the benchmark harness on a tiny input, so it cannot rot (bench/smoke.sh),
#   5. the whole CTest suite (unit, integration against a real server on 127.0.0.1:0), whose summary
#      line closes the output.
set -euo pipefail
cd "$(dirname "$0")/.."
SECONDS=0
scripts/setup.sh build
echo "== setup and build: $SECONDS s"

# Each part's wall time goes to stdout ("== part: N s"), to keep CI's time in view.
part() {
  local name=$1 start=$SECONDS
  shift
  "$@"
  echo "== $name: $((SECONDS - start)) s"
}
[ -x scripts/sanitize.sh ] && part sanitize scripts/sanitize.sh
[ -x scripts/tsan.sh ] && part tsan scripts/tsan.sh build
[ -x scripts/fuzz.sh ] && part fuzz scripts/fuzz.sh "${QUADCLOUD_FUZZ_SECONDS:-12}"
[ -x bench/smoke.sh ] && part bench-smoke bench/smoke.sh build

echo "== ctest (build)"
ctest --test-dir build --output-on-failure -j "$(nproc)" --timeout 300

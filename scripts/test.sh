#!/usr/bin/env bash
# Set up and build quadcloud (Release, with tests), then run every test:
#   1. the I/O tests again under AddressSanitizer + UndefinedBehaviorSanitizer (scripts/sanitize.sh),
#   2. each libFuzzer target for a bounded time (scripts/fuzz.sh, QUADCLOUD_FUZZ_SECONDS, default 60),
#   3. the benchmark harness on a tiny input, so it cannot rot (bench/smoke.sh),
#   4. the whole CTest suite (unit, integration against a real server on 127.0.0.1:0), whose summary
#      line closes the output.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh build

[ -x scripts/sanitize.sh ] && scripts/sanitize.sh
[ -x scripts/fuzz.sh ] && scripts/fuzz.sh "${QUADCLOUD_FUZZ_SECONDS:-60}"
[ -x bench/smoke.sh ] && bench/smoke.sh build

echo "== ctest (build)"
ctest --test-dir build --output-on-failure -j "$(nproc)" --timeout 300

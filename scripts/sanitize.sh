#!/usr/bin/env bash
# Build the geometry I/O tests (io_test: every reader on malformed and degenerate input, round trips,
# Draco interop) with AddressSanitizer and UndefinedBehaviorSanitizer in build-asan and run them
# through ctest. Any sanitizer report fails the run. Only quadcloud_core and quadcloud_io are built,
# so it stays cheap; the CLI tests skip unless build-asan/client/quadcloud exists. The tree is the
# fuzz targets' (scripts/asan-config.sh): clang, so the readers compile once for both.
#   scripts/sanitize.sh
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/asan-config.sh
build=$asan_build
cmake --build "$build" -j "$(nproc)" --target io_test
export ASAN_OPTIONS=detect_leaks=1:abort_on_error=1:strict_string_checks=1
export UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
ctest --test-dir "$build" -L '^io_test$' --output-on-failure -j "$(nproc)"

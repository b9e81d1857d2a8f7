#!/usr/bin/env bash
# Configure build-asan: clang with AddressSanitizer and UndefinedBehaviorSanitizer, and libFuzzer's
# coverage instrumentation, so that one tree builds both the I/O tests (scripts/sanitize.sh) and the
# fuzz targets (scripts/fuzz.sh): the readers are compiled once for both. Sourced by those scripts;
# sets $asan_build.
asan_build=build-asan
asan_launcher=()
command -v ccache >/dev/null && asan_launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
CC=clang CXX=clang++ cmake -S . -B "$asan_build" -DCMAKE_BUILD_TYPE=RelWithDebInfo \
  -DQUADCLOUD_FUZZ=ON -DQUADCLOUD_SANITIZE=address,undefined -DQUADCLOUD_BUILD_BENCH=OFF \
  -DCMAKE_CXX_FLAGS="-fsanitize=fuzzer-no-link" "${asan_launcher[@]}" >/dev/null

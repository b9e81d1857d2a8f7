#!/usr/bin/env bash
# Install what is missing from Debian 12's archive, then configure and build quadcloud (Release).
#   scripts/setup.sh [BUILD_DIR]       (default: build)
# Idempotent: a second run installs nothing and rebuilds only what changed.
set -euo pipefail
cd "$(dirname "$0")/.."
build_dir=${1:-build}

# Why each package: Boost 1.81 for Beast/Asio (1.74 lacks what the server uses); Draco for .drc I/O
# and its CLI tools for interop tests; nanoflann for kNN; Eigen for the linear algebra; nlohmann-json
# for JSON; GoogleTest and Google Benchmark for tests and micro-benchmarks; SuiteSparse (CHOLMOD)
# with OpenBLAS for the large sparse solves; CLI11 for command lines; clang and its runtime for the
# libFuzzer targets; curl for the README's workflow and its test; ccache to keep rebuilds short.
packages=(
  build-essential cmake pkg-config ccache
  libboost1.81-dev libdraco-dev draco libnanoflann-dev nlohmann-json3-dev libeigen3-dev
  libgtest-dev libbenchmark-dev libsuitesparse-dev libopenblas0-pthread libcli11-dev
  clang libclang-rt-14-dev curl python3-numpy
)
# jq: the README's curl workflow picks fields out of the JSON answers (its test runs those commands).
packages+=(jq)
# The web page (web/, issue 15): nodejs and npm install its pinned three.js (web/package-lock.json)
# and run its browser test, which drives Debian's chromium headless (playwright-core, no browser
# download). node/npm may come from elsewhere (a newer nodejs bundles npm): only a missing command
# pulls the Debian package in.
command -v node >/dev/null 2>&1 || packages+=(nodejs)
command -v npm >/dev/null 2>&1 || packages+=(npm)
# QUADCLOUD_NO_BROWSER=1 (docker/Dockerfile): a server only, without the browser test's chromium
# and playwright-core.
[ -n "${QUADCLOUD_NO_BROWSER:-}" ] || packages+=(chromium)
# libhiredis-dev: the C client of the Redis backend (server/redis, issue 12); redis-server (7.0 in
# Debian 12): the real Redis its tests start on a loopback port (they skip without it).
packages+=(libhiredis-dev redis-server)
# python3-yaml: tests/deploy/check_deploy.py parses docker/compose.yaml and deploy/kubernetes/*.yaml.
packages+=(python3-yaml)
# libpugixml-dev: the XML section of E57 scans (Debian has no E57 library; the rest of E57 is ours).
packages+=(libpugixml-dev)
# pcl-tools: PCL's writers of PCD (ascii, binary, binary_compressed), an independent writer for the PCD tests.
# Test-only, and heavy (VTK, Qt): left out of the server image with the browser.
[ -n "${QUADCLOUD_NO_BROWSER:-}" ] || packages+=(pcl-tools)
# libssl-dev: OpenSSL's EVP SHA-256 hashes uploads while the server spools them (3x the old hand-written one).
packages+=(libssl-dev)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing ${missing[*]}"
  sudo_cmd=""
  [ "$(id -u)" -eq 0 ] || sudo_cmd="sudo"
  $sudo_cmd apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

# npm packages of the page, exactly as locked; again only when the lock changed.
if [ ! -f web/node_modules/.package-lock.json ] || [ web/package-lock.json -nt web/node_modules/.package-lock.json ] ||
   { [ -z "${QUADCLOUD_NO_BROWSER:-}" ] && [ ! -d web/node_modules/playwright-core ]; }; then
  echo "setup: npm ci (web/)"
  npm ci --prefix web --no-audit --no-fund --loglevel=error ${QUADCLOUD_NO_BROWSER:+--omit=dev}
fi

jobs=$(nproc)
cmake -S . -B "$build_dir" -DCMAKE_BUILD_TYPE=Release ${QUADCLOUD_CMAKE_ARGS:-} >/dev/null
cmake --build "$build_dir" -j "$jobs"
echo "setup: built in $build_dir"

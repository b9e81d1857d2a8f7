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

jobs=$(nproc)
cmake -S . -B "$build_dir" -DCMAKE_BUILD_TYPE=Release ${QUADCLOUD_CMAKE_ARGS:-} >/dev/null
cmake --build "$build_dir" -j "$jobs"
echo "setup: built in $build_dir"

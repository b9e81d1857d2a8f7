#!/usr/bin/env bash
# CI smoke run of the benchmark harness: one small generated cloud, one run, so the harness cannot rot.
#   bench/smoke.sh [BUILD_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
build=${1:-build}
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
echo "== bench smoke"
/usr/bin/python3 bench/run.py --build "$build" --runs 1 --models "" --sizes 10000 --out "$out/smoke.json"

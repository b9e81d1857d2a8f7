#!/usr/bin/env bash
# Set up and build quadcloud, then start the server on its embedded defaults
# (http://127.0.0.1:8080, jobs and results under ./quadcloud-data, nothing else to install).
#   scripts/run.sh [quadcloud-server flags...]      e.g. scripts/run.sh --listen 0.0.0.0:8080 --workers 2
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh build
exec build/server/quadcloud-server "$@"

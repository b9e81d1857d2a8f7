#!/usr/bin/env bash
# Build the libFuzzer targets (the PLY reader, the Draco decoder, the scanner formats' readers LAS,
# PCD, PTX and E57, the streaming reduction over any of them or over raw points, the multipart parser
# and the request-target decoder) with clang in build-fuzz and run each for SECONDS (default 60).
# Fails on any crash, sanitizer report, leak, timeout or out-of-memory; prints each target's executions. Crash inputs land in build-fuzz/artifacts/.
#   scripts/fuzz.sh [SECONDS]
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=${1:-60}
build=build-fuzz
jobs=$(nproc)

CC=clang CXX=clang++ cmake -S . -B "$build" -DCMAKE_BUILD_TYPE=RelWithDebInfo \
  -DQUADCLOUD_FUZZ=ON -DQUADCLOUD_SANITIZE=address -DQUADCLOUD_BUILD_BENCH=OFF \
  -DCMAKE_CXX_FLAGS="-fsanitize=fuzzer-no-link" >/dev/null
cmake --build "$build" -j "$jobs" --target fuzz_ply fuzz_draco fuzz_las fuzz_pcd fuzz_ptx fuzz_e57 fuzz_stream fuzz_multipart fuzz_url >/dev/null

mkdir -p "$build/artifacts"
status=0
for target in ply draco las pcd ptx e57 stream multipart url; do
  t=$seconds
  # New inputs go to a scratch corpus; the checked-in seeds stay as they are.
  scratch="$build/corpus/$target"
  mkdir -p "$scratch"
  log="$build/fuzz_$target.log"
  set +e
  ASAN_OPTIONS=detect_leaks=1:allocator_may_return_null=0 \
    "$build/tests/fuzz/fuzz_$target" "$scratch" "tests/fuzz/corpus/$target" \
    -max_total_time="$t" -max_len=16384 -rss_limit_mb=2048 -timeout=10 \
    -print_final_stats=1 -artifact_prefix="$build/artifacts/${target}-" >"$log" 2>&1
  rc=$?
  set -e
  execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo "?")
  if [ $rc -ne 0 ]; then
    echo "fuzz_$target: FAILED (exit $rc) after $execs executions; see $log:"
    grep -E 'ERROR|SUMMARY|Test unit written' "$log" | head -5
    status=1
  else
    echo "fuzz_$target: ok, $execs executions in ${t}s, corpus $(ls "$scratch" | wc -l) new inputs"
  fi
done
exit $status

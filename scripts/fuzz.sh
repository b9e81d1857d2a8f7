#!/usr/bin/env bash
# Build the libFuzzer targets (the PLY reader, the Draco decoder, the scanner formats' readers LAS,
# PCD, PTX and E57, the streaming reduction over any of them or over raw points, the multipart parser
# and the request-target decoder) with clang, AddressSanitizer
# and UndefinedBehaviorSanitizer in build-asan (the tree scripts/sanitize.sh tests the readers in),
# and run each for SECONDS (default 60), as many at once as there are cores. Fails on any crash,
# sanitizer report, leak, timeout or out-of-memory; prints each target's executions. Crash inputs
# land in build-asan/artifacts/.
#   scripts/fuzz.sh [SECONDS]
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=${1:-60}
source scripts/asan-config.sh
build=$asan_build
targets=(ply draco las pcd ptx e57 stream multipart url)
cmake --build "$build" -j "$(nproc)" --target "${targets[@]/#/fuzz_}" >/dev/null

mkdir -p "$build/artifacts"
# One target's run; its verdict goes to $build/fuzz_<target>.result.
run_target() {
  local target=$1
  # New inputs go to a scratch corpus; the checked-in seeds stay as they are.
  local scratch="$build/corpus/$target" log="$build/fuzz_$target.log" rc=0
  mkdir -p "$scratch"
  ASAN_OPTIONS=detect_leaks=1:allocator_may_return_null=0 UBSAN_OPTIONS=print_stacktrace=1 \
    "$build/tests/fuzz/fuzz_$target" "$scratch" "tests/fuzz/corpus/$target" \
    -max_total_time="$seconds" -max_len=16384 -rss_limit_mb=2048 -timeout=10 \
    -print_final_stats=1 -artifact_prefix="$build/artifacts/${target}-" >"$log" 2>&1 || rc=$?
  local execs
  execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo "?")
  if [ $rc -ne 0 ]; then
    { echo "fuzz_$target: FAILED (exit $rc) after $execs executions; see $log:"
      grep -E 'ERROR|SUMMARY|runtime error|Test unit written' "$log" | head -5; } >"$build/fuzz_$target.result"
  else
    echo "fuzz_$target: ok, $execs executions in ${seconds}s, corpus $(ls "$scratch" | wc -l) new inputs" \
      >"$build/fuzz_$target.result"
  fi
  return $rc
}

status=0
running=0
for target in "${targets[@]}"; do
  rm -f "$build/fuzz_$target.result"
  run_target "$target" &
  running=$((running + 1))
  if [ $running -ge "$(nproc)" ]; then
    wait -n || status=1
    running=$((running - 1))
  fi
done
while [ $running -gt 0 ]; do
  wait -n || status=1
  running=$((running - 1))
done
for target in "${targets[@]}"; do cat "$build/fuzz_$target.result"; done
exit $status

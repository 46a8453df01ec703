#!/usr/bin/env bash
# The suite as CI runs it, from a fresh clone, with a competing CPU load: a busy process on one of
# the cores, at the suite's own priority. A test that passes here does not ride on an idle machine.
#
#   scripts/stress_suite.sh [--runs K] [--load N] [--keep]
#       K fresh clones of HEAD, each: `bash .ci/run` (set-up, then `make test`) beside N busy
#       processes (default 1); prints each run's passed, failed and wall time, and a summary line.
#   scripts/stress_suite.sh --file tests/test_x.py [--repeat K] [--load N]
#       one test file K times (pytest-repeat) in this checkout, under the same load.
#
# Results also go to stress-results/<time>.txt (git-ignored), so a long series survives the terminal.
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
runs=1 load=1 repeat=5 file="" keep=0
while [ $# -gt 0 ]; do
  case "$1" in
    --runs) runs=$2; shift 2 ;;
    --load) load=$2; shift 2 ;;
    --file) file=$2; shift 2 ;;
    --repeat) repeat=$2; shift 2 ;;
    --keep) keep=1; shift ;;
    -h|--help) sed -n '2,10p' "$0"; exit 0 ;;
    *) echo "stress_suite: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
for value in "$runs" "$load" "$repeat"; do
  [[ "$value" =~ ^[0-9]+$ ]] || { echo "stress_suite: '$value' is not a count (see --help)" >&2; exit 2; }
done

mkdir -p "$root/stress-results"
report="$root/stress-results/$(date -u +%Y%m%dT%H%M%SZ).txt"
busy_pids=()
start_load() {
  # One busy loop per requested core, at this shell's priority (the suite's): pinned to the last cores
  # where taskset exists, so the load takes whole cores as a competing job would.
  local cores; cores=$(nproc)
  for ((k = 0; k < load; k++)); do
    local core=$(( (cores - 1 - k) % cores ))
    if command -v taskset > /dev/null; then
      taskset -c "$core" bash -c 'while :; do :; done' &
    else
      bash -c 'while :; do :; done' &
    fi
    busy_pids+=($!)
  done
}
stop_load() {
  for pid in "${busy_pids[@]}"; do kill "$pid" 2>/dev/null || true; done
  busy_pids=()
}
trap stop_load EXIT

say() { echo "$*" | tee -a "$report"; }
say "stress_suite: $(git -C "$root" rev-parse --short HEAD), $(nproc) cores, load $load busy process(es), $(date -u)"

if [ -n "$file" ]; then
  start_load
  t0=$(date +%s)
  set +e
  (cd "$root" && source ./env.sh && python -m pytest -q -p no:cacheprovider --count "$repeat" "$file") \
    2>&1 | tee "$report.log" | tail -n 3
  status=${PIPESTATUS[0]}
  set -e
  stop_load
  say "$file x$repeat: $(grep -Eo '[0-9]+ (passed|failed)' "$report.log" | paste -sd' ' -), exit $status, $(( $(date +%s) - t0 )) s"
  exit "$status"
fi

failures=0
for ((run = 1; run <= runs; run++)); do
  clone=$(mktemp -d "${TMPDIR:-/tmp}/tdec-stress-XXXXXX")
  git clone --quiet --no-local "$root" "$clone/tdec"
  start_load
  t0=$(date +%s)
  set +e
  (cd "$clone/tdec" && bash .ci/run) > "$clone/ci.log" 2>&1
  status=$?
  set -e
  stop_load
  seconds=$(( $(date +%s) - t0 ))
  counts=$(grep -Eo '[0-9]+ (passed|failed|skipped|error|errors)' "$clone/ci.log" | paste -sd' ' -)
  say "run $run: exit $status, $seconds s with set-up, $counts"
  grep -E '^(FAILED|ERROR) ' "$clone/ci.log" | tee -a "$report" || true
  cp "$clone/ci.log" "$report.run$run.log"
  [ "$status" -eq 0 ] || failures=$((failures + 1))
  [ "$keep" -eq 1 ] || rm -rf "$clone"
done
say "stress_suite: $((runs - failures)) of $runs runs passed (logs: $report.run*.log)"
[ "$failures" -eq 0 ]

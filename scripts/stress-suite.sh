#!/usr/bin/env bash
# Flake hunt: runs the x86 test suite (cargo test --workspace --locked) N times in a row while
# a bounded CPU load (stress-ng) runs beside it, keeps each run's log, and prints how many runs
# failed and which tests. Exits non-zero if any run failed. Not part of CI.
#
#   scripts/stress-suite.sh [--runs N] [--load-cpus N] [--load-seconds S] [--logs DIR] [-- ARGS]
#
# --runs N          suite runs (default 10)
# --load-cpus N     stress-ng CPU workers beside each run (default 2; 0: no load)
# --load-seconds S  the load's own limit per run (default 1800): it stops by itself then, and
#                   is stopped when its run ends or the script exits, whichever comes first
# --logs DIR        where run-<i>.log go (default $CARGO_TARGET_DIR or target, /stress-suite/<time>)
# ARGS              appended to cargo test, e.g. `-- --test control_api` for one test binary
set -euo pipefail
cd "$(dirname "$0")/.."

runs=10
load_cpus=2
load_seconds=1800
logs=""
extra=()
usage() { sed -n '2,14p' "$0" | sed 's/^# \{0,1\}//'; exit "${1:-0}"; }
while [ $# -gt 0 ]; do
  case "$1" in
    --runs) runs=${2:?--runs needs a number}; shift 2 ;;
    --load-cpus) load_cpus=${2:?--load-cpus needs a number}; shift 2 ;;
    --load-seconds) load_seconds=${2:?--load-seconds needs a number}; shift 2 ;;
    --logs) logs=${2:?--logs needs a directory}; shift 2 ;;
    -h|--help) usage 0 ;;
    --) shift; extra=("$@"); break ;;
    *) echo "stress-suite: unknown argument '$1'" >&2; usage 2 >&2 ;;
  esac
done
for n in "$runs" "$load_cpus" "$load_seconds"; do
  [[ "$n" =~ ^[0-9]+$ ]] || { echo "stress-suite: '$n' is not a whole number" >&2; exit 2; }
done
[ "$runs" -ge 1 ] || { echo "stress-suite: --runs must be at least 1" >&2; exit 2; }
[ -n "$logs" ] || logs="${CARGO_TARGET_DIR:-target}/stress-suite/$(date +%Y%m%d-%H%M%S)"
mkdir -p "$logs"

# The suite's own tools (ffmpeg, chromedriver, plyfile, …), as the README's test command does.
bash scripts/install-test-deps.sh
if [ "$load_cpus" -gt 0 ] && ! command -v stress-ng >/dev/null 2>&1; then
  export DEBIAN_FRONTEND=noninteractive
  apt-get install -y -qq stress-ng >/dev/null 2>&1 || { apt-get update -qq && apt-get install -y -qq stress-ng; }
fi

load_pid=""
stop_load() {
  if [ -n "$load_pid" ]; then
    kill "$load_pid" 2>/dev/null || true
    wait "$load_pid" 2>/dev/null || true
    load_pid=""
  fi
}
trap stop_load EXIT
trap 'stop_load; exit 130' INT TERM

# --no-fail-fast: a failing test binary must not hide the results of the others.
test_command=(cargo test --workspace --locked --no-fail-fast)
# Build first, without the load: the runs measure the tests, not the compiler.
echo "stress-suite: building (${test_command[*]} --no-run ${extra[*]})"
"${test_command[@]}" --no-run "${extra[@]}" >"$logs/build.log" 2>&1 || {
  echo "stress-suite: the build failed; see $logs/build.log" >&2
  tail -20 "$logs/build.log" >&2
  exit 1
}

failed_runs=0
declare -A failing=()
for ((run = 1; run <= runs; run++)); do
  log="$logs/run-$run.log"
  if [ "$load_cpus" -gt 0 ]; then
    stress-ng --cpu "$load_cpus" --timeout "${load_seconds}s" --quiet &
    load_pid=$!
  fi
  started=$(date +%s)
  if "${test_command[@]}" "${extra[@]}" >"$log" 2>&1; then outcome=ok; else outcome=FAILED; fi
  took=$(($(date +%s) - started))
  stop_load
  # "binary: test" for each failed test; a test binary that failed without naming a test
  # (it crashed or did not build) by its rerun hint.
  names=$(awk '
    /^ *Running / {
      binary = ($2 == "unittests") ? $3 : $2
      sub(/^.*\//, "", binary); sub(/\.rs$/, "", binary)
    }
    /^ *Doc-tests / { binary = "doc-tests " $2 }
    /^test .* \.\.\. FAILED$/ {
      name = $0; sub(/^test /, "", name); sub(/ \.\.\. FAILED$/, "", name)
      print binary ": " name; named[binary] = 1
    }
    /^error: test failed, to rerun pass/ {
      hint = $0; sub(/^.*pass `/, "", hint); sub(/`.*$/, "", hint)
      if (!(binary in named)) print binary ": (no test named; rerun with " hint ")"
    }' "$log" | sort -u)
  if [ "$outcome" = FAILED ]; then
    failed_runs=$((failed_runs + 1))
    while IFS= read -r name; do
      [ -n "$name" ] && failing["$name"]=$((${failing["$name"]:-0} + 1))
    done <<<"$names"
  fi
  echo "stress-suite: run $run/$runs $outcome in ${took}s (log: $log)"
  [ -z "$names" ] || sed 's/^/    /' <<<"$names"
done

echo
load="stress-ng --cpu $load_cpus"
[ "$load_cpus" -gt 0 ] || load="no extra load"
echo "stress-suite: $runs runs under $load, $failed_runs failed; logs in $logs"
if [ "${#failing[@]}" -gt 0 ]; then
  echo "failing tests (runs failed):"
  for name in "${!failing[@]}"; do echo "  ${failing[$name]}  $name"; done | sort -k2
fi
[ "$failed_runs" -eq 0 ]

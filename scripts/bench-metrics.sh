#!/usr/bin/env bash
# /metrics under load (figures in docs/benchmarks.md): the time of a scrape of /metrics while 64
# keep-alive wrk clients fetch /ports/0/img, beside a GET of /api/v1/status (the daemon's other
# read-only summary, the peer) in the same run, alternating; then both again without load.
# camd runs its simulation (one port at 30 fps) on loopback; every load is bounded in time.
#
# usage: scripts/bench-metrics.sh [SCRAPES [PORTS]]   (default 40 scrapes of each, 1 port)
set -euo pipefail
cd "$(dirname "$0")/.."
scrapes="${1:-40}"
ports="${2:-1}"
for tool in wrk curl; do
  command -v "$tool" >/dev/null || { echo "bench-metrics: $tool is missing (scripts/install-test-deps.sh)"; exit 1; }
done
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target}"
cargo build --release -q -p camd --bin camd
bin="$CARGO_TARGET_DIR/release"
work="$(mktemp -d)"
port=18495
cleanup() {
  [ -n "${wrk_pid:-}" ] && kill "$wrk_pid" 2>/dev/null || true
  [ -n "${camd_pid:-}" ] && kill "$camd_pid" 2>/dev/null || true
  rm -rf "$work"
}
trap cleanup EXIT
"$bin/camd" --http "127.0.0.1:$port" --rtsp off --control "$work/control.sock" --ports "$ports" \
  --log-format json 2>"$work/camd.log" &
camd_pid=$!
for _ in $(seq 100); do
  grep -q 'HTTP server listening' "$work/camd.log" 2>/dev/null && break
  sleep 0.1
done
curl -sf -o /dev/null "http://127.0.0.1:$port/ports/0/img"
base="http://127.0.0.1:$port"

# Times (ms) of `scrapes` alternating GETs of /metrics and /api/v1/status, into two files.
measure() {
  : >"$work/metrics.ms"
  : >"$work/status.ms"
  for _ in $(seq "$scrapes"); do
    curl -s -o /dev/null -w '%{time_total}\n' "$base/metrics" | awk '{print $1 * 1000}' >>"$work/metrics.ms"
    curl -s -o /dev/null -w '%{time_total}\n' "$base/api/v1/status" | awk '{print $1 * 1000}' >>"$work/status.ms"
  done
}
# p50, p99 and max of a file of numbers.
summary() {
  sort -n "$1" | awk '{a[NR] = $1} END {
    p50 = a[int((NR + 1) / 2)]; i = int(NR * 0.99 + 0.999); if (i < 1) i = 1; if (i > NR) i = NR
    printf "p50 %.2f ms, p99 %.2f ms, max %.2f ms", p50, a[i], a[NR] }'
}
median() { sort -n "$1" | awk '{a[NR] = $1} END {print a[int((NR + 1) / 2)]}'; }
report() {
  local m s
  m=$(median "$work/metrics.ms")
  s=$(median "$work/status.ms")
  echo "  /metrics:       $(summary "$work/metrics.ms")"
  echo "  /api/v1/status: $(summary "$work/status.ms")"
  awk -v m="$m" -v s="$s" 'BEGIN { printf "  median ratio /metrics : /api/v1/status = %.2f\n", m / s }'
}

echo "== $scrapes scrapes each, $ports simulated port(s) at 30 fps, no other load"
measure
report
echo "== the same during 64 keep-alive clients on /ports/0/img (wrk, 2 threads)"
wrk -t2 -c64 -d120s "$base/ports/0/img" >"$work/wrk.txt" 2>&1 &
wrk_pid=$!
sleep 2
measure
kill "$wrk_pid" 2>/dev/null || true
wait "$wrk_pid" 2>/dev/null || true
wrk_pid=
report
echo "  metrics body: $(curl -s "$base/metrics" | wc -c) bytes, $(curl -s "$base/metrics" | grep -vc '^#') samples"

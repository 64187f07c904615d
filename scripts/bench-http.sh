#!/usr/bin/env bash
# HTTP image benchmark (figures in docs/benchmarks.md): requests/s of camd's /ports/0/img with 1, 16
# and 64 concurrent keep-alive clients and 16 clients that open a connection per request (wrk),
# beside nginx serving the same JPEG as a static file in the same run: ROUNDS alternating runs
# of each per client count, medians and the median of the per-round ratios; one client both with
# server and client pinned (same core, other core) and unpinned (see below). Then MJPEG latency
# from the compressor-done interrupt to the last byte at 16 local clients at 30 fps (p50/p99,
# three runs). camd runs one simulated port, and for the requests/s runs at 2 fps: its simulated
# FPGA encodes JPEGs on the CPU (≈ 0.35 core per port at 30 fps), which a real camera's FPGA
# does not, and which would take the CPU from both servers alike. Loopback only; every load is
# bounded in time.
#
# usage: scripts/bench-http.sh [SECONDS_PER_RUN [ROUNDS]]   (default 3 s, 5 rounds)
set -euo pipefail
cd "$(dirname "$0")/.."
secs="${1:-3}"
rounds="${2:-5}"
for tool in wrk nginx curl; do
  command -v "$tool" >/dev/null || { echo "bench-http: $tool is missing (scripts/install-test-deps.sh)"; exit 1; }
done
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target}"
cargo build --release -q -p camd --bin camd --example mjpeg_latency
bin="$CARGO_TARGET_DIR/release"
work="$(mktemp -d)"
camd_port=18493
nginx_port=18494
cleanup() {
  [ -n "${camd_pid:-}" ] && kill "$camd_pid" 2>/dev/null || true
  [ -f "$work/nginx.pid" ] && kill "$(cat "$work/nginx.pid")" 2>/dev/null || true
  rm -rf "$work"
}
trap cleanup EXIT

start_camd() {
  [ -n "${camd_pid:-}" ] && { kill "$camd_pid"; wait "$camd_pid" 2>/dev/null || true; }
  : >"$work/camd.log"
  "$bin/camd" --http "127.0.0.1:$camd_port" --fps "$1" --ports 1 --log-format json 2>"$work/camd.log" &
  camd_pid=$!
  for _ in $(seq 100); do
    grep -q 'HTTP server listening' "$work/camd.log" 2>/dev/null && break
    sleep 0.1
  done
}
start_camd 2
curl -sf -o "$work/frame.jpg" "http://127.0.0.1:$camd_port/ports/0/img?exif=1"
size=$(stat -c %s "$work/frame.jpg")

mkdir -p "$work/www"
cp "$work/frame.jpg" "$work/www/frame.jpg"
cat >"$work/nginx.conf" <<CONF
worker_processes 2;
pid $work/nginx.pid;
error_log $work/nginx-error.log;
events { worker_connections 1024; }
http {
  access_log off;
  sendfile on;
  tcp_nopush on;
  keepalive_requests 1000000;
  client_body_temp_path $work/tmp; proxy_temp_path $work/tmp; fastcgi_temp_path $work/tmp;
  uwsgi_temp_path $work/tmp; scgi_temp_path $work/tmp;
  server {
    listen 127.0.0.1:$nginx_port;
    root $work/www;
    add_header Cache-Control no-store;
  }
}
CONF
mkdir -p "$work/tmp"
# nginx's workers run unprivileged: the document root must be readable by them (mktemp -d is
# 0700), or nginx answers 403 with a tiny page and the comparison is void.
chmod 755 "$work" "$work/www"
chmod 644 "$work/www/frame.jpg"
nginx -c "$work/nginx.conf"
sleep 0.5
# Both servers must answer 200 with a JPEG of this size (camd's newest frame varies by a few
# per cent with the sensor noise), or the figures mean nothing.
for url in "http://127.0.0.1:$nginx_port/frame.jpg" "http://127.0.0.1:$camd_port/ports/0/img"; do
  read -r code bytes < <(curl -s -o /dev/null -w '%{http_code} %{size_download}\n' "$url")
  if [ "$code" != 200 ] || [ $(( bytes * 20 )) -lt $(( size * 19 )) ] || [ $(( bytes * 20 )) -gt $(( size * 21 )) ]; then
    echo "bench-http: $url answered $code with $bytes bytes, expected 200 with about $size"
    exit 1
  fi
done

# rps THREADS CONNECTIONS URL [CPU]: wrk's req/s, wrk pinned to CPU if given; wrk_extra: more
# wrk arguments.
wrk_extra=()
rps() {
  local pin=()
  [ -n "${4:-}" ] && pin=(taskset -c "$4")
  "${pin[@]}" wrk "${wrk_extra[@]}" -t "$1" -c "$2" -d "${secs}s" "$3" 2>/dev/null | awk '/Requests\/sec/ {print $2}'
}
median() { sort -g | awk '{v[NR] = $1} END {printf "%.2f", NR % 2 ? v[(NR + 1) / 2] : (v[NR / 2] + v[NR / 2 + 1]) / 2}'; }
# Puts both servers (every camd thread, every nginx worker) on CPUs $1.
pin_servers() {
  taskset -a -p -c "$1" "$camd_pid" >/dev/null
  for w in $(pgrep -P "$(cat "$work/nginx.pid")"); do taskset -p -c "$1" "$w" >/dev/null; done
}
# measure LABEL THREADS CONNECTIONS [CLIENT_CPU]: alternating rounds, medians, ratio.
measure() {
  : >"$work/a"; : >"$work/b"; : >"$work/r"
  for _ in $(seq "$rounds"); do
    a=$(rps "$2" "$3" "http://127.0.0.1:$camd_port/ports/0/img" "${4:-}")
    b=$(rps "$2" "$3" "http://127.0.0.1:$nginx_port/frame.jpg" "${4:-}")
    echo "$a" >>"$work/a"; echo "$b" >>"$work/b"
    awk -v a="$a" -v b="$b" 'BEGIN {printf "%.2f\n", a/b}' >>"$work/r"
  done
  printf '%-22s %14s %14s %8s (%s)\n' "$1" "$(median <"$work/a")" "$(median <"$work/b")" \
    "$(median <"$work/r")" "$(paste -sd' ' "$work/r")"
}
echo "JPEG of $size bytes (camd: newest frame of port 0, 640x480 q90, with Exif); $rounds rounds of ${secs} s"
printf '%-22s %14s %14s %8s %s\n' clients camd_req/s nginx_req/s ratio "(per-round ratios)"
# One client is a ping-pong of wake-ups, and its rate depends mostly on whether the scheduler
# puts server and client on the same core (no cross-CPU wake-up; ≈ 5× faster on the VM) —
# a placement that, once taken, persists for the connection. Unpinned, that is a coin toss
# per run; pinned, both servers are measured in both placements.
all_cpus="0-$(( $(nproc) - 1 ))"
if [ "$(nproc)" -ge 2 ]; then
  pin_servers 0
  measure "1 (same core)" 1 1 0
  measure "1 (other core)" 1 1 1
  pin_servers "$all_cpus"
fi
measure "1 (unpinned)" 1 1
measure 16 2 16
measure 64 2 64
# Scripts written for Elphel cameras often fetch each image on a new connection (wget, curl):
# that costs an accept and a connection set-up per request.
wrk_extra=(-H "Connection: close")
measure "16 (connection each)" 2 16
wrk_extra=()
start_camd 30
sleep 1
for _ in 1 2 3; do
  "$bin/examples/mjpeg_latency" "127.0.0.1:$camd_port" /ports/0/mjpeg 16 150
done

#!/usr/bin/env bash
# Glass-to-client latency over an emulated GbE link: camd (release build, simulation) in a
# network namespace of its own, the client in another, joined by a veth pair shaped to
# 1 Gbit/s each way (tc tbf). For every frame: the time its last byte reached the client
# minus the camera's compression-done time (the FPGA timestamp), p50/p99/max, for
#   rtsp-early   camd's RTSP, each frame sent while the compressor writes it (the default)
#   rtsp-done    camd's RTSP with [rtsp] while_compressing = false (sent once complete)
#   mjpeg        camd's HTTP MJPEG (sent once complete)
#   gst-peer     GStreamer's RTSP server (gst-rtsp-server + rtpjpegpay, scripts/latency_peer.py)
#                in camd's namespace, serving the JPEGs it reads from camd's MJPEG stream
# Needs root (ip netns), tc, python3 and, for the peer, Debian's python3-gi with
# gir1.2-gst-rtsp-server-1.0. Not part of CI; figures go in docs/benchmarks.md.
#
#   scripts/bench-latency.sh [--fps N (6)] [--frames N (300)] [--cases "rtsp-early mjpeg ..."]
#                            [--logs DIR (camd's log of each case kept as DIR/CASE.log, and
#                             each frame's completion time and latency, µs, as DIR/CASE.frames)]
#
# 6 fps is the highest rate at which the simulation's CPU JPEG encoder (≈ 100 ms a frame at
# 1920×1088) still lands every frame progressively.
set -euo pipefail
cd "$(dirname "$0")/.."

fps=6
frames=300
cases="rtsp-early rtsp-done mjpeg gst-peer"
logs=
while [ $# -gt 0 ]; do
  case "$1" in
    --fps) fps=${2:?}; shift 2 ;;
    --frames) frames=${2:?}; shift 2 ;;
    --cases) cases=${2:?}; shift 2 ;;
    --logs) logs=${2:?}; mkdir -p "$logs"; shift 2 ;;
    -h|--help) sed -n '2,16p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "bench-latency: unknown argument '$1'" >&2; exit 2 ;;
  esac
done
[ "$(id -u)" = 0 ] || { echo "bench-latency: needs root (network namespaces)" >&2; exit 2; }

cargo build --release --locked --bin camd
camd="${CARGO_TARGET_DIR:-target}/release/camd"

cam=camd-bench-cam
cli=camd-bench-cli
cam_ip=10.77.0.1
work=$(mktemp -d)
pids=()
stop_all() {
  for pid in "${pids[@]}"; do kill "$pid" 2>/dev/null || true; done
  for pid in "${pids[@]}"; do wait "$pid" 2>/dev/null || true; done
  pids=()
}
cleanup() {
  stop_all
  ip netns del "$cam" 2>/dev/null || true
  ip netns del "$cli" 2>/dev/null || true
  rm -rf "$work"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

# The link: veth pair, 1 Gbit/s token buckets (16 KiB burst: about 11 full frames of the
# wire) on both ends, queues deep enough for several camera frames.
ip netns del "$cam" 2>/dev/null || true
ip netns del "$cli" 2>/dev/null || true
ip netns add "$cam"
ip netns add "$cli"
ip link add cbl0 netns "$cam" type veth peer name cbl1 netns "$cli"
ip -n "$cam" addr add "$cam_ip/24" dev cbl0
ip -n "$cli" addr add 10.77.0.2/24 dev cbl1
for ns in "$cam" "$cli"; do ip -n "$ns" link set lo up; done
ip -n "$cam" link set cbl0 up
ip -n "$cli" link set cbl1 up
tc -n "$cam" qdisc add dev cbl0 root tbf rate 1gbit burst 16kb limit 8mb
tc -n "$cli" qdisc add dev cbl1 root tbf rate 1gbit burst 16kb limit 8mb

start_camd() { # while_compressing
  cat > "$work/camd.toml" <<EOF
[sim]
circbuf_bytes = 268435456
[params]
WOI_LEFT = 0
WOI_TOP = 0
WOI_WIDTH = 1920
WOI_HEIGHT = 1088
DCM_HOR = 1
DCM_VERT = 1
QUALITY = 90
[rtsp]
while_compressing = $1
EOF
  ip netns exec "$cam" "$camd" --config "$work/camd.toml" --ports 1 --fps "$fps" \
    --http "$cam_ip:8393" --rtsp "$cam_ip:8554" --control "$work/control.sock" \
    > "$work/camd.log" 2>&1 &
  pids+=($!)
  for _ in $(seq 100); do
    if ip netns exec "$cli" curl -sf "http://$cam_ip:8393/ports/0/meta" -o "$work/meta.json"; then
      # The simulated compressor's pixel work stands in for the FPGA's logic: under
      # SCHED_IDLE it runs only on CPU time nobody else wants, so it never delays camd's
      # threads or the peer's, as the FPGA never would.
      for task in /proc/"${pids[-1]}"/task/*; do
        if grep -q '^sim-cmprs' "$task/comm" 2>/dev/null; then
          chrt --idle -p 0 "${task##*/}"
        fi
      done
      return 0
    fi
    sleep 0.2
  done
  echo "bench-latency: camd did not start:" >&2
  cat "$work/camd.log" >&2
  exit 1
}

client() {
  local dump=()
  if [ -n "$logs" ]; then dump=(--dump "$logs/$case.frames"); fi
  ip netns exec "$cli" timeout 300 python3 scripts/latency_client.py "$@" --frames "$frames" "${dump[@]}"
}

# What the camera does at this rate: frames per second compressed and their size.
camera_figures() {
  ip netns exec "$cli" curl -sf "http://$cam_ip:8393/api/v1/status" > "$work/status.json"
  ip netns exec "$cli" curl -sf "http://$cam_ip:8393/ports/0/meta" > "$work/meta.json"
  python3 - "$work/status.json" "$work/meta.json" <<'EOF'
import json, sys
status, meta = (json.load(open(p)) for p in sys.argv[1:3])
port = status["ports"][0] if isinstance(status.get("ports"), list) else {}
print(json.dumps({"fps": port.get("fps"), "jpeg_kib": round(meta.get("file_bytes", 0) / 1024),
                  "early_frames": status.get("early_frames")}))
EOF
}

echo "bench-latency: $(date -u +%Y-%m-%d) fps=$fps frames=$frames 1920x1088 q90, 1 Gbit/s veth"
for case in $cases; do
  case "$case" in
    rtsp-early) start_camd true
      result=$(client rtsp "rtsp://$cam_ip:8554/ports/0" --meta "http://$cam_ip:8393") ;;
    rtsp-done) start_camd false
      result=$(client rtsp "rtsp://$cam_ip:8554/ports/0" --meta "http://$cam_ip:8393") ;;
    mjpeg) start_camd true
      result=$(client mjpeg "http://$cam_ip:8393/ports/0/mjpeg") ;;
    gst-peer) start_camd true
      ip netns exec "$cam" /usr/bin/python3 scripts/latency_peer.py \
        --source "http://$cam_ip:8393/ports/0/mjpeg" --listen "$cam_ip" --port 8555 \
        --log "$work/peer.log" > "$work/peer.out" 2>&1 &
      pids+=($!)
      for _ in $(seq 50); do grep -q serving "$work/peer.out" 2>/dev/null && break; sleep 0.2; done
      result=$(client rtsp "rtsp://$cam_ip:8555/peer" --peer-log "$work/peer.log") ;;
    *) echo "bench-latency: unknown case '$case'" >&2; exit 2 ;;
  esac
  echo "$case $result camera=$(camera_figures)"
  stop_all
  if [ -n "$logs" ]; then cp "$work/camd.log" "$logs/$case.log"; fi
done

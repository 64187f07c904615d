#!/usr/bin/env bash
# Recording benchmarks (release build, simulation; not part of CI). Prints Markdown rows for
# docs/benchmarks.md.
#
#   bash scripts/bench-record.sh [--fps F] [--seconds S] [--dir DIR] [--only a|b]
#
# (a) camd recording all four ports for S seconds (default 60) at F fps (default 20, what the
#     simulation sustains on four ports here): frames written, skipped by the compressor,
#     dropped by the writer, and the writer threads' CPU per recorded MB (record_status's
#     writer_cpu_ms: each thread's own CPU clock, so the simulation's load does not blur it);
# (b) the writer alone (benches/record_writer.rs, frames from memory) beside dd writing the same
#     volume with the same block size onto the same filesystem (DIR, default /var/tmp), both
#     fsynced at the end; bytes/s and CPU seconds per GB of each, and their ratios.
set -euo pipefail
cd "$(dirname "$0")/.."
fps=20
seconds=60
dir=/var/tmp
only=all
while [ $# -gt 0 ]; do
  case "$1" in
    --fps) fps=$2; shift 2 ;;
    --seconds) seconds=$2; shift 2 ;;
    --dir) dir=$2; shift 2 ;;
    --only) only=$2; shift 2 ;;
    *) echo "unknown argument $1" >&2; exit 2 ;;
  esac
done

cargo build --release -p camd --bin camd --quiet
work=$(mktemp -d "$dir/camd-bench-record.XXXXXX")
camd_pid=
cleanup() {
  [ -n "$camd_pid" ] && kill "$camd_pid" 2>/dev/null && wait "$camd_pid" 2>/dev/null
  rm -rf "$work"
}
trap cleanup EXIT


# ---- (a) camd recording four ports ----
if [ "$only" != b ]; then
mkdir -p "$work/root"
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
target/release/camd --sim --ports 4 --fps "$fps" --http "127.0.0.1:$port" --rtsp off \
  --control "$work/control.sock" --record-root "$work/root" --log-format json \
  2> "$work/camd.log" &
camd_pid=$!
api="http://127.0.0.1:$port/api/v1"
for _ in $(seq 100); do
  curl -sf "$api/status" > /dev/null && break
  sleep 0.2
done
sleep 5 # the ring fills, the rates settle
curl -sf -X POST "$api/record" -d "{\"op\":\"record_start\",\"dir\":\"bench\",\"duration_ms\":$((seconds * 1000))}" > /dev/null
for _ in $(seq $((seconds * 10 + 600))); do
  state=$(curl -sf "$api/record" | python3 -c 'import json,sys; r=json.load(sys.stdin)["recordings"]; print(r[-1]["state"])')
  [ "$state" != recording ] && break
  sleep 0.1
done
report=$(curl -sf "$api/record")
python3 - "$report" "$fps" "$seconds" <<'PY'
import json, sys
report, fps, seconds = json.loads(sys.argv[1]), sys.argv[2], sys.argv[3]
rec = report["recordings"][-1]
frames = sum(p["frames_written"] for p in rec["ports"])
skipped = sum(p["skipped"]["count"] for p in rec["ports"])
dropped = sum(p["dropped"]["count"] for p in rec["ports"])
mb = sum(p["bytes"] for p in rec["ports"]) / 1e6
cpu_ms = sum(p["writer_cpu_ms"] for p in rec["ports"])
print(f"(a) 4 ports, {fps} fps, {seconds} s: state {rec['state']}, {frames} frames written, "
      f"{skipped} skipped by the compressor, {dropped} dropped; {mb:.1f} MB ({mb / float(seconds):.2f} MB/s)")
print(f"    writer threads' CPU {cpu_ms / 1000:.3f} s = {cpu_ms / mb:.3f} ms per MB recorded "
      f"({cpu_ms / 1000 / float(seconds) * 100:.2f} % of a core)")
PY
kill "$camd_pid"; wait "$camd_pid" 2>/dev/null || true; camd_pid=
fi
[ "$only" = a ] && exit 0

# ---- (b) the writer alone beside dd ----
frames=2000
kib=300
writer=$(cargo bench -p camd --bench record_writer --quiet -- --dir "$work" --frames "$frames" --frame-kib "$kib" 2>/dev/null | tail -1)
TIMEFORMAT='%R %U %S'
dd_times=$( { time dd if=/dev/zero of="$work/dd.bin" bs="${kib}K" count="$frames" conv=fsync status=none; } 2>&1 )
rm -f "$work/dd.bin"
python3 - "$writer" "$dd_times" "$frames" "$kib" "$work" <<'PY'
import json, sys
w = json.loads(sys.argv[1])
real, user, sys_ = map(float, sys.argv[2].split())
frames, kib = int(sys.argv[3]), int(sys.argv[4])
dd_bytes = frames * kib * 1024
dd_mbs = dd_bytes / real / 1e6
dd_cpu = (user + sys_) / (dd_bytes / 1e9)
print(f"(b) {frames} frames of {kib} KiB onto {sys.argv[5].rsplit('/', 1)[0]}:")
print(f"    camd writer {w['mb_per_s']:.0f} MB/s, {w['cpu_s_per_gb']:.3f} CPU s/GB; "
      f"dd {dd_mbs:.0f} MB/s, {dd_cpu:.3f} CPU s/GB; ratios: throughput {w['mb_per_s'] / dd_mbs:.2f}, CPU {w['cpu_s_per_gb'] / dd_cpu:.2f}")
PY

#!/usr/bin/env python3
"""Glass-to-client latency of one stream, as the client sees it: for every frame, the time
its last byte arrived minus the time the camera's compressor completed it (the FPGA's
compression-done timestamp; camd's simulated camera clock is this machine's clock, shared by
every network namespace). Used by scripts/bench-latency.sh; prints one JSON line.

  latency_client.py rtsp  rtsp://HOST:PORT/ports/0 --meta http://HOST:PORT --frames N
  latency_client.py mjpeg http://HOST:PORT/ports/0/mjpeg --frames N
  latency_client.py rtsp  rtsp://HOST:PORT/peer --peer-log FILE --frames N
  (any mode: --dump FILE writes each frame's completion time and latency, µs)

rtsp: TCP-interleaved RTP/JPEG; a frame has arrived with its marker packet. Its completion
time comes from camd's /ports/0/meta?frame=F, matched by RTP time (camd's RTP time is the
frame's camera timestamp at 90 kHz), or for a peer server from the log it wrote of each JPEG
it was handed, matched by the first bytes of the scan.
mjpeg: multipart parts; a frame has arrived with its last body byte; X-Compressed-Us says
when it was completed.
"""

import argparse
import http.client
import json
import socket
import sys
import time
from urllib.parse import urlparse

import mjpeg_parts

KEY_BYTES = 48


def now_us():
    return time.time_ns() // 1000


def percentile(values, p):
    s = sorted(values)
    if not s:
        return None
    k = min(len(s) - 1, max(0, int(round(p / 100 * (len(s) - 1)))))
    return s[k]


class Rtsp:
    def __init__(self, url):
        u = urlparse(url)
        self.url = url
        self.sock = socket.create_connection((u.hostname, u.port or 554), timeout=10)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.buf = bytearray()
        self.cseq = 0
        self.session = None

    def request(self, method, url, headers=()):
        self.cseq += 1
        lines = [f"{method} {url} RTSP/1.0", f"CSeq: {self.cseq}"]
        if self.session:
            lines.append(f"Session: {self.session}")
        lines.extend(headers)
        self.sock.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
        while True:
            head_end = self.buf.find(b"\r\n\r\n")
            if head_end >= 0 and not self.buf.startswith(b"$"):
                head = self.buf[:head_end].decode()
                length = 0
                for line in head.split("\r\n")[1:]:
                    name, _, value = line.partition(":")
                    if name.strip().lower() == "content-length":
                        length = int(value)
                    if name.strip().lower() == "session":
                        self.session = value.strip().split(";")[0]
                total = head_end + 4 + length
                if len(self.buf) >= total:
                    status = head.split(" ", 2)[1]
                    body = bytes(self.buf[head_end + 4 : total])
                    del self.buf[:total]
                    if status != "200":
                        raise SystemExit(f"{method}: {head.splitlines()[0]}")
                    return head, body
            self._fill()

    def _fill(self):
        chunk = self.sock.recv(1 << 20)
        if not chunk:
            raise SystemExit("the server closed the connection")
        self.buf += chunk

    def play(self):
        _, sdp = self.request("DESCRIBE", self.url, ["Accept: application/sdp"])
        control = "stream=0"
        for line in sdp.decode().splitlines():
            if line.startswith("a=control:") and line != "a=control:*":
                control = line.split(":", 1)[1]
        setup_url = control if control.startswith("rtsp://") else self.url.rstrip("/") + "/" + control
        self.request("SETUP", setup_url, ["Transport: RTP/AVP/TCP;unicast;interleaved=0-1"])
        self.request("PLAY", self.url, ["Range: npt=0.000-"])

    def frames(self):
        """Yields (rtp_time, scan key, arrival µs) per frame, at its marker packet."""
        key = None
        while True:
            while len(self.buf) < 4 or self.buf[0] != 0x24:
                if len(self.buf) >= 4 and self.buf[0] != 0x24:
                    # An RTSP message between packets (keep-alive answers): skip it.
                    end = self.buf.find(b"\r\n\r\n")
                    if end < 0:
                        self._fill()
                        continue
                    del self.buf[: end + 4]
                    continue
                self._fill()
            length = int.from_bytes(self.buf[2:4], "big")
            if len(self.buf) < 4 + length:
                self._fill()
                continue
            channel = self.buf[1]
            packet = bytes(self.buf[4 : 4 + length])
            del self.buf[: 4 + length]
            if channel != 0 or len(packet) < 20:
                continue
            arrived = now_us()
            marker = packet[1] & 0x80
            rtp_time = int.from_bytes(packet[4:8], "big")
            payload = packet[12:]
            offset = int.from_bytes(payload[1:4], "big")
            data = payload[8:]
            if offset == 0:
                if payload[5] >= 128:
                    qlen = int.from_bytes(data[2:4], "big")
                    data = data[4 + qlen :]
                key = data[:KEY_BYTES]
            if marker:
                yield rtp_time, key, arrived
                key = None


def rtsp_latencies(args):
    client = Rtsp(args.url)
    client.play()
    got = []
    for i, frame in enumerate(client.frames()):
        if i >= args.skip:
            got.append(frame)
        if len(got) >= args.frames:
            break
    client.sock.close()
    done = {}
    if args.peer_log:
        with open(args.peer_log) as f:
            for line in f:
                key_hex, compressed_us = line.split()[:2]
                done[bytes.fromhex(key_hex)] = int(compressed_us)
        pairs = [(done.get(key), arrived) for _, key, arrived in got]
    else:
        meta = urlparse(args.meta)
        conn = http.client.HTTPConnection(meta.hostname, meta.port, timeout=10)

        def get(path):
            conn.request("GET", path)
            reply = conn.getresponse()
            body = reply.read()
            return json.loads(body) if reply.status == 200 else None

        wanted = {rtp for rtp, _, _ in got}
        newest = get("/ports/0/meta")["frame"]
        frame = newest
        # Back from the newest frame until every frame received is found; frames the
        # compressor skipped answer 404, and the walk ends where the ring was overwritten.
        while wanted - done.keys() and frame >= 0:
            conn.request("GET", f"/ports/0/meta?frame={frame}")
            reply = conn.getresponse()
            body = json.loads(reply.read() or b"null")
            frame -= 1
            if reply.status == 200:
                done[(body["timestamp_us"] * 90_000 // 1_000_000) % (1 << 32)] = body["compressed_us"]
            elif isinstance(body, dict) and body.get("error") == "overwritten":
                break
        pairs = [(done.get(rtp), arrived) for rtp, _, arrived in got]
    return pairs


def mjpeg_latencies(args):
    pairs = []
    for seen, (headers, _, arrived) in enumerate(mjpeg_parts.parts(args.url), 1):
        if seen > args.skip:
            pairs.append((int(headers["x-compressed-us"]), arrived))
        if len(pairs) >= args.frames:
            break
    return pairs


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("mode", choices=["rtsp", "mjpeg"])
    ap.add_argument("url")
    ap.add_argument("--meta", help="camd's HTTP base, for frame completion times")
    ap.add_argument("--peer-log", help="a peer server's log of the JPEGs it was handed")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--skip", type=int, default=10, help="frames not counted at the start")
    ap.add_argument("--dump", help="write each frame's completion time and latency (µs) here")
    args = ap.parse_args()
    pairs = rtsp_latencies(args) if args.mode == "rtsp" else mjpeg_latencies(args)
    latencies = [(arrived - done) / 1000 for done, arrived in pairs if done is not None]
    if args.dump:
        with open(args.dump, "w") as f:
            for done, arrived in pairs:
                if done is not None:
                    f.write(f"{done} {arrived - done}\n")
    span_s = (pairs[-1][1] - pairs[0][1]) / 1e6 if len(pairs) > 1 else 0
    unmatched = sum(1 for done, _ in pairs if done is None)
    print(
        json.dumps(
            {
                "frames": len(latencies),
                "received_fps": round((len(pairs) - 1) / span_s, 1) if span_s else None,
                "unmatched": unmatched,
                "p50_ms": percentile(latencies, 50),
                "p90_ms": percentile(latencies, 90),
                "p99_ms": percentile(latencies, 99),
                "max_ms": max(latencies) if latencies else None,
                "min_ms": min(latencies) if latencies else None,
            }
        )
    )
    return 0 if latencies else 1


if __name__ == "__main__":
    sys.exit(main())

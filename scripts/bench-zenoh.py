#!/usr/bin/env python3
"""Zenoh publishing beside HTTP MJPEG, in one run of camd (release build, simulation, loopback).

  scripts/bench-zenoh.py [--camd target/release/camd] [--fps 10] [--seconds 20]

Phases, each --seconds long, on one camd with [zenoh] as a peer on 127.0.0.1:
  idle     no client at all: camd's own CPU (the simulated sensors and compressor included)
  zenoh    one Zenoh subscriber (this script, Python eclipse-zenoh) of all four ports'
           CompressedImage topics
  mjpeg    one HTTP client reading all four ports' MJPEG streams
  both     both at once: images/s and MB/s of each path side by side
For each: images/s and MB/s received, and the CPU time (utime + stime from /proc, per thread)
of each path's own threads per image delivered — Zenoh: camd's publisher runtime (`camd-zenoh`)
and Zenoh's own threads; MJPEG: the `camd-http-N` threads. Prints a
Markdown table for docs/benchmarks.md. Not part of CI.
"""

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mjpeg_parts import parts  # noqa: E402

IMAGE_KEY = "0/camd/port{}/image/compressed/sensor_msgs::msg::dds_::CompressedImage_/**"


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


ZENOH_THREADS = ("camd-zenoh", "acc-", "app-", "net-", "rx-", "tx-")


def thread_cpu(pid):
    """camd's CPU seconds (utime + stime) by path: `zenoh` (camd's publisher runtime and
    Zenoh's own threads), `http` (the camd-http-N threads), `all` (the whole process)."""
    out = {"zenoh": 0.0, "http": 0.0, "all": 0.0}
    tick = os.sysconf("SC_CLK_TCK")
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            name = (task / "comm").read_text().strip()
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # the thread ended
        seconds = (int(fields[11]) + int(fields[12])) / tick
        out["all"] += seconds
        if name.startswith(ZENOH_THREADS):
            out["zenoh"] += seconds
        elif name.startswith("camd-http"):
            out["http"] += seconds
    return out


class Counter:
    def __init__(self):
        self.lock = threading.Lock()
        self.images = 0
        self.bytes = 0
        self.on = False

    def add(self, n):
        with self.lock:
            if self.on:
                self.images += 1
                self.bytes += n

    def take(self):
        with self.lock:
            out = (self.images, self.bytes)
            self.images = self.bytes = 0
            return out


def mjpeg_reader(http, port, counter, stop):
    for _headers, body, _arrived in parts(f"http://{http}/ports/{port}/mjpeg"):
        counter.add(len(body))
        if stop.is_set():
            return


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--camd", default="target/release/camd")
    ap.add_argument("--fps", type=float, default=10.0)
    ap.add_argument("--seconds", type=float, default=20.0)
    args = ap.parse_args()
    zport, hport = free_port(), free_port()
    work = tempfile.mkdtemp(prefix="bench-zenoh-")
    config = Path(work, "camd.toml")
    config.write_text(
        f'[http]\nlisten = "127.0.0.1:{hport}"\n[rtsp]\nenabled = false\n'
        f'[control]\nsocket = "{work}/control.sock"\n'
        f'[zenoh]\nenabled = true\nmode = "peer"\nlisten = ["tcp/127.0.0.1:{zport}"]\n'
        'topics = ["image"]\n'
    )
    camd = subprocess.Popen([args.camd, "--config", str(config), "--fps", str(args.fps)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    http = f"127.0.0.1:{hport}"
    try:
        for _ in range(200):
            try:
                urllib.request.urlopen(f"http://{http}/api/v1/status", timeout=1).read()
                break
            except OSError:
                time.sleep(0.1)
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{zport}"]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        session = zenoh.open(conf)
        zc, mc = Counter(), Counter()
        subs = []
        stop = threading.Event()
        readers = []

        def phase(name, zenoh_on, mjpeg_on):
            if zenoh_on and not subs:
                for port in range(4):
                    subs.append(session.declare_subscriber(
                        IMAGE_KEY.format(port), lambda s: zc.add(len(s.payload))))
            if not zenoh_on:
                while subs:
                    subs.pop().undeclare()
            if mjpeg_on and not readers:
                stop.clear()
                for port in range(4):
                    t = threading.Thread(target=mjpeg_reader, args=(http, port, mc, stop), daemon=True)
                    t.start()
                    readers.append(t)
            if not mjpeg_on and readers:
                stop.set()
                for t in readers:
                    t.join(timeout=15)
                readers.clear()
            time.sleep(2.0)  # settle: streams started, the first frames through
            zc.take(), mc.take()
            zc.on = mc.on = True
            cpu0, t0 = thread_cpu(camd.pid), time.monotonic()
            time.sleep(args.seconds)
            cpu1, t1 = thread_cpu(camd.pid), time.monotonic()
            zc.on = mc.on = False
            return {"phase": name, "seconds": t1 - t0,
                    "cpu": {k: cpu1[k] - cpu0[k] for k in cpu0},
                    "zenoh": zc.take(), "mjpeg": mc.take()}

        results = [phase("idle", False, False), phase("zenoh", True, False),
                   phase("mjpeg", False, True), phase("both", True, True)]
        stop.set()
        session.close()
    finally:
        camd.terminate()
        camd.wait(timeout=30)
    print(f"camd {args.camd}, {args.fps} fps configured, 4 ports, {args.seconds:.0f} s per phase\n")
    print("| phase | Zenoh images/s | Zenoh MB/s | MJPEG images/s | MJPEG MB/s | camd CPU % (all threads) "
          "| Zenoh threads CPU ms per image | HTTP threads CPU ms per image |")
    print("|---|---|---|---|---|---|---|---|")
    for r in results:
        s = r["seconds"]
        zi, zb = r["zenoh"]
        mi, mb = r["mjpeg"]
        cpu = r["cpu"]
        zper = f"{cpu['zenoh'] / zi * 1000:.3f}" if zi else f"({cpu['zenoh'] * 1000:.0f} ms, no subscriber)"
        hper = f"{cpu['http'] / mi * 1000:.3f}" if mi else "—"
        print(f"| {r['phase']} | {zi / s:.1f} | {zb / s / 1e6:.2f} | {mi / s:.1f} | {mb / s / 1e6:.2f} | "
              f"{cpu['all'] / s * 100:.1f} | {zper} | {hper} |")


if __name__ == "__main__":
    main()

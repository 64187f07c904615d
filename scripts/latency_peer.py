#!/usr/bin/python3
"""The peer of scripts/bench-latency.sh: GStreamer's own RTSP server (gst-rtsp-server, through
Debian's python3-gi) serving the JPEG sequence camd compresses, with `rtpjpegpay` — what one
would put in front of a camera that only gives JPEGs. It reads camd's MJPEG stream (each part
once camd has it complete), pushes every JPEG into `appsrc`, and logs for each one the first
bytes of its scan and camd's compression-done time, so the client can tell when the frame it
received was compressed.

  latency_peer.py --source http://127.0.0.1:8393/ports/0/mjpeg --listen 10.77.0.1 \
                  --port 8555 --log FILE
"""

import argparse
import sys
import threading

import gi

gi.require_version("Gst", "1.0")
gi.require_version("GstRtspServer", "1.0")
from gi.repository import GLib, Gst, GstRtspServer  # noqa: E402

import mjpeg_parts  # noqa: E402

KEY_BYTES = 48


def scan_start(jpeg):
    """Offset of the entropy-coded data: after the SOS segment."""
    i = 2
    while i + 4 <= len(jpeg):
        if jpeg[i] != 0xFF:
            return None
        marker = jpeg[i + 1]
        length = int.from_bytes(jpeg[i + 2 : i + 4], "big")
        if marker == 0xDA:
            return i + 2 + length
        i += 2 + length
    return None


class Source:
    """camd's MJPEG parts, pushed into whichever appsrc is playing."""

    def __init__(self, url, log):
        self.url = url
        self.log = open(log, "w", buffering=1)
        self.appsrc = None
        self.lock = threading.Lock()

    def run(self):
        for headers, jpeg, _ in mjpeg_parts.parts(self.url):
            scan = scan_start(jpeg)
            if scan is None:
                continue
            self.log.write(f"{jpeg[scan:scan + KEY_BYTES].hex()} {headers['x-compressed-us']}\n")
            with self.lock:
                appsrc = self.appsrc
            if appsrc is not None:
                appsrc.emit("push-buffer", Gst.Buffer.new_wrapped(jpeg))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--source", required=True)
    ap.add_argument("--listen", default="127.0.0.1")
    ap.add_argument("--port", default="8555")
    ap.add_argument("--log", required=True)
    args = ap.parse_args()
    Gst.init(None)
    source = Source(args.source, args.log)

    server = GstRtspServer.RTSPServer()
    server.set_address(args.listen)
    server.set_service(args.port)
    factory = GstRtspServer.RTSPMediaFactory()
    factory.set_launch(
        "( appsrc name=src is-live=true do-timestamp=true format=time "
        "caps=image/jpeg,framerate=0/1 ! jpegparse ! rtpjpegpay name=pay0 pt=26 )"
    )
    factory.set_shared(True)

    def configured(_factory, media):
        appsrc = media.get_element().get_by_name("src")
        with source.lock:
            source.appsrc = appsrc

    factory.connect("media-configure", configured)
    server.get_mount_points().add_factory("/peer", factory)
    server.attach(None)
    threading.Thread(target=source.run, daemon=True).start()
    print(f"peer serving rtsp://{args.listen}:{args.port}/peer", flush=True)
    GLib.MainLoop().run()
    return 0


if __name__ == "__main__":
    sys.exit(main())

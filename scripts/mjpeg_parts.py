"""The parts of camd's MJPEG stream (`/ports/N/mjpeg`) as a client reads them, for the
latency scripts (scripts/latency_client.py, scripts/latency_peer.py)."""

import socket
import time
from urllib.parse import urlparse


def parts(url):
    """Yields (headers, JPEG bytes, µs when its last byte arrived) for each part, in order.
    HTTP/1.0, so the parts come close-delimited, not in chunked framing."""
    u = urlparse(url)
    sock = socket.create_connection((u.hostname, u.port or 80), timeout=30)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    target = u.path + (f"?{u.query}" if u.query else "")
    sock.sendall(f"GET {target} HTTP/1.0\r\nHost: {u.hostname}\r\n\r\n".encode())
    buf = bytearray()

    def fill():
        chunk = sock.recv(1 << 20)
        if not chunk:
            raise SystemExit("the server closed the MJPEG stream")
        buf.extend(chunk)

    try:
        while b"\r\n\r\n" not in buf:
            fill()
        del buf[: buf.find(b"\r\n\r\n") + 4]
        while True:
            start = buf.find(b"Content-Type: image/jpeg")
            while start < 0 or buf.find(b"\r\n\r\n", start) < 0:
                fill()
                start = buf.find(b"Content-Type: image/jpeg")
            head_end = buf.find(b"\r\n\r\n", start)
            headers = {}
            for line in buf[start:head_end].decode().split("\r\n"):
                name, _, value = line.partition(":")
                headers[name.strip().lower()] = value.strip()
            length = int(headers["content-length"])
            body = head_end + 4
            while len(buf) < body + length:
                fill()
            arrived = time.time_ns() // 1000
            jpeg = bytes(buf[body : body + length])
            del buf[: body + length]
            yield headers, jpeg, arrived
    finally:
        sock.close()

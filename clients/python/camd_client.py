"""Client of camd: the control socket (frame-accurate parameter changes, waits, events) and
the HTTP image API. Standard library only; Python 3.8 or later.

    from camd_client import Control, Http

    with Control("/run/camd/control.sock") as camd:
        frame = camd.set(0, {"EXPOS": 2000}, frame="+3")["frame"]
        camd.wait(0, frame)
    jpeg = Http("http://127.0.0.1:8393").image(0, frame)

The protocol is specified in docs/control-protocol.md: one JSON object per line, each request
with an ``id`` its response carries. Requests may be pipelined: ``send`` several, then collect
each ``response``.
"""

import collections
import json
import os
import socket
import time
import urllib.error
import urllib.request

__all__ = ["CamdError", "Control", "Http", "default_socket"]

#: Longest response or event line accepted (the daemon's requests are at most 64 KiB; the
#: parameter table answer is larger).
MAX_MESSAGE_BYTES = 4 << 20


class CamdError(Exception):
    """An error answer of the daemon: ``code`` is the protocol's stable error code
    (``too_late``, ``unknown_parameter``, ...), ``body`` the whole answer."""

    def __init__(self, body):
        self.body = body
        self.code = body.get("error", "unknown")
        self.message = body.get("message", "")
        super().__init__("%s: %s" % (self.code, self.message))


def default_socket():
    """The daemon's default control socket: $CAMD_CONTROL_SOCKET, else /run/camd/control.sock
    if it exists, else the simulator's default."""
    path = os.environ.get("CAMD_CONTROL_SOCKET")
    if path:
        return path
    if os.path.exists("/run/camd/control.sock"):
        return "/run/camd/control.sock"
    runtime = os.environ.get("XDG_RUNTIME_DIR") or os.environ.get("TMPDIR") or "/tmp"
    return os.path.join(runtime, "camd-control.sock")


class Control:
    """One connection to the control socket (or, with ``tcp=(host, port)``, to its TCP
    listener, which needs ``token``)."""

    def __init__(self, socket_path=None, tcp=None, token=None, timeout=30.0):
        if tcp is not None:
            self._sock = socket.create_connection(tcp, timeout=timeout)
            self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        else:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            self._sock.settimeout(timeout)
            self._sock.connect(socket_path or default_socket())
        self._file = self._sock.makefile("rb")
        self._token = token
        self._next_id = 1
        self._events = collections.deque()

    def close(self):
        self._file.close()
        self._sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def settimeout(self, seconds):
        """Longest wait for a message (None: forever)."""
        self._sock.settimeout(seconds)

    # -- the wire ---------------------------------------------------------------------------

    def send(self, op, **fields):
        """Sends a request without waiting; returns its id (for ``response``)."""
        request_id = self._next_id
        self._next_id += 1
        request = {"id": request_id, "op": op}
        request.update({k: v for k, v in fields.items() if v is not None})
        if self._token is not None:
            request["token"] = self._token
        line = json.dumps(request, separators=(",", ":"), allow_nan=False) + "\n"
        self._sock.sendall(line.encode())
        return request_id

    def _read(self):
        line = self._file.readline(MAX_MESSAGE_BYTES)
        if not line:
            raise ConnectionError("camd closed the connection")
        return json.loads(line)

    def response(self, request_id):
        """The result of request ``request_id``, or CamdError. Events read meanwhile are kept
        for ``events``."""
        while True:
            message = self._read()
            if "event" in message:
                self._events.append(message)
                continue
            if message.get("id") == request_id or message.get("id") is None:
                if message.get("ok"):
                    return message.get("result")
                raise CamdError(message)

    def request(self, op, **fields):
        return self.response(self.send(op, **fields))

    def events(self):
        """Yields events (after ``subscribe``) as they arrive, forever."""
        while True:
            if self._events:
                yield self._events.popleft()
            else:
                message = self._read()
                if "event" in message:
                    yield message

    # -- operations -------------------------------------------------------------------------

    def set(self, port, params, frame="asap", force_new=False, just_this_frame=False):
        """Sets ``params`` ({name: value}) on ``frame`` (a number, "+N" or "asap"), all or
        none; ``port`` may be a list. Returns {"frame": F, "ports": [...]}."""
        ports = list(port) if isinstance(port, (list, tuple)) else [port]
        return self.request(
            "set",
            ports=ports,
            frame=frame,
            params=params,
            options={"force_new": force_new, "just_this_frame": just_this_frame},
        )

    def get(self, port, names=(), frame="now"):
        """Values at ``frame`` (a number, "+N", "-N" or "now"): {"frame", "values", ...}."""
        return self.request("get", port=port, frame=frame, names=list(names))

    def wait(self, port, frame, timeout_ms=None):
        """Returns once ``frame`` (a number or "+N") has started: {"frame", "timestamp_us"}."""
        return self.request("wait", port=port, frame=frame, timeout_ms=timeout_ms)

    def subscribe(self, ports=None, frames=True, images=True, names=()):
        events = [kind for kind, on in (("frame", frames), ("image", images)) if on]
        return self.request(
            "subscribe",
            ports=list(ports) if ports is not None else None,
            events=events,
            names=list(names),
        )

    def status(self):
        return self.request("status")

    def params(self, all=False):
        return self.request("params", all=all)["params"]


class Http:
    """camd's HTTP API: images and their metadata, and the parameter routes."""

    def __init__(self, base="http://127.0.0.1:8393", token=None, timeout=30.0):
        self.base = base.rstrip("/")
        self.token = token
        self.timeout = timeout

    def _open(self, path, body=None):
        headers = {}
        if body is not None:
            headers["Content-Type"] = "application/json"
            if self.token:
                headers["Authorization"] = "Bearer " + self.token
        request = urllib.request.Request(self.base + path, data=body, headers=headers)
        try:
            with urllib.request.urlopen(request, timeout=self.timeout) as reply:
                return reply.read()
        except urllib.error.HTTPError as e:
            text = e.read()
            try:
                raise CamdError(json.loads(text)) from None
            except ValueError:
                raise CamdError({"error": "http_%d" % e.code, "message": text.decode("replace")}) from None

    def _frame(self, path, patience):
        # camd waits a few frame periods for a frame still being compressed and answers
        # "timeout" after that; on a loaded (or emulated) machine asking again is all it takes,
        # for up to ``patience`` seconds.
        deadline = time.monotonic() + patience
        while True:
            try:
                return self._open(path)
            except CamdError as e:
                if e.code != "timeout" or time.monotonic() >= deadline:
                    raise

    def image(self, port, frame, patience=30.0):
        """The JPEG of ``frame`` (waiting up to ``patience`` s for a frame still being compressed)."""
        return self._frame("/ports/%d/img?frame=%d" % (port, frame), patience)

    def meta(self, port, frame, patience=30.0):
        """Metadata of ``frame``: timestamp, format, and ``settings`` (exposure, gains, window)."""
        return json.loads(self._frame("/ports/%d/meta?frame=%d" % (port, frame), patience))

    def get_params(self, port, names=(), frame="now"):
        query = "names=%s&frame=%s" % (",".join(names), urllib.request.quote(str(frame), safe="+-"))
        return json.loads(self._open("/api/v1/ports/%d/params?%s" % (port, query)))

    def set_params(self, port, params, frame="asap", just_this_frame=False):
        body = {"frame": frame, "params": params, "options": {"just_this_frame": just_this_frame}}
        return json.loads(self._open("/api/v1/ports/%d/params" % port, json.dumps(body).encode()))

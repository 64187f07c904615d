#!/usr/bin/env python3
"""Drives camd's control queryable over Zenoh as a fleet script would.

  zenoh_control.py --peer ENDPOINT --key KEY --token TOKEN

Checks the refusals (no token, wrong token, bad JSON, a subscription), then sends an
exposure bracket — five `set`s of EXPOS for five consecutive frames, all five queries in flight
at once — and a `wait` for the frame after it. Prints one JSON line: the first bracket frame,
the exposures and the exposure before, for the caller to check against the simulated sensor's
record. Exits 1 with the reason on the first unexpected answer.
"""

import argparse
import json
import sys

from zenoh_session import open_session


def fail(message):
    print(f"FAIL: {message}", flush=True)
    sys.exit(1)


def answers(session, key, request):
    """Every camera's answer to one request (one per queryable on `key`)."""
    replies = list(session.get(key, payload=json.dumps(request), timeout=60.0))
    out = []
    for reply in replies:
        if reply.ok is None:
            fail(f"{request}: error reply {reply.err.payload.to_string()}")
        out.append(json.loads(reply.ok.payload.to_string()))
    return out


def answer(session, key, request):
    got = answers(session, key, request)
    if len(got) != 1:
        fail(f"{request}: {len(got)} answers")
    return got[0]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--peer", required=True)
    ap.add_argument("--key", required=True)
    ap.add_argument("--token", required=True)
    args = ap.parse_args()
    session = open_session("peer", args.peer)
    key = args.key

    status = answer(session, key, {"id": 1, "op": "status"})
    if not status["ok"] or status["result"]["ports"][0]["port"] != 0:
        fail(f"status: {status}")
    # A wildcard reaches every camera on the bus: here the one.
    fleet = answers(session, key.split("/")[0] + "/*/control", {"id": "all", "op": "status"})
    if len(fleet) != 1 or fleet[0]["id"] != "all":
        fail(f"wildcard status: {fleet}")

    write = {"op": "set", "port": 0, "params": {"EXPOS": 3333}}
    for request, code in [
        (dict(write, id=2), "unauthorized"),
        (dict(write, id=3, token="not-the-token-at-all"), "unauthorized"),
        ({"id": 4, "op": "subscribe", "port": 0}, "bad_request"),
    ]:
        got = answer(session, key, request)
        if got.get("ok") is not False or got.get("error") != code or got.get("id") != request["id"]:
            fail(f"{request}: expected {code}, got {got}")
    for payload in [b"{not json", None]:
        raw = list(session.get(key, payload=payload, timeout=30.0))
        bad = json.loads(raw[0].ok.payload.to_string())
        if bad.get("error") != "invalid_json":
            fail(f"payload {payload!r}: {bad}")

    base = answer(session, key, {"id": 5, "op": "get", "port": 0, "names": ["EXPOS"]})["result"]["values"]["EXPOS"]
    exposures = [1000, 2000, 4000, 8000, 16000]
    now = answer(session, key, {"id": 6, "op": "status"})["result"]["ports"][0]["frame"]
    first = now + 8
    pending = [
        session.get(key, payload=json.dumps({
            "id": 10 + i, "op": "set", "port": 0, "frame": first + i, "token": args.token,
            "params": {"EXPOS": exposure}, "options": {"just_this_frame": True},
        }), timeout=60.0)
        for i, exposure in enumerate(exposures)
    ]
    for i, handler in enumerate(pending):
        replies = list(handler)
        got = json.loads(replies[0].ok.payload.to_string())
        if not got.get("ok") or got["result"]["frame"] != first + i or got["id"] != 10 + i:
            fail(f"bracket set {i}: {got}")
    last = first + len(exposures) - 1
    waited = answer(session, key, {"id": 20, "op": "wait", "port": 0, "frame": last + 1})
    if not waited.get("ok") or waited["result"]["frame"] < last + 1:
        fail(f"wait: {waited}")
    session.close()
    print(json.dumps({"first": first, "exposures": exposures, "base": base}), flush=True)


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""Exposure bracket: five exposures on five consecutive frames, then exactly those five frames
downloaded over HTTP and their metadata checked.

Each exposure is set "just this frame" on its own frame, so the frames around the bracket keep
the exposure they had and nothing needs restoring, whatever happens to the script. The five
transactions are sent pipelined, before any answer is read.

    python3 bracket.py --socket /run/camd/control.sock --http http://127.0.0.1:8393 --out /tmp/b

Exit status 0 when every frame came with the exposure asked for; 1 otherwise. With --json the
result (frames, exposures asked for and reported, file names) is printed as one JSON object.
"""

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from camd_client import CamdError, Control, Http, default_socket  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--socket", default=None, help="control socket [default: camd's]")
    parser.add_argument("--http", default="http://127.0.0.1:8393", help="camd's HTTP base URL")
    parser.add_argument("--port", type=int, default=0, help="sensor port")
    parser.add_argument(
        "--exposures",
        default="1000,2000,4000,8000,16000",
        help="exposures in µs, one per frame (comma-separated)",
    )
    parser.add_argument("--lead", type=int, default=10, help="frames between now and the bracket")
    parser.add_argument("--out", default=None, help="directory for the JPEG files")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    parser.add_argument(
        "--rounds", type=int, default=3,
        help="times to bracket again when the compressor skipped a frame (overloaded machine)",
    )
    args = parser.parse_args()
    exposures = [int(e) for e in args.exposures.split(",")]
    port = args.port

    for round_ in range(args.rounds):
        try:
            return bracket(args, exposures, port)
        except CamdError as e:
            if e.code != "not_compressed" or round_ + 1 == args.rounds:
                raise
            print("the compressor skipped a frame (%s): bracketing again" % e, file=sys.stderr)
    return 1


def bracket(args, exposures, port):
    """One bracket: set, wait, download and check; raises CamdError("not_compressed") when the
    compressor skipped one of the frames."""
    with Control(args.socket or default_socket()) as camd:
        now = camd.get(port, ["EXPOS"])
        first = now["frame"] + args.lead
        frames = [first + i for i in range(len(exposures))]
        # Pipelined: all transactions on the wire before the first answer is read.
        ids = [
            camd.send(
                "set",
                port=port,
                frame=frame,
                params={"EXPOS": exposure},
                options={"just_this_frame": True},
            )
            for frame, exposure in zip(frames, exposures)
        ]
        try:
            applied = [camd.response(i)["frame"] for i in ids]
        except CamdError as e:
            print("bracket refused: %s" % e, file=sys.stderr)
            return 1
        if applied != frames:
            print("applied to frames %s, asked for %s" % (applied, frames), file=sys.stderr)
            return 1
        camd.wait(port, frames[-1])
        # What the daemon programmed (whole sensor rows) for each frame, from its past ring.
        programmed = [camd.get(port, ["ACTUAL_EXPOS"], frame=f)["values"]["ACTUAL_EXPOS"] for f in frames]

    http = Http(args.http)
    if args.out:
        os.makedirs(args.out, exist_ok=True)
    result = {"port": port, "frames": [], "ok": True}
    for frame, asked, actual in zip(frames, exposures, programmed):
        meta = http.meta(port, frame)
        jpeg = http.image(port, frame)
        reported = (meta.get("settings") or {}).get("exposure_us")
        problems = []
        if meta.get("frame") != frame:
            problems.append("metadata is for frame %s" % meta.get("frame"))
        if jpeg[:2] != b"\xff\xd8" or jpeg[-2:] != b"\xff\xd9":
            problems.append("not a complete JPEG")
        if reported is None or abs(reported - actual) > 0.5:
            problems.append("metadata exposure %s µs, programmed %s µs" % (reported, actual))
        # Whole rows: the programmed exposure is within a row (well under 2 %) of the request.
        if abs(actual - asked) > max(0.02 * asked, 50):
            problems.append("programmed %s µs for %s µs asked" % (actual, asked))
        entry = {
            "frame": frame,
            "asked_us": asked,
            "programmed_us": actual,
            "metadata_us": reported,
            "jpeg_bytes": len(jpeg),
            "problems": problems,
        }
        if args.out:
            entry["file"] = os.path.join(args.out, "port%d-frame%d.jpg" % (port, frame))
            with open(entry["file"], "wb") as f:
                f.write(jpeg)
        result["frames"].append(entry)
        result["ok"] = result["ok"] and not problems

    if args.json:
        print(json.dumps(result))
    else:
        for e in result["frames"]:
            status = "ok" if not e["problems"] else "; ".join(e["problems"])
            print("frame %d: %6d µs asked, %6s µs in metadata, %d bytes: %s"
                  % (e["frame"], e["asked_us"], e["metadata_us"], e["jpeg_bytes"], status))
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Checks camd's CDR encoder against rosbags (pure-Python ROS 2 CDR, ROS 2 Jazzy typestore).

  cdr_check.py DIR

DIR holds, per case, NAME.json (the message's ROS type, the type hash camd declares, the
field values) and NAME.cdr (camd's encoding). For each case: rosbags must compute the same
RIHS01 hash, rosbags' own encoding of the same values must be byte for byte camd's, and
rosbags must decode camd's bytes back to those values. Prints one line per case; exits 1 on
the first mismatch, saying where.
"""

import json
import sys
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_typestore

ts = get_typestore(Stores.ROS2_JAZZY)
T = ts.types


def header(v):
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=v["stamp"]["sec"], nanosec=v["stamp"]["nanosec"]),
        frame_id=v["frame_id"],
    )


def roi(v):
    return T["sensor_msgs/msg/RegionOfInterest"](
        x_offset=v["x_offset"], y_offset=v["y_offset"], height=v["height"], width=v["width"],
        do_rectify=v["do_rectify"],
    )


def u8(values):
    return np.array(values, dtype=np.uint8)


def f64(values):
    return np.array(values, dtype=np.float64)


def image(v):
    return T["sensor_msgs/msg/Image"](
        header=header(v["header"]), height=v["height"], width=v["width"], encoding=v["encoding"],
        is_bigendian=v["is_bigendian"], step=v["step"], data=u8(v["data"]),
    )


BUILD = {
    "sensor_msgs/msg/CompressedImage": lambda v: T["sensor_msgs/msg/CompressedImage"](
        header=header(v["header"]), format=v["format"], data=u8(v["data"])),
    "sensor_msgs/msg/Image": image,
    "sensor_msgs/msg/CameraInfo": lambda v: T["sensor_msgs/msg/CameraInfo"](
        header=header(v["header"]), height=v["height"], width=v["width"],
        distortion_model=v["distortion_model"], d=f64(v["d"]), k=f64(v["k"]), r=f64(v["r"]),
        p=f64(v["p"]), binning_x=v["binning_x"], binning_y=v["binning_y"], roi=roi(v["roi"])),
    "sensor_msgs/msg/PointCloud2": lambda v: T["sensor_msgs/msg/PointCloud2"](
        header=header(v["header"]), height=v["height"], width=v["width"],
        fields=[T["sensor_msgs/msg/PointField"](name=f["name"], offset=f["offset"],
                                                datatype=f["datatype"], count=f["count"])
                for f in v["fields"]],
        is_bigendian=v["is_bigendian"], point_step=v["point_step"], row_step=v["row_step"],
        data=u8(v["data"]), is_dense=v["is_dense"]),
    "stereo_msgs/msg/DisparityImage": lambda v: T["stereo_msgs/msg/DisparityImage"](
        header=header(v["header"]), image=image(v["image"]), f=v["f"], t=v["t"],
        valid_window=roi(v["valid_window"]), min_disparity=v["min_disparity"],
        max_disparity=v["max_disparity"], delta_d=v["delta_d"]),
}


def same(a, b, path="msg"):
    """Where decoded message `a` differs from built message `b`, or None."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return None if np.array_equal(np.asarray(a), np.asarray(b)) else path
    if hasattr(a, "__dataclass_fields__"):
        for name in a.__dataclass_fields__:
            if name == "__msgtype__":
                continue
            where = same(getattr(a, name), getattr(b, name), f"{path}.{name}")
            if where:
                return where
        return None
    if isinstance(a, list):
        if len(a) != len(b):
            return f"{path} (length)"
        for i, (x, y) in enumerate(zip(a, b)):
            where = same(x, y, f"{path}[{i}]")
            if where:
                return where
        return None
    return None if a == b else f"{path}: {a!r} != {b!r}"


def first_difference(x, y):
    n = min(len(x), len(y))
    return next((i for i in range(n) if x[i] != y[i]), n)


def main():
    failed = False
    for spec_path in sorted(Path(sys.argv[1]).glob("*.json")):
        spec = json.loads(spec_path.read_text())
        camd = spec_path.with_suffix(".cdr").read_bytes()
        kind = spec["type"]
        problems = []
        if ts.hash_rihs01(kind) != spec["hash"]:
            problems.append(f"hash: rosbags {ts.hash_rihs01(kind)}, camd {spec['hash']}")
        msg = BUILD[kind](spec["fields"])
        theirs = bytes(ts.serialize_cdr(msg, kind))
        if theirs != camd:
            at = first_difference(theirs, camd)
            problems.append(
                f"bytes differ at {at} (rosbags {len(theirs)} bytes: {theirs[at:at + 16].hex()}, "
                f"camd {len(camd)} bytes: {camd[at:at + 16].hex()})")
        else:
            where = same(ts.deserialize_cdr(camd, kind), msg)
            if where:
                problems.append(f"decoded differently at {where}")
        name = spec_path.stem
        if problems:
            failed = True
            print(f"{name} ({kind}): " + "; ".join(problems))
        else:
            print(f"{name} ({kind}): ok, {len(camd)} bytes")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()

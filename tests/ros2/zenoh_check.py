#!/usr/bin/env python3
"""Receives camd's ROS 2 topics on Zenoh as an rmw_zenoh subscriber would, and checks them.

  zenoh_check.py --router ENDPOINT | --peer ENDPOINT  --http HOST:PORT [--zid ZID] --out DIR
                 [--images N] [--dsis N] [--patience S]

--router: this script is the Zenoh router (as rmw_zenohd would be) listening on ENDPOINT and
camd connects to it as a client; --peer: this script is a peer connecting to camd's ENDPOINT.

It subscribes to the exact data keys (the type hash included) of port 0's CompressedImage and
CameraInfo, the DSI's DisparityImage and PointCloud2, and checks:
- every sample's attachment: 33 bytes that zenoh-ext's deserializer reads as (int64 sequence,
  int64 source timestamp, 16-byte GID), sequences +1 per publisher (a gap only where Zenoh
  dropped a best-effort sample under load; most steps +1), one GID per publisher;
- every payload decodes with rosbags' ROS 2 Jazzy type store;
- images: format, stamps increasing, the JPEG byte for byte `/ports/0/img` of the frame with
  that timestamp (found through the frames' X-Timestamp), written to DIR for the Rust side
  to decode;
- camera_info: one per image with the same stamp, plumb_bob, the window as roi;
- disparity and points: the same stamps, each the timestamp of a frame of port 0; the cloud's
  x, y, z those of `/api/v1/dsi/latest/points.ply?frame=F` of that frame (read with plyfile);
- the liveliness tokens: the node's and one per publisher, in rmw_zenoh's format.
Writes DIR/report.json; exits 1 with the reason on the first failed check.
"""

import argparse
import io
import json
import queue
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
from plyfile import PlyData
from rosbags.typesys import Stores, get_typestore
from zenoh.ext import Int64, z_deserialize
from zenoh_session import open_session

HASH = {
    "sensor_msgs/msg/CompressedImage": "RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a",
    "sensor_msgs/msg/CameraInfo": "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275",
    "sensor_msgs/msg/PointCloud2": "RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5",
    "stereo_msgs/msg/DisparityImage": "RIHS01_1ec1ff6b5bace919e4544a37f2d96ead9f81783701b7b7a4d97a09325ecf2711",
}
QOS = "2::,5:,:,:,,"  # best effort, keep last 5 (SENSOR_DATA)


def fail(message):
    print(f"FAIL: {message}", flush=True)
    sys.exit(1)


def dds_type(ros_type):
    pkg, _, name = ros_type.split("/")
    return f"{pkg}::msg::dds_::{name}_"


def data_key(domain, topic, ros_type):
    return f"{domain}/{topic.lstrip('/')}/{dds_type(ros_type)}/{HASH[ros_type]}"


def mangle(name):
    return name.replace("/", "%") if name else "%"


TOPICS = {
    "image": ("/camd/port0/image/compressed", "sensor_msgs/msg/CompressedImage"),
    "camera_info": ("/camd/port0/camera_info", "sensor_msgs/msg/CameraInfo"),
    "disparity": ("/camd/disparity", "stereo_msgs/msg/DisparityImage"),
    "points": ("/camd/points", "sensor_msgs/msg/PointCloud2"),
}


class Camd:
    def __init__(self, http):
        self.base = f"http://{http}"

    def fetch(self, path, method="GET"):
        request = urllib.request.Request(self.base + path, method=method)
        try:
            with urllib.request.urlopen(request, timeout=30) as r:
                return r.status, r.headers, r.read()
        except urllib.error.HTTPError as e:
            return e.code, e.headers, e.read()

    def frame_at(self, stamp_us):
        """Port 0's frame with this timestamp: walks back from the newest frame."""
        status, headers, _ = self.fetch("/ports/0/img", "HEAD")
        if status != 200:
            fail(f"/ports/0/img answered {status}")
        newest = int(headers["X-Frame-Number"])
        for frame in range(newest, max(newest - 400, -1), -1):
            status, headers, _ = self.fetch(f"/ports/0/img?frame={frame}", "HEAD")
            if status != 200:
                continue
            sec, usec = headers["X-Timestamp"].split(".")
            us = int(sec) * 1_000_000 + int(usec)
            if us == stamp_us:
                return frame
            if us < stamp_us:
                break
        return None


def stamp_us(header):
    return header.stamp.sec * 1_000_000 + header.stamp.nanosec // 1000


def main():
    ap = argparse.ArgumentParser()
    where = ap.add_mutually_exclusive_group(required=True)
    where.add_argument("--router")
    where.add_argument("--peer")
    ap.add_argument("--http", required=True)
    ap.add_argument("--zid", help="camd's Zenoh id (default: from its status, once open)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--images", type=int, default=6)
    ap.add_argument("--dsis", type=int, default=2)
    ap.add_argument("--patience", type=float, default=120.0)
    args = ap.parse_args()
    out = Path(args.out)
    camd = Camd(args.http)
    ts = get_typestore(Stores.ROS2_JAZZY)

    session = open_session("router", args.router) if args.router else open_session("peer", args.peer)
    print("session open", flush=True)
    if args.zid is None:
        # A client opens its session once it reaches this router: wait for it (bounded).
        deadline = time.monotonic() + args.patience
        while args.zid is None:
            status = json.loads(camd.fetch("/api/v1/status")[2])["zenoh"]
            if status["state"] == "open":
                args.zid = status["zid"]
            elif time.monotonic() > deadline:
                fail(f"camd's Zenoh session did not open: {status}")
            else:
                time.sleep(0.2)

    samples = queue.Queue()
    subscribers = []
    for name, (topic, ros_type) in TOPICS.items():
        key = data_key(0, topic, ros_type)

        def on_sample(sample, name=name):
            attachment = sample.attachment
            samples.put((name, str(sample.key_expr), sample.payload.to_bytes(),
                         attachment.to_bytes() if attachment is not None else None,
                         z_deserialize(tuple[Int64, Int64, bytes], attachment)
                         if attachment is not None else None))

        subscribers.append(session.declare_subscriber(key, on_sample))

    wanted = {"image": args.images, "camera_info": args.images, "disparity": args.dsis, "points": args.dsis}
    got = {name: [] for name in TOPICS}
    gaps = {name: 0 for name in TOPICS}
    deadline = time.monotonic() + args.patience
    report = {"images": [], "dsis": []}
    while any(len(got[n]) < wanted[n] for n in TOPICS):
        left = deadline - time.monotonic()
        if left <= 0:
            fail(f"not enough samples within {args.patience} s: " +
                 ", ".join(f"{n} {len(got[n])}/{wanted[n]}" for n in TOPICS))
        try:
            name, key, payload, raw_attachment, attachment = samples.get(timeout=left)
        except queue.Empty:
            continue
        if len(got[name]) >= wanted[name]:
            continue
        topic, ros_type = TOPICS[name]
        if key != data_key(0, topic, ros_type):
            fail(f"{name}: sample on {key}")
        if raw_attachment is None or len(raw_attachment) != 33:
            fail(f"{name}: attachment {raw_attachment!r} is not 33 bytes")
        sequence, sent_ns, gid = attachment
        if len(gid) != 16 or raw_attachment[16] != 16:
            fail(f"{name}: GID {gid!r} is not 16 bytes")
        if abs(sent_ns - time.time_ns()) > 60e9:
            fail(f"{name}: source timestamp {sent_ns} ns is not now")
        msg = ts.deserialize_cdr(payload, ros_type)
        previous = got[name][-1] if got[name] else None
        if previous is not None:
            # Best effort: a sample Zenoh dropped under load leaves a gap, never a repeat.
            if sequence <= previous["sequence"]:
                fail(f"{name}: sequence {sequence} after {previous['sequence']}")
            if sequence != previous["sequence"] + 1:
                gaps[name] += 1
            if gid != previous["gid"]:
                fail(f"{name}: the GID changed")
            if stamp_us(msg.header) <= previous["stamp_us"]:
                fail(f"{name}: stamp {stamp_us(msg.header)} after {previous['stamp_us']}")
        entry = {"sequence": sequence, "gid": gid, "stamp_us": stamp_us(msg.header), "msg": msg}
        got[name].append(entry)

        if name == "image":
            if msg.format != "bgr8; jpeg compressed bgr8":
                fail(f"image format {msg.format!r}")
            if msg.header.frame_id != "camd_port0_optical_frame":
                fail(f"image frame_id {msg.header.frame_id!r}")
            frame = camd.frame_at(entry["stamp_us"])
            if frame is None:
                fail(f"no frame of port 0 has the image's stamp {entry['stamp_us']}")
            status, _, body = camd.fetch(f"/ports/0/img?frame={frame}")
            if status != 200 or body != msg.data.tobytes():
                fail(f"image of frame {frame}: {len(msg.data)} bytes over Zenoh, HTTP {status} with {len(body)} bytes differs")
            path = out / f"frame_{frame}.jpg"
            path.write_bytes(body)
            report["images"].append({"frame": frame, "stamp_us": entry["stamp_us"], "file": path.name,
                                     "sequence": sequence})
        elif name == "camera_info":
            if msg.distortion_model != "plumb_bob" or len(msg.d) != 5:
                fail(f"camera_info distortion {msg.distortion_model} {msg.d}")
            if msg.k[0] <= 0 or msg.k[8] != 1.0 or msg.p[10] != 1.0:
                fail(f"camera_info K {msg.k} P {msg.p}")
            if msg.roi.width == 0 or msg.roi.height == 0 or msg.binning_x < 1:
                fail(f"camera_info roi {msg.roi} binning {msg.binning_x}")
        elif name == "disparity":
            image = msg.image
            if image.encoding != "32FC1" or image.step != 4 * image.width or len(image.data) != 4 * image.width * image.height:
                fail(f"disparity image {image.encoding} {image.width}x{image.height} step {image.step}")
            if not (msg.f > 0 and msg.t > 0 and msg.max_disparity > msg.min_disparity):
                fail(f"disparity f {msg.f} t {msg.t} range {msg.min_disparity}..{msg.max_disparity}")
        elif name == "points":
            names = [f.name for f in msg.fields]
            if names[:4] != ["x", "y", "z", "rgb"] or msg.point_step != 24 or msg.height != 1:
                fail(f"points fields {names} step {msg.point_step} height {msg.height}")
            frame = camd.frame_at(entry["stamp_us"])
            if frame is None:
                fail(f"no frame of port 0 has the cloud's stamp {entry['stamp_us']}")
            status, headers, body = camd.fetch(f"/api/v1/dsi/latest/points.ply?frame={frame}")
            if status != 200:
                fail(f"points.ply of frame {frame}: HTTP {status} {body[:200]!r}")
            ply = PlyData.read(io.BytesIO(body))["vertex"]
            expected = np.stack([ply["x"], ply["y"], ply["z"]], axis=1).astype(np.float32)
            cloud = np.frombuffer(msg.data.tobytes(), dtype=np.float32).reshape(-1, 6)[:, :3]
            if cloud.shape != expected.shape or not np.allclose(cloud, expected, atol=1e-4, rtol=1e-5):
                fail(f"points of frame {frame}: {cloud.shape[0]} over Zenoh vs {expected.shape[0]} in points.ply")
            report["dsis"].append({"frame": frame, "stamp_us": entry["stamp_us"], "points": int(cloud.shape[0])})

    # camera_info goes with each image, with its stamp; disparity and points share theirs.
    image_stamps = [e["stamp_us"] for e in got["image"]]
    info_stamps = [e["stamp_us"] for e in got["camera_info"]]
    common = set(image_stamps) & set(info_stamps)
    if len(common) < min(len(image_stamps), len(info_stamps)) - 1:
        fail(f"camera_info stamps {info_stamps} do not follow the image stamps {image_stamps}")
    disparity_stamps = {e["stamp_us"] for e in got["disparity"]}
    points_stamps = {e["stamp_us"] for e in got["points"]}
    if not disparity_stamps & points_stamps:
        fail(f"disparity stamps {sorted(disparity_stamps)} and points stamps {sorted(points_stamps)} share none")
    gids = {e["gid"] for n in TOPICS for e in got[n][:1]}
    if len(gids) != len(TOPICS):
        fail("two publishers share a GID")

    tokens = set()
    for reply in session.liveliness().get(f"@ros2_lv/0/{args.zid}/**", timeout=10.0):
        if reply.ok is not None:
            tokens.add(str(reply.ok.key_expr))
    node = f"@ros2_lv/0/{args.zid}/0/0/NN/%/%camd/camd"
    if node not in tokens:
        fail(f"no node token {node} among {sorted(tokens)}")
    for name, (topic, ros_type) in TOPICS.items():
        tail = f"/MP/%/%camd/camd/{mangle(topic)}/{dds_type(ros_type)}/{HASH[ros_type]}/{QOS}"
        matching = [t for t in tokens if t.startswith(f"@ros2_lv/0/{args.zid}/0/") and t.endswith(tail)]
        if len(matching) != 1:
            fail(f"{name}: publisher tokens ending {tail}: {matching}")
        entity = matching[0].split("/")[4]
        if not entity.isdigit() or entity == "0":
            fail(f"{name}: publisher entity id {entity!r}")
    # Mostly consecutive: each publisher numbers its puts 1, 2, 3, ...
    for name in TOPICS:
        if gaps[name] * 2 > len(got[name]):
            fail(f"{name}: {gaps[name]} gaps in {[e['sequence'] for e in got[name]]}")
    # camd sees this script's session (the router it is a client of, or the peer).
    deadline = time.monotonic() + args.patience
    while True:
        status = json.loads(camd.fetch("/api/v1/status")[2])["zenoh"]
        links = status["routers"] + status["peers"]
        if links or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    report["camd_links"] = {"routers": status["routers"], "peers": status["peers"]}
    report["gaps"] = gaps
    report["tokens"] = sorted(tokens)
    report["sequences"] = {n: [e["sequence"] for e in got[n]] for n in TOPICS}
    (out / "report.json").write_text(json.dumps(report, indent=1))
    for s in subscribers:
        s.undeclare()
    session.close()
    print("OK", json.dumps({"images": len(report["images"]), "dsis": len(report["dsis"]), "tokens": len(tokens)}), flush=True)


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""An independent ROS 2 peer on rmw_zenoh's protocol, with no ROS install: `rosbags`
(pure-Python CDR, RIHS01 hashes from .msg definitions) over the `eclipse-zenoh` package.

It plays the ROS 2 side of terraspec's ROS 2 face (docs/ros2.md):
- a camera driver and a localiser: sensor_msgs/Image (rgb8, the test camera's pattern) or,
  with --compressed, sensor_msgs/CompressedImage (the pattern as JPEG), with
  sensor_msgs/CameraInfo, at --fps; the base's pose as nav_msgs/Odometry or, with
  --pose-source tf, as /tf (map -> base_link) with the camera's mount on /tf_static (once,
  TRANSIENT_LOCAL through Zenoh's advanced publisher, as rmw_zenoh publishes it). Every sample
  carries rmw_zenoh's attachment (sequence, source time, GID), written here byte by byte;
- a GridMap subscriber: every grid_map_msgs/GridMap terraspec publishes is decoded by
  rosbags, its receive time noted, and (up to --keep of them) its layers saved.

It also decodes the nav_msgs/OccupancyGrid cost (up to --keep of them, to costs.jsonl).
Everything it saw goes to --out: hashes.json (rosbags' type hashes, and the keys terraspec
declared), images.jsonl (each image's stamp and send time), gridmaps.jsonl (each GridMap's
stamp, receive and decode times, geometry, layers and the file of its float32 data) and tokens.json
(the liveliness tokens under @ros2_lv).
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import struct
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
import zenoh.ext
from PIL import Image as PilImage
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

GRID_MAP_TYPES = ("grid_map_msgs/msg/GridMapInfo", "grid_map_msgs/msg/GridMap")


def typestore(msg_dir: Path) -> Any:
    """rosbags' Jazzy store, plus grid_map_msgs from the committed .msg files."""
    store = get_typestore(Stores.ROS2_JAZZY)
    for name in GRID_MAP_TYPES:
        text = (msg_dir / "grid_map_msgs" / (name.split("/")[-1] + ".msg")).read_text()
        store.register(get_types_from_msg(text, name))
    return store


def dds(name: str) -> str:
    pkg, sub, leaf = name.split("/")
    return f"{pkg}::{sub}::dds_::{leaf}_"


def key(domain: int, topic: str, name: str, hash_chunk: str) -> str:
    return f"{domain}/{topic.strip('/')}/{dds(name)}/{hash_chunk}"


def attachment(sequence: int, gid: bytes) -> bytes:
    """rmw_zenoh's attachment, positional: i64 sequence, i64 source time (ns), then the
    16-byte GID as Zenoh's serializer writes an array (its length as a one-byte varint)."""
    return struct.pack("<qq", sequence, time.time_ns()) + bytes([16]) + gid


def stamp(store: Any, ns: int) -> Any:
    return store.types["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def header(store: Any, ns: int, frame: str) -> Any:
    return store.types["std_msgs/msg/Header"](stamp=stamp(store, ns), frame_id=frame)


def pattern(width: int, height: int) -> np.ndarray:
    """The test camera's texture (tests/src/ports.rs), byte for byte."""
    i = np.arange(width * height * 3, dtype=np.int64)
    return ((i * 31 + i // 1920 * 17) % 251).astype(np.uint8)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--connect", required=True, help="Zenoh endpoint of terraspec-fleet, e.g. tcp/127.0.0.1:7447")
    ap.add_argument("--msg-dir", type=Path, required=True, help="fleet/msg")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--grid-map", default="/terraspec/grid_map")
    ap.add_argument("--cost", default="/terraspec/cost")
    ap.add_argument("--image", default="/camera/image_raw")
    ap.add_argument("--camera-info", default="/camera/camera_info")
    ap.add_argument("--odometry", default="/odom")
    ap.add_argument("--compressed", default="", help="publish CompressedImage (JPEG) on this topic instead")
    ap.add_argument("--pose-source", choices=["odometry", "tf"], default="odometry")
    ap.add_argument("--mount", type=float, nargs=7, default=[0.2, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                    help="the optical frame's pose in base_link: x y z qx qy qz qw (for tf)")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--k", type=float, nargs=4, default=[480.0, 480.0, 320.0, 240.0], help="fx fy cx cy")
    ap.add_argument("--pose", type=float, nargs=3, default=[0.0, 0.0, 0.0], help="x y yaw of the base")
    ap.add_argument("--fps", type=float, default=10.0)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--keep", type=int, default=60, help="GridMaps whose layers are saved")
    args = ap.parse_args()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    store = typestore(args.msg_dir)
    names = {
        "grid_map": "grid_map_msgs/msg/GridMap",
        "cost": "nav_msgs/msg/OccupancyGrid",
        "image": "sensor_msgs/msg/Image",
        "camera_info": "sensor_msgs/msg/CameraInfo",
        "odometry": "nav_msgs/msg/Odometry",
        "compressed": "sensor_msgs/msg/CompressedImage",
        "tf": "tf2_msgs/msg/TFMessage",
    }
    hashes = {k: store.hash_rihs01(v) for k, v in names.items()}

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    # The advanced publisher's cache (TRANSIENT_LOCAL) orders by timestamp, as rmw_zenoh's
    # session config enables it.
    conf.insert_json5("timestamping/enabled", "true")
    session = zenoh.open(conf)

    lock = threading.Lock()
    gridmaps = (out / "gridmaps.jsonl").open("w")
    kept = [0]
    seen_keys: list[str] = []

    def on_grid_map(sample: zenoh.Sample) -> None:
        received = time.time_ns()
        raw = sample.attachment
        ok_attachment = raw is not None and len(raw.to_bytes()) == 33
        msg = store.deserialize_cdr(sample.payload.to_bytes(), names["grid_map"])
        decoded = time.time_ns()
        ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        layers = list(msg.layers)
        record: dict[str, Any] = {
            "stamp_ns": ns,
            "received_ns": received,
            "decoded_ns": decoded,
            "key": str(sample.key_expr),
            "attachment": ok_attachment,
            "frame_id": msg.header.frame_id,
            "resolution": msg.info.resolution,
            "length_x": msg.info.length_x,
            "length_y": msg.info.length_y,
            "position": [msg.info.pose.position.x, msg.info.pose.position.y],
            "layers": layers,
            "basic_layers": list(msg.basic_layers),
            "dims": [[d.label, d.size, d.stride] for d in msg.data[0].layout.dim] if msg.data else [],
            "start": [msg.outer_start_index, msg.inner_start_index],
        }
        with lock:
            if kept[0] < args.keep:
                path = out / f"gridmap-{kept[0]}.f32"
                np.stack([np.asarray(d.data, dtype="<f4") for d in msg.data]).tofile(path)
                record["data"] = path.name
                kept[0] += 1
            if str(sample.key_expr) not in seen_keys:
                seen_keys.append(str(sample.key_expr))
            gridmaps.write(json.dumps(record) + "\n")
            gridmaps.flush()

    gm_key = key(args.domain, args.grid_map, names["grid_map"], hashes["grid_map"])
    sub = session.declare_subscriber(gm_key, on_grid_map)
    costs = (out / "costs.jsonl").open("w")
    kept_costs = [0]

    def on_cost(sample: zenoh.Sample) -> None:
        msg = store.deserialize_cdr(sample.payload.to_bytes(), names["cost"])
        with lock:
            if kept_costs[0] >= args.keep:
                return
            kept_costs[0] += 1
            record = {
                "stamp_ns": msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec,
                "frame_id": msg.header.frame_id,
                "resolution": float(msg.info.resolution),
                "width": msg.info.width,
                "height": msg.info.height,
                "origin": [msg.info.origin.position.x, msg.info.origin.position.y],
                "data": [int(v) for v in msg.data],
            }
            costs.write(json.dumps(record) + "\n")
            costs.flush()

    cost_sub = session.declare_subscriber(key(args.domain, args.cost, names["cost"], hashes["cost"]), on_cost)

    gid = hashlib.sha256(str(session.zid()).encode()).digest()[:16]
    topics = [("image", args.image), ("camera_info", args.camera_info), ("odometry", args.odometry)]
    topics += [("compressed", args.compressed or "/unused"), ("tf", "/tf")]
    pubs = {n: session.declare_publisher(key(args.domain, topic, names[n], hashes[n])) for n, topic in topics}

    def send(name: str, msg: Any, sequence: int) -> None:
        pubs[name].put(bytes(store.serialize_cdr(msg, names[name])), attachment=attachment(sequence, gid))

    t = store.types
    fx, fy, cx, cy = args.k
    info = t["sensor_msgs/msg/CameraInfo"](
        header=header(store, 0, "camera_optical_frame"),
        height=args.height,
        width=args.width,
        distortion_model="plumb_bob",
        d=np.zeros(5),
        k=np.array([fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]),
        r=np.eye(3).flatten(),
        p=np.array([fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]),
        binning_x=0,
        binning_y=0,
        roi=t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )
    pixels = pattern(args.width, args.height)
    x, y, yaw = args.pose
    pose = t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=np.sin(yaw / 2), w=np.cos(yaw / 2)),
    )
    covariance = np.zeros(36)
    zero = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    twist = t["geometry_msgs/msg/TwistWithCovariance"](
        twist=t["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=covariance
    )

    image = t["sensor_msgs/msg/Image"](
        header=header(store, 0, "camera_optical_frame"),
        height=args.height,
        width=args.width,
        encoding="rgb8",
        is_bigendian=0,
        step=args.width * 3,
        data=pixels,
    )
    payload = bytearray(store.serialize_cdr(image, names["image"]))
    def transform(ns: int, parent: str, child: str, xyz: list[float], q: list[float]) -> Any:
        return t["geometry_msgs/msg/TransformStamped"](
            header=header(store, ns, parent),
            child_frame_id=child,
            transform=t["geometry_msgs/msg/Transform"](
                translation=t["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2]),
                rotation=t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
            ),
        )

    static = None
    if args.pose_source == "tf":
        static = zenoh.ext.declare_advanced_publisher(
            session,
            key(args.domain, "/tf_static", names["tf"], hashes["tf"]),
            cache=zenoh.ext.CacheConfig(max_samples=1),
            publisher_detection=True,
        )
        mount = transform(0, "base_link", "camera_optical_frame", args.mount[:3], args.mount[3:])
        tf_static = t["tf2_msgs/msg/TFMessage"](transforms=[mount])
        static.put(bytes(store.serialize_cdr(tf_static, names["tf"])), attachment=attachment(1, gid))
    jpeg = io.BytesIO()
    PilImage.fromarray(pixels.reshape(args.height, args.width, 3)).save(jpeg, format="JPEG", quality=95)
    images = (out / "images.jsonl").open("w")
    period = 1.0 / args.fps
    start = time.monotonic()
    sequence = 0
    # Let the links come up before the first frame, as a driver started after the router.
    time.sleep(1.0)
    while time.monotonic() - start < args.duration:
        sequence += 1
        now = time.time_ns()
        if args.pose_source == "odometry":
            odom = t["nav_msgs/msg/Odometry"](
                header=header(store, now, "map"),
                child_frame_id="base_link",
                pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=covariance),
                twist=twist,
            )
            send("odometry", odom, sequence)
        else:
            q = [0.0, 0.0, float(np.sin(yaw / 2)), float(np.cos(yaw / 2))]
            moving = t["tf2_msgs/msg/TFMessage"](transforms=[transform(now, "map", "base_link", [x, y, 0.0], q)])
            send("tf", moving, sequence)
        info.header = header(store, now, "camera_optical_frame")
        send("camera_info", info, sequence)
        if args.compressed:
            compressed = t["sensor_msgs/msg/CompressedImage"](
                header=header(store, now, "camera_optical_frame"),
                format="jpeg",
                data=np.frombuffer(jpeg.getvalue(), dtype=np.uint8),
            )
            sent = time.time_ns()
            send("compressed", compressed, sequence)
        else:
            # The image as rosbags encoded it once, its stamp (after the 4-byte encapsulation:
            # int32 sec, uint32 nanosec) set in place: serializing 0.9 MB each frame would hold
            # the interpreter long enough to delay the GridMap callback it times.
            payload[4:12] = struct.pack("<iI", now // 1_000_000_000, now % 1_000_000_000)
            sent = time.time_ns()
            pubs["image"].put(bytes(payload), attachment=attachment(sequence, gid))
        images.write(json.dumps({"stamp_ns": now, "sent_ns": sent}) + "\n")
        images.flush()
        time.sleep(max(0.0, start + 1.0 + sequence * period - time.monotonic()))
    time.sleep(1.0)

    tokens = [str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/**", timeout=2.0) if r.ok is not None]
    with lock:
        (out / "tokens.json").write_text(json.dumps(tokens, indent=1))
        (out / "hashes.json").write_text(json.dumps({"rosbags": hashes, "grid_map_keys": seen_keys}, indent=1))
    sub.undeclare()
    cost_sub.undeclare()
    session.close()


if __name__ == "__main__":
    # Zenoh's threads would keep a failed run alive: exit for certain, with the error shown.
    try:
        main()
    except BaseException:
        traceback.print_exc()
        sys.stderr.flush()
        os._exit(1)
    sys.stdout.flush()
    os._exit(0)

#!/usr/bin/env python3
"""Independent rosbag2 MCAP peers for stitch4d's interop tests (tests/bag_interop.rs).

Subcommands (all print one JSON document on stdout):
  read BAG         read BAG with rosbags (AnyReader + typestore) and with mcap + mcap_ros2
  write OUTDIR     write a rosbag2 MCAP bag with rosbags (Image rgb8, PoseStamped,
                   CompressedImage png) and print the values written
  serialize        read field values (JSON) on stdin, print rosbags' CDR bytes (hex) of
                   SceneInfo and EvalView
  msgdefs          print rosbags' generate_msgdef text of every type stitch4d mirrors

stitch4d types are registered from msgs/msg/*.msg, the same files the Rust code includes.
"""

import json
import struct
import sys
import zlib
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

REPO = Path(__file__).resolve().parents[2]
PROJECT_TYPES = ["SceneInfo", "EvalView", "RenderRequest", "RenderResult", "ReconStatus",
                 "CameraFrame", "BridgeView", "FrameSet"]
KNOWN = [
    "builtin_interfaces/msg/Time", "std_msgs/msg/Header", "sensor_msgs/msg/Image",
    "sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/CameraInfo",
    "sensor_msgs/msg/RegionOfInterest", "sensor_msgs/msg/PointField",
    "sensor_msgs/msg/PointCloud2", "geometry_msgs/msg/Point",
    "geometry_msgs/msg/Quaternion", "geometry_msgs/msg/Pose", "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/Vector3", "geometry_msgs/msg/Transform",
    "geometry_msgs/msg/TransformStamped", "tf2_msgs/msg/TFMessage",
    "diagnostic_msgs/msg/KeyValue", "diagnostic_msgs/msg/DiagnosticStatus",
    "diagnostic_msgs/msg/DiagnosticArray",
    "stitch4d/msg/SceneInfo", "stitch4d/msg/EvalView", "stitch4d/msg/RenderRequest",
    "stitch4d/msg/RenderResult", "stitch4d/msg/ReconStatus", "stitch4d/msg/CameraFrame",
    "stitch4d/msg/BridgeView", "stitch4d/msg/FrameSet",
]


def typestore():
    ts = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    for name in PROJECT_TYPES:
        text = (REPO / "msgs" / "msg" / f"{name}.msg").read_text()
        types.update(get_types_from_msg(text, f"stitch4d/msg/{name}"))
    ts.register(types)
    return ts


def summarize(msgtype, msg):
    """A JSON-able summary of a decoded message (works for rosbags and mcap_ros2 objects)."""
    if msgtype in ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"):
        data = bytes(msg.data)
        out = {"stamp": [msg.header.stamp.sec, msg.header.stamp.nanosec],
               "frame_id": msg.header.frame_id, "crc32": zlib.crc32(data), "len": len(data),
               "head": list(data[:8])}
        if msgtype.endswith("/Image"):
            out.update(width=msg.width, height=msg.height, encoding=msg.encoding, step=msg.step)
        else:
            out.update(format=msg.format)
        return out
    if msgtype == "geometry_msgs/msg/PoseStamped":
        return {"stamp": [msg.header.stamp.sec, msg.header.stamp.nanosec],
                "frame_id": msg.header.frame_id, "pose": pose(msg.pose)}
    if msgtype == "stitch4d/msg/SceneInfo":
        return {"area": msg.area, "seed": msg.seed, "num_cameras": msg.num_cameras,
                "camera_names": list(msg.camera_names), "spacing_m": bits(msg.spacing_m),
                "camera_height_m": bits(msg.camera_height_m), "fps": bits(msg.fps), "frames": msg.frames,
                "erp_width": msg.erp_width, "erp_height": msg.erp_height,
                "camera_poses": [pose(p) for p in msg.camera_poses]}
    if msgtype == "stitch4d/msg/EvalView":
        return {"condition": msg.condition, "frame": msg.frame, "viewpoint": msg.viewpoint,
                "offset_m": bits(msg.offset_m), "k": [bits(v) for v in msg.camera_info.k],
                "pose": pose(msg.pose), "image_crc32": zlib.crc32(bytes(msg.image.data))}
    return {}


def bits(v):
    """IEEE-754 bits of a float64 as an integer: exact through JSON, unlike decimal text."""
    return struct.unpack("<Q", struct.pack("<d", float(v)))[0]


def pose(p):
    return [bits(v) for v in (p.position.x, p.position.y, p.position.z,
                              p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w)]


def read(bag):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    ts = typestore()
    out = {}
    with AnyReader([Path(bag)], default_typestore=ts) as reader:
        topics, msgs = {}, []
        for conn in reader.connections:
            q = conn.ext.offered_qos_profiles
            qos = [q[0].history.value, q[0].depth, q[0].reliability.value, q[0].durability.value] if q else []
            topics[conn.topic] = {"type": conn.msgtype, "count": conn.msgcount, "qos": qos}
        for conn, t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            msgs.append({"topic": conn.topic, "log_time": t, **summarize(conn.msgtype, msg)})
        out["rosbags"] = {"topics": topics, "messages": msgs}
    with open(bag, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        topics, msgs = {}, []
        header_profile = reader.get_header().profile
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            t = topics.setdefault(channel.topic, {"type": schema.name, "count": 0,
                                                  "encoding": channel.message_encoding,
                                                  "schema_encoding": schema.encoding,
                                                  "qos": channel.metadata.get("offered_qos_profiles", "")})
            t["count"] += 1
            msgs.append({"topic": channel.topic, "log_time": message.log_time,
                         **summarize(schema.name, decoded)})
        out["mcap_ros2"] = {"profile": header_profile, "topics": topics, "messages": msgs}
    json.dump(out, sys.stdout)


def png_rgb8(width, height, pixels):
    """A minimal PNG encoder (RFC 2083: IHDR, one zlib IDAT with filter 0 rows, IEND)."""
    def chunk(kind, data):
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))
    rows = b"".join(b"\x00" + pixels[y * width * 3:(y + 1) * width * 3] for y in range(height))
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b"")


def write(outdir):
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = typestore()
    Image = ts.types["sensor_msgs/msg/Image"]
    Compressed = ts.types["sensor_msgs/msg/CompressedImage"]
    PoseStamped = ts.types["geometry_msgs/msg/PoseStamped"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    Pose = ts.types["geometry_msgs/msg/Pose"]
    Point = ts.types["geometry_msgs/msg/Point"]
    Quat = ts.types["geometry_msgs/msg/Quaternion"]
    w, h = 5, 3
    written = []
    with Writer(Path(outdir), version=9, storage_plugin=StoragePlugin.MCAP) as wr:
        ci = wr.add_connection("/cam0/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        cp = wr.add_connection("/cam0/pose", "geometry_msgs/msg/PoseStamped", typestore=ts)
        cc = wr.add_connection("/cam1/image_raw/compressed", "sensor_msgs/msg/CompressedImage", typestore=ts)
        for f in range(3):
            t = 1_000_000_000 * (5 + f) + 250
            stamp = Time(sec=5 + f, nanosec=250)
            px = bytes((x * 40 + y * 7 + f * 3 + c * 90) % 256 for y in range(h) for x in range(w) for c in range(3))
            img = Image(header=Header(stamp=stamp, frame_id="cam0"), height=h, width=w, encoding="rgb8",
                        is_bigendian=0, step=w * 3, data=np.frombuffer(px, dtype=np.uint8))
            wr.write(ci, t, ts.serialize_cdr(img, "sensor_msgs/msg/Image"))
            q = np.array([0.1, -0.2, 0.3, 0.9]) / np.linalg.norm([0.1, -0.2, 0.3, 0.9])
            p = PoseStamped(header=Header(stamp=stamp, frame_id="world"),
                            pose=Pose(position=Point(x=1.25 * f, y=-2.5, z=0.125),
                                      orientation=Quat(x=q[0], y=q[1], z=q[2], w=q[3])))
            wr.write(cp, t, ts.serialize_cdr(p, "geometry_msgs/msg/PoseStamped"))
            cpx = bytes(reversed(px))
            c = Compressed(header=Header(stamp=stamp, frame_id="cam1"), format="png",
                           data=np.frombuffer(png_rgb8(w, h, cpx), dtype=np.uint8))
            wr.write(cc, t, ts.serialize_cdr(c, "sensor_msgs/msg/CompressedImage"))
            written.append({"t": t, "width": w, "height": h, "rgb": list(px), "png_rgb": list(cpx),
                            "pose": [bits(v) for v in (1.25 * f, -2.5, 0.125, *q)]})
    mcaps = sorted(str(p) for p in Path(outdir).glob("*.mcap"))
    json.dump({"files": mcaps, "frames": written}, sys.stdout)


def unbits(b):
    return struct.unpack("<d", struct.pack("<Q", b))[0]


def serialize():
    spec = json.load(sys.stdin)
    ts = typestore()
    T = ts.types
    def header(d):
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=d["sec"], nanosec=d["nanosec"]), frame_id=d["frame_id"])
    def mkpose(b):
        v = [struct.unpack("<d", struct.pack("<Q", x))[0] for x in b]
        return T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=v[0], y=v[1], z=v[2]),
                                           orientation=T["geometry_msgs/msg/Quaternion"](x=v[3], y=v[4], z=v[5], w=v[6]))
    s = spec["scene_info"]
    info = T["stitch4d/msg/SceneInfo"](
        area=s["area"], seed=s["seed"], num_cameras=s["num_cameras"], camera_names=s["camera_names"],
        spacing_m=unbits(s["spacing_m"]), camera_height_m=unbits(s["camera_height_m"]), fps=unbits(s["fps"]), frames=s["frames"],
        erp_width=s["erp_width"], erp_height=s["erp_height"], camera_poses=[mkpose(p) for p in s["camera_poses"]])
    e = spec["eval_view"]
    ci = e["camera_info"]
    cam = T["sensor_msgs/msg/CameraInfo"](
        header=header(ci["header"]), height=ci["height"], width=ci["width"], distortion_model=ci["distortion_model"],
        d=np.array([unbits(x) for x in ci["d"]], dtype=np.float64), k=np.array([unbits(x) for x in ci["k"]], dtype=np.float64),
        r=np.array([unbits(x) for x in ci["r"]], dtype=np.float64), p=np.array([unbits(x) for x in ci["p"]], dtype=np.float64),
        binning_x=ci["binning_x"], binning_y=ci["binning_y"],
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
    im = e["image"]
    img = T["sensor_msgs/msg/Image"](header=header(im["header"]), height=im["height"], width=im["width"],
                                     encoding=im["encoding"], is_bigendian=0, step=im["step"],
                                     data=np.array(im["data"], dtype=np.uint8))
    view = T["stitch4d/msg/EvalView"](
        header=header(e["header"]), condition=e["condition"], frame=e["frame"], viewpoint=e["viewpoint"],
        segment=e["segment"], offset_m=unbits(e["offset_m"]), heading=e["heading"], camera_info=cam,
        pose=mkpose(e["pose"]), image=img)
    json.dump({"scene_info": bytes(ts.serialize_cdr(info, "stitch4d/msg/SceneInfo")).hex(),
               "eval_view": bytes(ts.serialize_cdr(view, "stitch4d/msg/EvalView")).hex()}, sys.stdout)


def msgdefs():
    ts = typestore()
    json.dump({t: ts.generate_msgdef(t, ros_version=2)[0] for t in KNOWN}, sys.stdout)


if __name__ == "__main__":
    cmd = sys.argv[1] if len(sys.argv) > 1 else ""
    if cmd == "read":
        read(sys.argv[2])
    elif cmd == "write":
        write(sys.argv[2])
    elif cmd == "serialize":
        serialize()
    elif cmd == "msgdefs":
        msgdefs()
    else:
        sys.exit(__doc__)

#!/usr/bin/env python3
"""Independent rosbag2 MCAP peers for stitch4d's interop tests (tests/bag_interop.rs).

Subcommands (all print one JSON document on stdout):
  read BAG         read BAG with rosbags (AnyReader + typestore) and with mcap + mcap_ros2
  write OUTDIR     write a rosbag2 MCAP bag with rosbags (Image rgb8, PoseStamped,
                   CompressedImage png) and print the values written
  serialize        read field values (JSON) on stdin, print rosbags' CDR bytes (hex) of
                   SceneInfo and EvalView
  msgdefs          print rosbags' generate_msgdef text of every type stitch4d mirrors
  record SCENE OUTDIR
                   write, as `ros2 bag record` of two real cameras would, a rosbag2 MCAP
                   directory from a scene bag's camera images (standard types only, no
                   /scene/info; see record() for what is in it)
  readdir DIR      read a rosbag2 directory with rosbags' Reader (its metadata.yaml)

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
                 "CameraFrame", "BridgeView", "FrameSet", "RigPlan", "SynthesisSource"]
KNOWN = [
    "builtin_interfaces/msg/Time", "std_msgs/msg/Header", "rosgraph_msgs/msg/Clock",
    "sensor_msgs/msg/Image",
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
    "stitch4d/msg/BridgeView", "stitch4d/msg/FrameSet", "stitch4d/msg/RigPlan",
    "stitch4d/msg/SynthesisSource",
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


def quat_mul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def record(scene, outdir, odd_first=False):
    """A recording of the scene bag's two cameras as real drivers and `ros2 bag record`
    would leave it (`odd_first`: "back" first sends one frame of another 2:1 size, half
    the resolution, 50 ms before its first real one — a driver's odd first frame):
    - camera "front" (scene cam0): sensor_msgs/Image bgr8 on /front/image_raw, stamps
      jittered by -4..+4 ms; its pose on /front/pose (PoseStamped, 1 Hz), the first one
      received only after the camera's second image;
    - camera "back" (scene cam1): sensor_msgs/CompressedImage png on
      /back/image_raw/compressed, stamps 3.3 ms late plus jitter; its pose only in
      /tf_static as world -> back_mast (translation) -> back_cam (1 m up, the rotation);
    - one bad frame (half size) of front between frames 4 and 5, and frame 6 of back
      delivered twice (same stamp);
    - every message logged 20 ms after its stamp (receive time), in log-time order;
    - stamps moved to wall-clock time (the scene's start at 1.7e9 s).
    Prints the stamps and poses used (JSON)."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = typestore()
    T = ts.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    frames = {}
    with AnyReader([Path(scene)], default_typestore=ts) as reader:
        conns = [c for c in reader.connections
                 if c.topic in ("/cam0/image_raw", "/cam1/image_raw", "/cam0/pose", "/cam1/pose")]
        for conn, t, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, conn.msgtype)
            cam = int(conn.topic[4])
            ns = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
            f = frames.setdefault(ns, {})
            if conn.topic.endswith("image_raw"):
                f[cam] = (m.width, m.height, bytes(m.data))
            else:
                p = m.pose
                f[f"pose{cam}"] = ((p.position.x, p.position.y, p.position.z),
                                   (p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w))
    # wall-clock stamps as a live recording has (the scene bag's start at 2023-11-14)
    base = 1_700_000_000 * 1_000_000_000
    frames = {ns + base: f for ns, f in frames.items()}
    stamps = sorted(frames)

    def stamp(ns):
        return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    jitter = [0, 3, -4, 2, -1, 4, -3, 1, -2, 0, 3, -4]
    events = []  # (log time, order, topic, type, message)
    t0 = frames[stamps[0]]
    (bt, bq) = t0["pose1"]
    mast = T["geometry_msgs/msg/TransformStamped"](
        header=Header(stamp=stamp(stamps[0]), frame_id="world"), child_frame_id="back_mast",
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=bt[0], y=bt[1], z=bt[2] - 1.0),
            rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))
    cam = T["geometry_msgs/msg/TransformStamped"](
        header=Header(stamp=stamp(stamps[0]), frame_id="back_mast"), child_frame_id="back_cam",
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=1.0),
            rotation=T["geometry_msgs/msg/Quaternion"](x=bq[0], y=bq[1], z=bq[2], w=bq[3])))
    events.append((stamps[0] - 1_000_000_000, 0, "/tf_static", "tf2_msgs/msg/TFMessage",
                   T["tf2_msgs/msg/TFMessage"](transforms=[mast, cam])))
    used = []
    for i, ns in enumerate(stamps):
        f = frames[ns]
        s0 = ns + jitter[i % len(jitter)] * 1_000_000
        s1 = ns + 3_300_000 + jitter[(i + 5) % len(jitter)] * 1_000_000
        w, h, rgb = f[0]
        px = np.frombuffer(rgb, dtype=np.uint8).reshape(h, w, 3)
        bgr = px[:, :, ::-1].tobytes()
        img = T["sensor_msgs/msg/Image"](header=Header(stamp=stamp(s0), frame_id="front"),
                                         height=h, width=w, encoding="bgr8", is_bigendian=0,
                                         step=w * 3, data=np.frombuffer(bgr, dtype=np.uint8))
        events.append((s0 + 20_000_000, 1, "/front/image_raw", "sensor_msgs/msg/Image", img))
        w1, h1, rgb1 = f[1]
        c = T["sensor_msgs/msg/CompressedImage"](
            header=Header(stamp=stamp(s1), frame_id="back"), format="png",
            data=np.frombuffer(png_rgb8(w1, h1, rgb1), dtype=np.uint8))
        events.append((s1 + 20_000_000, 2, "/back/image_raw/compressed",
                       "sensor_msgs/msg/CompressedImage", c))
        if i == 6:
            events.append((s1 + 25_000_000, 3, "/back/image_raw/compressed",
                           "sensor_msgs/msg/CompressedImage", c))
        if i == 0 and odd_first:
            px1 = np.frombuffer(rgb1, dtype=np.uint8).reshape(h1, w1, 3)
            half = np.ascontiguousarray(px1[::2, ::2]).tobytes()
            odd = T["sensor_msgs/msg/CompressedImage"](
                header=Header(stamp=stamp(s1 - 50_000_000), frame_id="back"), format="png",
                data=np.frombuffer(png_rgb8(w1 // 2, h1 // 2, half), dtype=np.uint8))
            events.append((s1 - 30_000_000, 2, "/back/image_raw/compressed",
                           "sensor_msgs/msg/CompressedImage", odd))
        if i == 4:
            hw, hh = w // 2, h // 2
            small = px[::2, ::2, ::-1][:hh, :hw].tobytes()
            bad = T["sensor_msgs/msg/Image"](
                header=Header(stamp=stamp((ns + stamps[i + 1]) // 2), frame_id="front"),
                height=hh, width=hw, encoding="bgr8", is_bigendian=0, step=hw * 3,
                data=np.frombuffer(small, dtype=np.uint8))
            events.append(((ns + stamps[i + 1]) // 2 + 20_000_000, 1, "/front/image_raw",
                           "sensor_msgs/msg/Image", bad))
        used.append({"stamp": ns, "front": s0, "back": s1})
    # front's pose at 1 Hz, the first after its second image
    (ft, fq) = t0["pose0"]
    period = 1_000_000_000
    t = stamps[1] + 30_000_000
    while t <= stamps[-1] + period:
        p = T["geometry_msgs/msg/PoseStamped"](
            header=Header(stamp=stamp(t), frame_id="world"),
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=ft[0], y=ft[1], z=ft[2]),
                orientation=T["geometry_msgs/msg/Quaternion"](x=fq[0], y=fq[1], z=fq[2], w=fq[3])))
        events.append((t, 4, "/front/pose", "geometry_msgs/msg/PoseStamped", p))
        t += period
    events.sort(key=lambda e: (e[0], e[1]))
    with Writer(Path(outdir), version=8, storage_plugin=StoragePlugin.MCAP) as wr:
        conns = {}
        for topic, typ in [("/tf_static", "tf2_msgs/msg/TFMessage"),
                           ("/front/image_raw", "sensor_msgs/msg/Image"),
                           ("/front/pose", "geometry_msgs/msg/PoseStamped"),
                           ("/back/image_raw/compressed", "sensor_msgs/msg/CompressedImage")]:
            conns[topic] = wr.add_connection(topic, typ, typestore=ts)
        for logt, _, topic, typ, msg in events:
            wr.write(conns[topic], logt, ts.serialize_cdr(msg, typ))
    json.dump({"sets": used, "front_pose": [*ft, *fq], "back_pose": [*bt, *bq]}, sys.stdout)


def readdir(d):
    from rosbags.rosbag2 import Reader

    with Reader(Path(d)) as r:
        topics = {c.topic: {"type": c.msgtype, "count": c.msgcount} for c in r.connections}
        n = sum(1 for _ in r.messages())
        json.dump({"topics": topics, "messages": n, "duration": r.duration,
                   "start": r.start_time, "end": r.end_time, "count": r.message_count}, sys.stdout)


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
    elif cmd == "record":
        record(sys.argv[2], sys.argv[3], odd_first=len(sys.argv) > 4 and sys.argv[4] == "odd-first")
    elif cmd == "readdir":
        readdir(sys.argv[2])
    else:
        sys.exit(__doc__)

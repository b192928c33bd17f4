"""Plays two (or more) 360° cameras onto a DDS graph with standard ROS 2 types only.

Eclipse Cyclone DDS, not our code: each camera publishes sensor_msgs/msg/Image (rgb8) on
/<cam>/image_raw and its body pose as geometry_msgs/msg/PoseStamped on /<cam>/pose, as a
camera driver and a localisation node would. There is no /scene/info and no project type.

Input: --frames DIR with frames.json ({"width", "height", "cameras": [names],
"offsets_ns": [per frame], "poses": [[x,y,z,qx,qy,qz,qw] per camera]}) and
<frame>_<camera>.rgb (raw rgb8). Frame f is stamped and sent at --base-ns + offsets_ns[f]
on the wall clock (poses are published at 10 Hz from --base-ns − 1 s on, so every ingest
node knows its pose before its first image).

With --bad-camera C, camera C also sends what a broken driver might: before the stream a
2x1 image (a stray first frame must not fix the stream's size), an image in an
unsupported encoding (yuv422), one whose data is cut short, one that is not
equirectangular (square); after frame 0, frame 0 again (a duplicate stamp); after frame 2,
a frame stamped in 2038 (it must not move the stream); after frame 3, a frame with
another camera's frame_id; and one pose in frame "map". The ingest node must refuse those
seven frames (and the pose) and lose nothing else.
"""

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from dds_render_client import Header, Image, Point, Pose, Quaternion, Time  # noqa: E402

from dataclasses import dataclass  # noqa: E402
from cyclonedds.core import Policy, Qos  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402


@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs.msg.dds_.PoseStamped_"):
    header: Header
    pose: Pose


def stamp(ns):
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def sleep_until(ns):
    while True:
        d = ns - time.time_ns()
        if d <= 0:
            return
        time.sleep(min(d * 1e-9, 0.02))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", required=True)
    ap.add_argument("--base-ns", type=int, required=True)
    ap.add_argument("--bad-camera", type=int, default=None)
    a = ap.parse_args()
    spec = json.load(open(os.path.join(a.frames, "frames.json")))
    w, h, names = spec["width"], spec["height"], spec["cameras"]
    qos = Qos(
        Policy.Reliability.Reliable(duration(milliseconds=100)),
        Policy.History.KeepLast(8),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )
    dp = DomainParticipant(0)
    img_w = [DataWriter(dp, Topic(dp, f"rt/{n}/image_raw", Image, qos=qos), qos=qos) for n in names]
    pose_w = [DataWriter(dp, Topic(dp, f"rt/{n}/pose", PoseStamped, qos=qos), qos=qos) for n in names]

    def pose_msg(c, ns):
        x, y, z, qx, qy, qz, qw = spec["poses"][c]
        return PoseStamped(header=Header(stamp=stamp(ns), frame_id="world"),
                           pose=Pose(position=Point(x=x, y=y, z=z),
                                     orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)))

    def image(c, ns, data, width=w, height=h, encoding="rgb8"):
        return Image(header=Header(stamp=stamp(ns), frame_id=names[c]), height=height, width=width,
                     encoding=encoding, is_bigendian=0, step=3 * width, data=list(data))

    def frame_bytes(f, c):
        return open(os.path.join(a.frames, f"{f}_{c}.rgb"), "rb").read()

    t = a.base_ns - 1_000_000_000
    while t < a.base_ns:
        sleep_until(t)
        for c in range(len(names)):
            pose_w[c].write(pose_msg(c, t))
        if a.bad_camera is not None and t == a.base_ns - 500_000_000:
            b, d = a.bad_camera, frame_bytes(0, a.bad_camera)
            img_w[b].write(image(b, t - 1, bytes(6), width=2, height=1))
            img_w[b].write(image(b, t, d, encoding="yuv422"))
            img_w[b].write(image(b, t + 1, d[: len(d) // 2]))
            img_w[b].write(image(b, t + 2, d[: 3 * h * h], width=h))
        t += 100_000_000
    for f, off in enumerate(spec["offsets_ns"]):
        ns = a.base_ns + off
        sleep_until(ns)
        for c in range(len(names)):
            pose_w[c].write(pose_msg(c, ns))
            img_w[c].write(image(c, ns, frame_bytes(f, c)))
        b = a.bad_camera
        if f == 0 and b is not None:
            img_w[b].write(image(b, ns, frame_bytes(0, b)))
        if f == 2 and b is not None:
            img_w[b].write(image(b, 2_147_000_000 * 1_000_000_000, frame_bytes(2, b)))
            bad_pose = pose_msg(b, ns)
            bad_pose.header.frame_id = "map"
            pose_w[b].write(bad_pose)
        if f == 3 and b is not None:
            other = image(b, ns + 1, frame_bytes(3, b))
            other.header.frame_id = names[(b + 1) % len(names)]
            img_w[b].write(other)
    print(f"published {len(spec['offsets_ns'])} frames of {len(names)} cameras", file=sys.stderr)
    # keep the writers alive until reliable delivery is done
    time.sleep(3.0)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""One camera that bursts: publishes --frames rgb8 frames of --width x --width/2 at --rate Hz
on /<cam>/image_raw (Eclipse Cyclone DDS, standard ROS 2 types; reliable, keep last 8, as a
camera driver would) with its pose on /<cam>/pose first, then waits for delivery.
Prints the number of frames written."""

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from dds_camera_publisher import PoseStamped, stamp  # noqa: E402
from dds_render_client import Header, Image, Point, Pose, Quaternion  # noqa: E402

from cyclonedds.core import Policy, Qos  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--camera", default="cam0")
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--rate", type=float, default=200.0)
    ap.add_argument("--width", type=int, default=256)
    a = ap.parse_args()
    w, h = a.width, a.width // 2
    qos = Qos(
        Policy.Reliability.Reliable(duration(milliseconds=100)),
        Policy.History.KeepLast(8),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )
    dp = DomainParticipant(0)
    img_w = DataWriter(dp, Topic(dp, f"rt/{a.camera}/image_raw", Image, qos=qos), qos=qos)
    pose_w = DataWriter(dp, Topic(dp, f"rt/{a.camera}/pose", PoseStamped, qos=qos), qos=qos)
    t0 = time.time_ns()
    pose = PoseStamped(header=Header(stamp=stamp(t0 - 1_000_000), frame_id="world"),
                       pose=Pose(position=Point(x=0.0, y=0.0, z=2.5),
                                 orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)))
    # matched first (discovery on loopback), then the pose, then the burst
    deadline = time.time() + 20
    while not img_w.get_matched_subscriptions() and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    pose_w.write(pose)
    data = [((i * 7) % 251) for i in range(3 * w * h)]
    period = 1.0 / a.rate
    start = time.time()
    for k in range(a.frames):
        ns = t0 + int(k * period * 1e9)
        img_w.write(Image(header=Header(stamp=stamp(ns), frame_id=a.camera), height=h, width=w,
                          encoding="rgb8", is_bigendian=0, step=3 * w, data=data))
        wait = start + (k + 1) * period - time.time()
        if wait > 0:
            time.sleep(wait)
    print(f"wrote {a.frames} frames in {time.time() - start:.2f} s", file=sys.stderr)
    time.sleep(3.0)
    return 0


if __name__ == "__main__":
    sys.exit(main())

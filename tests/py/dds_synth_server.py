"""A remote view synthesizer that is not ours: Eclipse Cyclone DDS (PyPI `cyclonedds`)
serving stitch4d/srv/SynthesizeView (msgs/srv/SynthesizeView.srv, types declared here by
hand) in the Cyclone DDS request mapping, as a generative model on a GPU host would.

Its "model" is deliberately simple and checkable: the bridge is the two endpoint
panoramas blended pixel by pixel by the bridge's position along the segment,
t = |target − a| / (|target − a| + |target − b|), image = round((1 − t)·a + t·b), with
confidence 0.75 everywhere. The first --refuse-first requests are refused with status 2
("model warming up"), so the client's fallback is exercised too.

Runs until SIGINT/SIGTERM, then writes --stats (JSON: requests, served, refused, sizes).
Run inside a network namespace with only loopback (CYCLONEDDS_URI: cyclonedds-loopback.xml).
"""

import argparse
import json
import os
import signal
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from dds_render_client import Header, Image, Pose, Time  # noqa: E402,F401

import numpy as np  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from cyclonedds.core import Policy, Qos  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
import cyclonedds.idl.types as types  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402


# msgs/msg/SynthesisSource.msg, field for field.
@dataclass
class SynthesisSource(IdlStruct, typename="stitch4d.msg.dds_.SynthesisSource_"):
    pose: Pose
    image: Image
    range: Image
    dynamic_mask: Image
    depth_confidence: Image


# msgs/srv/SynthesizeView.srv, each half after the mapping's {guid, seq} request id.
@dataclass
class SynthesizeViewRequest(IdlStruct, typename="stitch4d.srv.dds_.SynthesizeView_Request_"):
    guid: types.uint64
    seq: types.int64
    time: types.float64
    target: Pose
    width: types.uint32
    height: types.uint32
    sources: types.sequence[SynthesisSource]


@dataclass
class SynthesizeViewResponse(IdlStruct, typename="stitch4d.srv.dds_.SynthesizeView_Response_"):
    guid: types.uint64
    seq: types.int64
    status: types.uint8
    message: str
    image: Image
    confidence: Image


STATUS_OK, STATUS_INVALID_REQUEST, STATUS_FAILED = 0, 1, 2


def position(p):
    return np.array([p.position.x, p.position.y, p.position.z])


def empty():
    return Image(header=Header(stamp=Time(0, 0), frame_id=""), height=0, width=0,
                 encoding="", is_bigendian=0, step=0, data=[])


def synthesize(req):
    """(status, message, rgb8 HxWx3, confidence HxW) for one request."""
    if len(req.sources) != 2:
        return STATUS_INVALID_REQUEST, f"{len(req.sources)} sources, this model takes 2", None, None
    imgs = []
    for i, s in enumerate(req.sources):
        im = s.image
        if im.encoding != "rgb8" or (im.width, im.height) != (req.width, req.height):
            return (STATUS_INVALID_REQUEST,
                    f"source {i}: {im.encoding} {im.width}x{im.height}, want rgb8 {req.width}x{req.height}",
                    None, None)
        imgs.append(np.frombuffer(bytes(im.data), np.uint8).reshape(im.height, im.width, 3))
    c = position(req.target)
    da = np.linalg.norm(c - position(req.sources[0].pose))
    db = np.linalg.norm(c - position(req.sources[1].pose))
    t = da / (da + db)
    out = np.rint((1.0 - t) * imgs[0].astype(np.float64) + t * imgs[1].astype(np.float64))
    conf = np.full((req.height, req.width), 0.75, np.float32)
    return STATUS_OK, "", out.astype(np.uint8), conf


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--service", default="/stitch4d/synthesize_view")
    ap.add_argument("--refuse-first", type=int, default=0)
    ap.add_argument("--stats", required=True)
    a = ap.parse_args()
    rel = a.service.lstrip("/")
    qos = Qos(
        Policy.Reliability.Reliable(duration(milliseconds=100)),
        Policy.History.KeepLast(16),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )
    dp = DomainParticipant(0)
    rd = DataReader(dp, Topic(dp, f"rq/{rel}Request", SynthesizeViewRequest, qos=qos), qos=qos)
    w = DataWriter(dp, Topic(dp, f"rr/{rel}Reply", SynthesizeViewResponse, qos=qos), qos=qos)
    stop = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    stats = {"requests": 0, "served": 0, "refused": 0, "request_bytes_max": 0}
    times = set()
    print(f"serving {a.service}", file=sys.stderr, flush=True)
    while not stop:
        got = rd.take(N=16)
        if not got:
            time.sleep(0.005)
            continue
        for req in got:
            stats["requests"] += 1
            times.add(round(req.time, 6))
            size = sum(len(s.image.data) + len(s.range.data) + len(s.dynamic_mask.data)
                       + len(s.depth_confidence.data) for s in req.sources)
            stats["request_bytes_max"] = max(stats["request_bytes_max"], size)
            if stats["requests"] <= a.refuse_first:
                status, msg, img, conf = STATUS_FAILED, "model warming up", None, None
            else:
                status, msg, img, conf = synthesize(req)
            h = Header(stamp=Time(0, 0), frame_id="world")
            if status == STATUS_OK:
                stats["served"] += 1
                image = Image(header=h, height=req.height, width=req.width, encoding="rgb8",
                              is_bigendian=0, step=3 * req.width, data=list(img.tobytes()))
                confidence = Image(header=h, height=req.height, width=req.width, encoding="32FC1",
                                   is_bigendian=0, step=4 * req.width, data=list(conf.astype("<f4").tobytes()))
            else:
                stats["refused"] += 1
                image, confidence = empty(), empty()
            w.write(SynthesizeViewResponse(guid=req.guid, seq=req.seq, status=status, message=msg,
                                           image=image, confidence=confidence))
    stats["times"] = sorted(times)
    json.dump(stats, open(a.stats, "w"), indent=1)
    print(f"stopped: {stats['requests']} requests, {stats['served']} served", file=sys.stderr)


if __name__ == "__main__":
    main()

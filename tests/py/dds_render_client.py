"""A ROS 2 render client that is not ours: Eclipse Cyclone DDS (PyPI `cyclonedds`) with the
stitch4d message types declared from msgs/ by hand, standing in for `ros2 topic pub`.

Waits until the reconstruction node's /stitch4d/status reports at least --min-step steps,
sends every request of --requests (JSON list) on /stitch4d/render_request, collects the
RenderResults from /stitch4d/render_result, and writes <out>/results.json (id, status,
message, width, height, encoding, latency_ms, model_step) plus <out>/<id>.rgb (raw rgb8).
Run inside a network namespace with only loopback (CYCLONEDDS_URI: cyclonedds-loopback.xml).
"""

import argparse
import json
import os
import sys
import time

import numpy as np
from dataclasses import dataclass

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
import cyclonedds.idl.types as types
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


@dataclass
class Time(IdlStruct, typename="builtin_interfaces.msg.dds_.Time_"):
    sec: types.int32
    nanosec: types.uint32


@dataclass
class Header(IdlStruct, typename="std_msgs.msg.dds_.Header_"):
    stamp: Time
    frame_id: str


@dataclass
class Point(IdlStruct, typename="geometry_msgs.msg.dds_.Point_"):
    x: types.float64
    y: types.float64
    z: types.float64


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs.msg.dds_.Quaternion_"):
    x: types.float64
    y: types.float64
    z: types.float64
    w: types.float64


@dataclass
class Pose(IdlStruct, typename="geometry_msgs.msg.dds_.Pose_"):
    position: Point
    orientation: Quaternion


@dataclass
class Image(IdlStruct, typename="sensor_msgs.msg.dds_.Image_"):
    header: Header
    height: types.uint32
    width: types.uint32
    encoding: str
    is_bigendian: types.uint8
    step: types.uint32
    data: types.sequence[types.uint8]


@dataclass
class CompressedImage(IdlStruct, typename="sensor_msgs.msg.dds_.CompressedImage_"):
    header: Header
    format: str
    data: types.sequence[types.uint8]


# msgs/msg/RenderRequest.msg, field for field.
@dataclass
class RenderRequest(IdlStruct, typename="stitch4d.msg.dds_.RenderRequest_"):
    id: types.uint64
    scene_time: Time
    pose: Pose
    projection: types.uint8
    width: types.uint32
    height: types.uint32
    fx: types.float64
    fy: types.float64
    cx: types.float64
    cy: types.float64
    want_depth: bool
    deadline_ms: types.uint32
    image_format: str
    jpeg_quality: types.uint8


# msgs/msg/RenderResult.msg.
@dataclass
class RenderResult(IdlStruct, typename="stitch4d.msg.dds_.RenderResult_"):
    id: types.uint64
    status: types.uint8
    message: str
    header: Header
    model_step: types.uint64
    latency_ms: types.float64
    image: Image
    depth: Image
    waited_ms: types.float64
    compressed_image: CompressedImage


# msgs/msg/ReconStatus.msg.
@dataclass
class ReconStatus(IdlStruct, typename="stitch4d.msg.dds_.ReconStatus_"):
    header: Header
    step: types.uint64
    gaussians: types.uint32
    loss: types.float64
    frames_in_window: types.uint32
    window_start: Time
    window_end: Time
    step_ms: types.float64
    latency_ms: types.float64
    frames_received: types.uint64
    frames_dropped: types.uint64
    renders_ok: types.uint64
    renders_failed: types.uint64
    ingest_p50_ms: types.float64
    ingest_p99_ms: types.float64
    bridge_p50_ms: types.float64
    bridge_p99_ms: types.float64
    model_p50_ms: types.float64
    model_p99_ms: types.float64
    render_p50_ms: types.float64
    render_p99_ms: types.float64
    skipped_bridge_busy: types.uint64
    skipped_bridge_warmup: types.uint64
    skipped_admission: types.uint64
    skipped_recon_busy: types.uint64
    static_scene: types.uint64
    static_age_s: types.float64
    frames_trained: types.uint64


@dataclass
class KeyValue(IdlStruct, typename="diagnostic_msgs.msg.dds_.KeyValue_"):
    key: str
    value: str


@dataclass
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs.msg.dds_.DiagnosticStatus_"):
    level: types.uint8
    name: str
    message: str
    hardware_id: str
    values: types.sequence[KeyValue]


@dataclass
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs.msg.dds_.DiagnosticArray_"):
    header: Header
    status: types.sequence[DiagnosticStatus]


# sensor_msgs/msg/PointField and PointCloud2 (the node's /stitch4d/gaussians).
@dataclass
class PointField(IdlStruct, typename="sensor_msgs.msg.dds_.PointField_"):
    name: str
    offset: types.uint32
    datatype: types.uint8
    count: types.uint32


@dataclass
class PointCloud2(IdlStruct, typename="sensor_msgs.msg.dds_.PointCloud2_"):
    header: Header
    height: types.uint32
    width: types.uint32
    fields: types.sequence[PointField]
    is_bigendian: bool
    point_step: types.uint32
    row_step: types.uint32
    data: types.sequence[types.uint8]
    is_dense: bool


# The /stitch4d/render service in the Cyclone DDS request mapping (rmw_cyclonedds_cpp):
# a {guid, seq} request id before the fields, echoed in the reply.
@dataclass
class RenderServiceRequest(IdlStruct, typename="stitch4d.srv.dds_.Render_Request_"):
    guid: types.uint64
    seq: types.int64
    request: RenderRequest


@dataclass
class RenderServiceResponse(IdlStruct, typename="stitch4d.srv.dds_.Render_Response_"):
    guid: types.uint64
    seq: types.int64
    result: RenderResult


def to_msg(r):
    return RenderRequest(
        id=r["id"],
        scene_time=Time(sec=r["sec"], nanosec=r["nanosec"]),
        pose=Pose(Point(*r["position"]), Quaternion(*r["orientation"])),
        projection=r.get("projection", 0),
        width=r["width"],
        height=r["height"],
        fx=r["fx"],
        fy=r["fy"],
        cx=r["cx"],
        cy=r["cy"],
        want_depth=r.get("want_depth", False),
        deadline_ms=r.get("deadline_ms", 0),
        image_format=r.get("image_format", ""),
        jpeg_quality=r.get("jpeg_quality", 0),
    )


def write_compressed(out, stem, c):
    """Writes a reply's CompressedImage as <stem>.jpg / <stem>.png (nothing when empty)."""
    if not c.data:
        return
    ext = "png" if "png" in c.format else "jpg"
    with open(os.path.join(out, f"{stem}.{ext}"), "wb") as f:
        f.write(bytes(c.data))


def wait_matched(matched, what, deadline):
    """Waits until `matched()` is non-empty (then 0.5 s more, for the other side to see
    us too); False, after printing `what`, when `deadline` passes first."""
    while not matched():
        if time.time() > deadline:
            print(what, file=sys.stderr)
            return False
        time.sleep(0.05)
    time.sleep(0.5)
    return True


def call_service(dp, qos, reqs, out, deadline):
    """Calls /stitch4d/render once per request, one at a time; returns result dicts."""
    w = DataWriter(dp, Topic(dp, "rq/stitch4d/renderRequest", RenderServiceRequest, qos=qos), qos=qos)
    rd = DataReader(dp, Topic(dp, "rr/stitch4d/renderReply", RenderServiceResponse, qos=qos), qos=qos)
    if not wait_matched(lambda: w.get_matched_subscriptions() and rd.get_matched_publications(),
                        "service endpoints not matched", deadline):
        return []
    done = []
    for seq, r in enumerate(reqs, start=1):
        t0 = time.time()
        w.write(RenderServiceRequest(guid=0x5EED, seq=seq, request=to_msg(r)))
        got = None
        while got is None and time.time() < deadline:
            for s in rd.take(4):
                if s.guid == 0x5EED and s.seq == seq:
                    got = s
            time.sleep(0.002)
        if got is None:
            print(f"no service reply for request {r['id']}", file=sys.stderr)
            return done
        res = got.result
        done.append(dict(id=res.id, status=res.status, message=res.message, width=res.image.width,
                         height=res.image.height, encoding=res.image.encoding,
                         bytes=len(res.image.data), compressed_format=res.compressed_image.format,
                         compressed_bytes=len(res.compressed_image.data),
                         round_trip_ms=(time.time() - t0) * 1e3))
        if res.image.data:
            with open(os.path.join(out, f"service_{res.id}.rgb"), "wb") as f:
                f.write(bytes(res.image.data))
        write_compressed(out, f"service_{res.id}", res.compressed_image)
    return done


def flood(a, res_t, req_w, diag_r, base, deadline):
    """A hostile client: --flood copies of one request written back to back (ids 1e6 + k),
    then every reply collected until 5 s pass without one; with the node's own count of
    requests the transport lost (its /diagnostics), what no one accounts for is known."""
    fqos = Qos(
        Policy.Reliability.Reliable(duration(milliseconds=100)),
        Policy.History.KeepLast(a.flood + 64),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )
    res_r = DataReader(res_t.participant, res_t, qos=fqos)
    if not wait_matched(res_r.get_matched_publications,
                        "no publisher on rt/stitch4d/render_result", deadline):
        return 2
    first = 1_000_000
    t0 = time.time()
    for k in range(a.flood):
        req_w.write(to_msg(dict(base, id=first + k)))
    send_s = time.time() - t0
    got, quiet = {}, time.time()
    while time.time() < deadline and time.time() - quiet < 5.0 and len(got) < a.flood:
        for s in res_r.take(512):
            if first <= s.id < first + a.flood and s.id not in got:
                got[s.id] = s.status
                quiet = time.time()
        time.sleep(0.002)
    time.sleep(2.5)  # a /diagnostics message from after the flood (1 Hz)
    lost = []
    for d in diag_r.take(16):
        for st in d.status:
            for kv in st.values:
                if kv.key == "requests lost by the transport":
                    lost.append(int(kv.value))
    statuses = {}
    for v in got.values():
        statuses[str(v)] = statuses.get(str(v), 0) + 1
    report = dict(sent=a.flood, send_s=send_s, answered=len(got), statuses=statuses,
                  lost_counted=max(lost) if lost else None)
    print(f"flood: {report}", file=sys.stderr)
    json.dump(report, open(os.path.join(a.out, "flood.json"), "w"), indent=1)
    return 0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--requests", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--min-step", type=int, default=1)
    ap.add_argument("--min-frames", type=int, default=0,
                    help="also wait until the status reports this many frame sets received")
    ap.add_argument("--settle-steps", type=int, default=0,
                    help="then wait this many more steps, so the newest frames are trained "
                         "before the renders are scored")
    ap.add_argument("--timeout", type=float, default=120.0)
    ap.add_argument("--in-flight", type=int, default=4)
    ap.add_argument("--service-requests", help="JSON list sent through the /stitch4d/render service")
    ap.add_argument("--flood", type=int, default=0,
                    help="instead: write this many copies of the first request as fast as "
                         "possible, then count what came back (<out>/flood.json)")
    a = ap.parse_args()
    reqs = json.load(open(a.requests))
    os.makedirs(a.out, exist_ok=True)

    qos = Qos(
        Policy.Reliability.Reliable(duration(milliseconds=100)),
        Policy.History.KeepLast(64),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )
    dp = DomainParticipant(0)
    req_w = DataWriter(dp, Topic(dp, "rt/stitch4d/render_request", RenderRequest, qos=qos), qos=qos)
    res_t = Topic(dp, "rt/stitch4d/render_result", RenderResult, qos=qos)
    res_r = DataReader(dp, res_t, qos=qos)
    sqos = Qos(
        Policy.Reliability.Reliable(duration(milliseconds=100)),
        Policy.History.KeepLast(4),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )
    st_r = DataReader(dp, Topic(dp, "rt/stitch4d/status", ReconStatus, qos=sqos), qos=sqos)
    diag_r = DataReader(dp, Topic(dp, "rt/diagnostics", DiagnosticArray, qos=sqos), qos=sqos)
    cloud_r = DataReader(dp, Topic(dp, "rt/stitch4d/gaussians", PointCloud2, qos=sqos), qos=sqos)

    deadline = time.time() + a.timeout
    seen = dict(step=-1, frames=-1, last=None)

    def wait_status(done, what):
        """Reads /stitch4d/status until `done()`; False (and why, on stderr) at the deadline."""
        while not done():
            if time.time() > deadline:
                print(f"timed out waiting for {what} (last step {seen['step']}, frames "
                      f"{seen['frames']})", file=sys.stderr)
                return False
            for s in st_r.take(16):
                seen["step"] = max(seen["step"], s.step)
                seen["frames"] = max(seen["frames"], s.frames_received)
                seen["last"] = s
            time.sleep(0.05)
        return True

    if not wait_status(lambda: seen["step"] >= a.min_step and seen["frames"] >= a.min_frames,
                       f"status step >= {a.min_step} and frames >= {a.min_frames}"):
        return 2
    settled = seen["step"] + a.settle_steps
    if not wait_status(lambda: seen["step"] >= settled,
                       f"{a.settle_steps} steps after the frames were in"):
        return 2
    step, frames, last = seen["step"], seen["frames"], seen["last"]
    print(f"node at step {step}, {frames} frame sets in", file=sys.stderr)
    with open(os.path.join(a.out, "status.json"), "w") as f:
        json.dump({"step": last.step, "frames_received": last.frames_received,
                   "frames_dropped": last.frames_dropped, "latency_ms": last.latency_ms}, f)
    # The request reader must be matched too before the first write.
    if not wait_matched(req_w.get_matched_subscriptions,
                        "no subscriber on rt/stitch4d/render_request", deadline):
        return 2

    if a.flood:
        return flood(a, res_t, req_w, diag_r, reqs[0], deadline)

    # At most --in-flight requests outstanding, like a well-behaved client; a STATUS_BUSY
    # answer (5) is counted and the request sent again.
    todo = list(reqs)
    sent = {}
    results = {}
    busy = 0
    while (todo or len(results) < len(sent)) and time.time() < deadline:
        while todo and len(sent) - len(results) < a.in_flight:
            r = todo.pop(0)
            msg = to_msg(r)
            sent[r["id"]] = (time.time(), r)
            req_w.write(msg)
        for s in res_r.take(64):
            if s.id not in sent or s.id in results:
                continue
            t_sent, r = sent[s.id]
            if s.status == 5:
                busy += 1
                del sent[s.id]
                todo.append(r)
                continue
            results[s.id] = dict(
                id=s.id,
                status=s.status,
                message=s.message,
                width=s.image.width,
                height=s.image.height,
                encoding=s.image.encoding,
                latency_ms=s.latency_ms,
                waited_ms=s.waited_ms,
                round_trip_ms=(time.time() - t_sent) * 1e3,
                model_step=s.model_step,
            )
            if s.image.data:
                with open(os.path.join(a.out, f"{s.id}.rgb"), "wb") as f:
                    f.write(bytes(s.image.data))
            results[s.id]["compressed_format"] = s.compressed_image.format
            results[s.id]["compressed_bytes"] = len(s.compressed_image.data)
            write_compressed(a.out, str(s.id), s.compressed_image)
        time.sleep(0.002)
    print(f"{len(results)} of {len(reqs)} results, {busy} busy answers", file=sys.stderr)
    json.dump(sorted(results.values(), key=lambda x: x["id"]), open(os.path.join(a.out, "results.json"), "w"), indent=1)
    diags = [
        dict(level=st.level, name=st.name, message=st.message, values={kv.key: kv.value for kv in st.values})
        for d in diag_r.take(16)
        for st in d.status
    ]
    json.dump(diags, open(os.path.join(a.out, "diagnostics.json"), "w"), indent=1)
    # the newest point cloud (published every 2 s): wait for one if none came yet
    clouds, t_cloud = [], time.time() + 10.0
    while not clouds and time.time() < t_cloud:
        clouds = cloud_r.take(4)
        time.sleep(0.05)
    if clouds:
        c = clouds[-1]
        pts = np.frombuffer(bytes(c.data), dtype="<f4").reshape(-1, c.point_step // 4)
        json.dump({"width": c.width, "point_step": c.point_step, "frame_id": c.header.frame_id,
                   "fields": [[f.name, f.offset, f.datatype, f.count] for f in c.fields],
                   "xyz_min": pts[:, :3].min(axis=0).tolist(), "xyz_max": pts[:, :3].max(axis=0).tolist(),
                   "opacity_min": float(pts[:, 4].min()), "opacity_max": float(pts[:, 4].max())},
                  open(os.path.join(a.out, "cloud.json"), "w"))
    if a.service_requests:
        sreqs = json.load(open(a.service_requests))
        sres = call_service(dp, qos, sreqs, a.out, deadline)
        json.dump(sres, open(os.path.join(a.out, "service.json"), "w"), indent=1)
        print(f"{len(sres)} of {len(sreqs)} service replies", file=sys.stderr)
        if len(sres) < len(sreqs):
            return 4
    return 0 if len(results) == len(reqs) else 3


if __name__ == "__main__":
    sys.exit(main())

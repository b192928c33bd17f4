//! Render serving: turns `stitch4d/msg/RenderRequest`s into `RenderResult`s from the
//! engine's latest [`Snapshot`], never waiting for a training step.
//!
//! Requests are validated first (size, intrinsics, pose, projection, time), so a bad one
//! gets `STATUS_INVALID_REQUEST` with the offending field named instead of an error deep
//! in the rasterizer. The queue is bounded (`STATUS_BUSY` when full: a request flood
//! costs at most `queue` requests of memory) and every request has a deadline from its
//! arrival (`STATUS_DEADLINE_EXCEEDED` when it could not start in time). Transport-free:
//! the ROS node, the service and the tests drive the same [`RenderServer`].

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use glam::{DQuat, DVec3};
use serde::{Deserialize, Serialize};

use crate::geometry::{CubeFace, Erp, Pinhole, PinholeCamera, Pose};
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::convert::{compress_rgb8, float_image, rgb8_image, ImageDecodeError};
use crate::msgs::sensor_msgs::Image;
use crate::msgs::std_msgs::Header;
use crate::msgs::stitch4d::{RenderRequest, RenderResult};
use crate::recon::model::render_options;
use crate::recon::{PerLocationRender, Snapshot, SnapshotCell, TimeMap};
use crate::splat::{render_erp, Backend, MIN_SURFACE_ALPHA};

/// Limits of the render service (config section `render`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RenderLimits {
    /// Largest width or height, px. Default 4096.
    pub max_side: u32,
    /// Largest `width × height`, px. Default 4,194,304 (2048²): an rgb8 reply ≤ 12 MB.
    pub max_pixels: u64,
    /// Requests waiting at most; more are answered `STATUS_BUSY`. Default 16.
    pub queue: usize,
    /// Deadline of a request that gives none (`deadline_ms = 0`), ms. Default 2000.
    pub default_deadline_ms: u32,
    /// How far outside the model's time range a request may ask, as a fraction of that
    /// range (the motion model extrapolates poorly). Default 0.05.
    pub time_margin: f64,
    /// The node's memory for rendering, MB: a render's estimate ([`render_bytes`]) plus
    /// the replies the node's writers still hold must fit, checked before the render
    /// starts. A request that alone needs more is `STATUS_INVALID_REQUEST`; one that fits
    /// only once held replies are replaced is `STATUS_BUSY`. Default 320: every request
    /// inside the default size limits fits beside the replies held after it (a 2048²
    /// pinhole render with depth needs ≈ 114 MB, a 2896×1448 panorama with depth ≈ 257 MB).
    pub budget_mb: u64,
}

impl Default for RenderLimits {
    fn default() -> Self {
        Self {
            max_side: 4096,
            max_pixels: 2048 * 2048,
            queue: 16,
            default_deadline_ms: 2000,
            time_margin: 0.05,
            budget_mb: 320,
        }
    }
}

impl RenderLimits {
    pub fn validate(&self) -> Result<(), String> {
        if self.max_side == 0 || self.max_pixels == 0 || self.queue == 0 || self.budget_mb == 0 {
            return Err(
                "render limits max_side, max_pixels, queue and budget_mb must be > 0".into(),
            );
        }
        if !(self.time_margin.is_finite() && self.time_margin >= 0.0) {
            return Err(format!(
                "render time_margin must be finite and ≥ 0, got {}",
                self.time_margin
            ));
        }
        Ok(())
    }
}

/// Counts of answered requests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct RenderCounts {
    pub ok: u64,
    pub invalid: u64,
    pub no_model: u64,
    pub time_out_of_range: u64,
    pub deadline_exceeded: u64,
    pub busy: u64,
}

impl RenderCounts {
    pub fn failed(&self) -> u64 {
        self.invalid + self.no_model + self.time_out_of_range + self.deadline_exceeded + self.busy
    }

    /// Adds `other`'s counts (the node's total over its lanes).
    pub fn add(&mut self, other: &RenderCounts) {
        self.ok += other.ok;
        self.invalid += other.invalid;
        self.no_model += other.no_model;
        self.time_out_of_range += other.time_out_of_range;
        self.deadline_exceeded += other.deadline_exceeded;
        self.busy += other.busy;
    }

    fn count(&mut self, status: u8) {
        match status {
            RenderResult::STATUS_OK => self.ok += 1,
            RenderResult::STATUS_INVALID_REQUEST => self.invalid += 1,
            RenderResult::STATUS_NO_MODEL => self.no_model += 1,
            RenderResult::STATUS_TIME_OUT_OF_RANGE => self.time_out_of_range += 1,
            RenderResult::STATUS_DEADLINE_EXCEEDED => self.deadline_exceeded += 1,
            _ => self.busy += 1,
        }
    }
}

/// What a valid request asks for, in the crate's own conventions.
#[derive(Debug, Clone)]
pub enum RenderView {
    /// A pinhole camera (internal pixel-centre convention: centres at i + 0.5).
    Pinhole(PinholeCamera),
    /// An equirectangular panorama at a body pose.
    Erp { erp: Erp, pose: Pose },
}

struct Pending {
    req: RenderRequest,
    arrived: Instant,
}

/// Rasterizer state per pixel of one pass (colour, alpha, depth, per-pixel lists and the
/// tile intersections): a 2048² render in one pass raised the node's RSS by 455 MB
/// (≈ 108 bytes per pixel, issue 32), 100 of them the rasterizer's.
const RASTER_BYTES_PER_PX: u64 = 100;

/// Copies of a reply alive while it is sent: the buffers, the message, its encoding.
const REPLY_COPIES: u64 = 3;

/// The memory a render of `view` needs at its peak, bytes (an estimate, calibrated on
/// the measured peaks: 2048² pinhole with depth, tiled, +111 MB; estimated 114 MB): the
/// reply's copies (rgb8, and 32FC1 when `want_depth`) plus the rasterizer's state of one
/// pass — one [`RENDER_TILE`]² tile of a pinhole render; for a panorama one cube face,
/// the six faces' outputs (20 bytes per pixel) and the float panorama (16 per pixel).
pub fn render_bytes(view: &RenderView, want_depth: bool) -> u64 {
    let reply = |px: u64| REPLY_COPIES * px * if want_depth { 7 } else { 3 };
    match view {
        RenderView::Pinhole(cam) => {
            let px = (cam.intrinsics.width * cam.intrinsics.height) as u64;
            reply(px) + px.min((RENDER_TILE * RENDER_TILE) as u64) * RASTER_BYTES_PER_PX
        }
        RenderView::Erp { erp, .. } => {
            let px = (erp.width * erp.height) as u64;
            let face = ((erp.height / 2).max(8) as u64).pow(2);
            reply(px) + face * RASTER_BYTES_PER_PX + 6 * face * 20 + px * 16
        }
    }
}

/// The render memory of a node, shared by its render lanes: the bytes of replies the
/// transport's writers still hold (the transport keeps that up to date) and the estimates
/// of the renders running now (each lane reserves its render's before it starts).
#[derive(Debug, Default)]
pub struct RenderMemory {
    held: Arc<AtomicU64>,
    in_flight: AtomicU64,
}

/// A running render's share of [`RenderMemory`], given back when it is dropped.
pub(crate) struct Reservation {
    memory: Arc<RenderMemory>,
    bytes: u64,
}

impl Drop for Reservation {
    fn drop(&mut self) {
        self.memory
            .in_flight
            .fetch_sub(self.bytes, Ordering::AcqRel);
    }
}

impl RenderMemory {
    /// Reserves `need` bytes when held replies, running renders and `need` fit in
    /// `budget`; otherwise the bytes in use now (held, running).
    pub(crate) fn reserve(
        self: &Arc<Self>,
        need: u64,
        budget: u64,
    ) -> Result<Reservation, (u64, u64)> {
        let mut running = self.in_flight.load(Ordering::Acquire);
        loop {
            let held = self.held.load(Ordering::Relaxed);
            if held.saturating_add(running).saturating_add(need) > budget {
                return Err((held, running));
            }
            match self.in_flight.compare_exchange_weak(
                running,
                running + need,
                Ordering::AcqRel,
                Ordering::Acquire,
            ) {
                Ok(_) => {
                    return Ok(Reservation {
                        memory: self.clone(),
                        bytes: need,
                    })
                }
                Err(now) => running = now,
            }
        }
    }
}

/// Validates, queues and renders requests against the latest snapshot: one render lane
/// (one queue, one backend, renders one at a time). A node runs two
/// ([`RenderServer::lane`]), so that small renders never wait behind a large one; they
/// share the limits and the render memory.
pub struct RenderServer<B: Backend<f32>> {
    snapshots: SnapshotCell,
    time_map: TimeMapCell,
    backend: B,
    limits: RenderLimits,
    queue: VecDeque<Pending>,
    counts: RenderCounts,
    memory: Arc<RenderMemory>,
    /// Makes a new backend after each large render (see [`RenderServer::renewing_backend`]).
    renew: Option<Box<dyn Fn() -> B + Send>>,
}

/// Renders of more pixels than one [`RENDER_TILE`]² tile are *large*: a node serves them
/// on a lane of their own (a 2048² render takes seconds on a CPU; a 64² one, milliseconds).
pub fn is_large_render(req: &RenderRequest) -> bool {
    (req.width as u64) * (req.height as u64) > (RENDER_TILE * RENDER_TILE) as u64
}

fn mb(bytes: u64) -> f64 {
    bytes as f64 / (1u64 << 20) as f64
}

fn invalid(msg: impl Into<String>) -> (u8, String) {
    (RenderResult::STATUS_INVALID_REQUEST, msg.into())
}

/// The compression a request asks for (`image_format`): `None` for a raw rgb8 reply,
/// `Some("jpeg" | "png")` otherwise; anything else, or a JPEG quality for another format
/// or above 100, is refused naming the field.
pub fn reply_codec(req: &RenderRequest) -> Result<Option<&'static str>, (u8, String)> {
    let codec = match req.image_format.as_str() {
        "" | "rgb8" => None,
        "jpeg" => Some("jpeg"),
        "png" => Some("png"),
        other => {
            return Err(invalid(format!(
                "image_format {other:?}: use \"\" or \"rgb8\" (raw), \"jpeg\" or \"png\""
            )))
        }
    };
    let q = req.jpeg_quality;
    if q > 100 || (q != 0 && codec != Some("jpeg")) {
        return Err(invalid(format!(
            "jpeg_quality {q}: 1-100 for image_format \"jpeg\", 0 for the node's default or another format"
        )));
    }
    Ok(codec)
}

/// The answer to a request refused with `status` (no image): the one form of a refusal,
/// for the server and for the transport's reader when its inbox is full.
pub fn refusal(req: &RenderRequest, status: u8, message: String, arrived: Instant) -> RenderResult {
    RenderResult {
        id: req.id,
        status,
        message,
        header: Header {
            stamp: req.scene_time.clone(),
            frame_id: "world".into(),
        },
        model_step: 0,
        latency_ms: arrived.elapsed().as_secs_f64() * 1e3,
        // a refusal is answered when it is decided: it waited all that time
        waited_ms: arrived.elapsed().as_secs_f64() * 1e3,
        ..Default::default()
    }
}

/// Checks a request and converts it to a [`RenderView`] (ROS/OpenCV intrinsics → pixel
/// centres at i + 0.5; pose quaternion must be unit within 1e-3).
pub fn parse_request(
    req: &RenderRequest,
    limits: &RenderLimits,
) -> Result<RenderView, (u8, String)> {
    reply_codec(req)?;
    let (w, h) = (req.width, req.height);
    if w == 0 || h == 0 {
        return Err(invalid(format!(
            "size {w}x{h}: width and height must be > 0"
        )));
    }
    if w > limits.max_side || h > limits.max_side || w as u64 * h as u64 > limits.max_pixels {
        return Err(invalid(format!(
            "size {w}x{h} exceeds the limits (side ≤ {}, pixels ≤ {})",
            limits.max_side, limits.max_pixels
        )));
    }
    let p = &req.pose.position;
    let o = &req.pose.orientation;
    let t = DVec3::new(p.x, p.y, p.z);
    if !t.is_finite() {
        return Err(invalid(format!(
            "pose.position ({}, {}, {}) is not finite",
            p.x, p.y, p.z
        )));
    }
    let q = DQuat::from_xyzw(o.x, o.y, o.z, o.w);
    if !q.is_finite() || (q.length() - 1.0).abs() > 1e-3 {
        return Err(invalid(format!(
            "pose.orientation ({}, {}, {}, {}) is not a unit quaternion (norm {})",
            o.x,
            o.y,
            o.z,
            o.w,
            q.length()
        )));
    }
    let pose = Pose::new(q.normalize(), t);
    match req.projection {
        RenderRequest::PROJECTION_PINHOLE => {
            let (fx, fy, cx, cy) = (req.fx, req.fy, req.cx, req.cy);
            if !(fx.is_finite() && fy.is_finite() && fx > 0.0 && fy > 0.0) {
                return Err(invalid(format!(
                    "focal lengths fx = {fx}, fy = {fy} must be finite and > 0"
                )));
            }
            let inside = |c: f64, n: u32| c.is_finite() && c.abs() <= 4.0 * n as f64;
            if !(inside(cx, w) && inside(cy, h)) {
                return Err(invalid(format!(
                    "principal point ({cx}, {cy}) is not finite or lies far outside the {w}x{h} image"
                )));
            }
            Ok(RenderView::Pinhole(PinholeCamera {
                intrinsics: Pinhole {
                    width: w as usize,
                    height: h as usize,
                    fx,
                    fy,
                    cx: cx + 0.5,
                    cy: cy + 0.5,
                },
                pose,
            }))
        }
        RenderRequest::PROJECTION_EQUIRECTANGULAR => {
            if w != 2 * h {
                return Err(invalid(format!(
                    "equirectangular size {w}x{h}: width must be twice the height"
                )));
            }
            Ok(RenderView::Erp {
                erp: Erp::new(w as usize, h as usize),
                pose,
            })
        }
        other => Err(invalid(format!(
            "projection {other} is unknown (0 = pinhole, 1 = equirectangular)"
        ))),
    }
}

/// The stamp → model time mapping, shared with the training side: set once, when the
/// first frame fixes the stream's origin (a bag replay sets it before serving starts).
pub type TimeMapCell = std::sync::Arc<std::sync::OnceLock<TimeMap>>;

/// A cell already holding `map`.
pub fn fixed_time_map(map: TimeMap) -> TimeMapCell {
    let cell = TimeMapCell::default();
    let _ = cell.set(map);
    cell
}

impl<B: Backend<f32>> RenderServer<B> {
    pub fn new(
        snapshots: SnapshotCell,
        time_map: TimeMapCell,
        backend: B,
        limits: RenderLimits,
    ) -> Result<Self, String> {
        limits.validate()?;
        Ok(Self {
            snapshots,
            time_map,
            backend,
            limits,
            queue: VecDeque::new(),
            counts: RenderCounts::default(),
            memory: Arc::default(),
            renew: None,
        })
    }

    /// After each large render ([`is_large_render`]) the lane's backend is replaced by
    /// `make()`'s: a backend keeps its rasterizer's scratch for the next render (one
    /// tile's state, ≈ 26 MB at 512²), which a lane of small renders reuses and a lane of
    /// rare large ones would only hold.
    pub fn renewing_backend(mut self, make: impl Fn() -> B + Send + 'static) -> Self {
        self.renew = Some(Box::new(make));
        self
    }

    /// Another lane of the same node: the same snapshots, limits and render memory, a
    /// queue, counts and backend of its own.
    pub fn lane(&self, backend: B) -> Self {
        Self {
            snapshots: self.snapshots.clone(),
            time_map: self.time_map.clone(),
            backend,
            limits: self.limits.clone(),
            queue: VecDeque::new(),
            counts: RenderCounts::default(),
            memory: self.memory.clone(),
            renew: None,
        }
    }

    pub fn counts(&self) -> RenderCounts {
        self.counts
    }

    pub fn queued(&self) -> usize {
        self.queue.len()
    }

    /// Where the transport reports the bytes of replies its writers still hold (history
    /// kept for late readers and repairs), counted against `budget_mb`.
    pub fn held_replies(&self) -> Arc<AtomicU64> {
        self.memory.held.clone()
    }

    /// The render memory this lane shares with the node's other lane.
    pub fn memory(&self) -> Arc<RenderMemory> {
        self.memory.clone()
    }

    /// `Err` when `view` can never fit the node's render budget (the request is invalid).
    fn check_budget(&self, view: &RenderView, want_depth: bool) -> Result<u64, (u8, String)> {
        let need = render_bytes(view, want_depth);
        if need > self.budget_bytes() {
            return Err(invalid(format!(
                "this render needs ≈ {:.0} MB (reply and rasterizer), more than the node's render budget of {} MB (render budget_mb): ask for fewer pixels or no depth",
                mb(need),
                self.limits.budget_mb
            )));
        }
        Ok(need)
    }

    fn budget_bytes(&self) -> u64 {
        self.limits.budget_mb.saturating_mul(1 << 20)
    }

    /// Reserves `view`'s memory for its render, or `STATUS_BUSY` naming what holds the
    /// budget now (earlier replies still held, renders running on the other lane).
    fn reserve(&self, view: &RenderView, want_depth: bool) -> Result<Reservation, (u8, String)> {
        let need = self.check_budget(view, want_depth)?;
        self.memory
            .reserve(need, self.budget_bytes())
            .map_err(|(held, running)| {
                (
                    RenderResult::STATUS_BUSY,
                    format!(
                        "this render needs ≈ {:.0} MB and the node still holds {:.0} MB of earlier replies and {:.0} MB of renders running (render budget {} MB): try again later or smaller",
                        mb(need),
                        mb(held),
                        mb(running),
                        self.limits.budget_mb
                    ),
                )
            })
    }

    /// Queues a request; answers at once (`Some`) when it is refused (queue full or
    /// invalid: a bad request never takes a queue slot).
    pub fn submit(&mut self, req: RenderRequest, now: Instant) -> Option<RenderResult> {
        match parse_request(&req, &self.limits) {
            Err((status, msg)) => return Some(self.answer_error(&req, status, msg, now)),
            // more than the whole budget is refused at once (over what is free now is
            // decided when its render would start)
            Ok(view) => {
                if let Err((status, msg)) = self.check_budget(&view, req.want_depth) {
                    return Some(self.answer_error(&req, status, msg, now));
                }
            }
        }
        if self.queue.len() >= self.limits.queue {
            let msg = format!("render queue full ({} requests waiting)", self.queue.len());
            return Some(self.answer_error(&req, RenderResult::STATUS_BUSY, msg, now));
        }
        self.queue.push_back(Pending { req, arrived: now });
        None
    }

    /// Serves the oldest queued request (`None` when the queue is empty).
    pub fn serve_next(&mut self) -> Option<RenderResult> {
        let p = self.queue.pop_front()?;
        let large = is_large_render(&p.req);
        let r = self.serve(p.req, p.arrived);
        if let (true, Some(make)) = (large, &self.renew) {
            self.backend = make();
        }
        Some(r)
    }

    /// Validates and renders one request now (the service path and the queue's worker).
    pub fn serve(&mut self, req: RenderRequest, arrived: Instant) -> RenderResult {
        let start = Instant::now();
        let deadline_ms = if req.deadline_ms == 0 {
            self.limits.default_deadline_ms
        } else {
            req.deadline_ms
        };
        let waited = start.saturating_duration_since(arrived);
        if waited > Duration::from_millis(deadline_ms as u64) {
            let msg = format!(
                "waited {:.0} ms, past its deadline of {deadline_ms} ms",
                waited.as_secs_f64() * 1e3
            );
            return self.answer_error(&req, RenderResult::STATUS_DEADLINE_EXCEEDED, msg, arrived);
        }
        let view = match parse_request(&req, &self.limits) {
            Ok(v) => v,
            Err((status, msg)) => return self.answer_error(&req, status, msg, arrived),
        };
        // held until the render is done (the reply then counts as held by the transport)
        let _reserved = match self.reserve(&view, req.want_depth) {
            Ok(r) => r,
            Err((status, msg)) => return self.answer_error(&req, status, msg, arrived),
        };
        // a window for the process tests: a signal while a render is in progress
        crate::util::failpoint("render.mid");
        let snap = self.snapshots.load();
        let header = Header {
            stamp: req.scene_time.clone(),
            frame_id: "world".into(),
        };
        let rendered = self
            .render(&snap, &req, &view, &header)
            .and_then(|(image, depth)| {
                // validated at submit; a raw reply unless a codec was asked for
                match reply_codec(&req)? {
                    None => Ok((image, depth, Default::default())),
                    Some(codec) => compress_rgb8(&image, codec, req.jpeg_quality)
                        .map(|c| (Image::default(), depth, c))
                        .map_err(|e| {
                            (
                                RenderResult::STATUS_INVALID_REQUEST,
                                format!("render could not be compressed as {codec}: {e}"),
                            )
                        }),
                }
            });
        match rendered {
            Ok((image, depth, compressed_image)) => {
                let r = RenderResult {
                    id: req.id,
                    status: RenderResult::STATUS_OK,
                    message: String::new(),
                    header,
                    model_step: snap.step,
                    latency_ms: arrived.elapsed().as_secs_f64() * 1e3,
                    image,
                    depth: depth.unwrap_or_default(),
                    waited_ms: waited.as_secs_f64() * 1e3,
                    compressed_image,
                };
                self.counts.count(r.status);
                r
            }
            Err((status, msg)) => self.answer_error(&req, status, msg, arrived),
        }
    }

    fn answer_error(
        &mut self,
        req: &RenderRequest,
        status: u8,
        message: String,
        arrived: Instant,
    ) -> RenderResult {
        tracing::debug!("render request {}: {message}", req.id);
        self.counts.count(status);
        refusal(req, status, message, arrived)
    }

    /// Model time of a request, checked against the snapshot's range.
    fn model_time(&self, snap: &Snapshot, stamp: &Time) -> Result<f64, (u8, String)> {
        let (Some(map), Some((lo, hi))) = (self.time_map.get(), snap.time_range) else {
            return Err((
                RenderResult::STATUS_NO_MODEL,
                "no frames in the model yet".into(),
            ));
        };
        let t = map.model_time(stamp.to_nanos() as i64);
        let margin = self.limits.time_margin * ((hi - lo) as f64).max(1e-6);
        if !(t >= lo as f64 - margin && t <= hi as f64 + margin) {
            let s = |m: f64| map.stamp_ns(m) * 1e-9;
            return Err((
                RenderResult::STATUS_TIME_OUT_OF_RANGE,
                format!(
                    "scene_time {:.3} s is outside the model's time range [{:.3}, {:.3}] s",
                    stamp.to_nanos() as f64 * 1e-9,
                    s(lo as f64),
                    s(hi as f64)
                ),
            ));
        }
        Ok(t)
    }

    /// Renders the request's view as its messages: rgb8 and, when asked for, 32FC1 depth.
    fn render(
        &mut self,
        snap: &Arc<Snapshot>,
        req: &RenderRequest,
        view: &RenderView,
        header: &Header,
    ) -> Result<(Image, Option<Image>), (u8, String)> {
        let Some(model) = &snap.model else {
            return Err((
                RenderResult::STATUS_NO_MODEL,
                "the reconstruction has not taken its first step yet".into(),
            ));
        };
        let t = self.model_time(snap, &req.scene_time)?;
        let no_model = |e: String| (RenderResult::STATUS_NO_MODEL, e);
        match view {
            RenderView::Pinhole(cam) => {
                let g = model
                    .model_for(cam, PerLocationRender::Union)
                    .ok_or_else(|| no_model("model without locations".into()))?;
                let (rgb, depth) = render_tiled(
                    &mut self.backend,
                    g,
                    cam,
                    t,
                    &render_options(g.appearance),
                    req.want_depth,
                )
                .map_err(|e| no_model(format!("render failed: {e}")))?;
                let (w, h) = (cam.intrinsics.width as u32, cam.intrinsics.height as u32);
                let image = Image {
                    header: header.clone(),
                    height: h,
                    width: w,
                    encoding: "rgb8".into(),
                    is_bigendian: 0,
                    step: w * 3,
                    data: rgb,
                };
                let depth = depth.map(|data| Image {
                    header: header.clone(),
                    height: h,
                    width: w,
                    encoding: "32FC1".into(),
                    is_bigendian: 0,
                    step: w * 4,
                    data,
                });
                Ok((image, depth))
            }
            RenderView::Erp { erp, pose } => {
                let size = (erp.height / 2).max(8);
                let centre = PinholeCamera {
                    intrinsics: CubeFace::intrinsics(size),
                    pose: *pose,
                };
                let g = model
                    .model_for(&centre, PerLocationRender::Union)
                    .ok_or_else(|| no_model("model without locations".into()))?;
                let r = render_erp(
                    &mut self.backend,
                    g,
                    pose,
                    *erp,
                    size,
                    t,
                    &render_options(g.appearance),
                )
                .map_err(|e| no_model(format!("render failed: {e}")))?;
                let encoded = |e: ImageDecodeError| {
                    (
                        RenderResult::STATUS_INVALID_REQUEST,
                        format!("render could not be encoded: {e}"),
                    )
                };
                let image = rgb8_image(header.clone(), &r.color).map_err(encoded)?;
                let depth = req
                    .want_depth
                    .then(|| float_image(header.clone(), &r.range))
                    .transpose()
                    .map_err(encoded)?;
                Ok((image, depth))
            }
        }
    }
}
/// Widest side of one rasterised tile of a pinhole render: the rasterizer's per-pixel and
/// per-intersection state is bounded by a tile, not by the request (a 2048² render held
/// ≈ 400 MB in one pass, issue 32).
pub const RENDER_TILE: usize = 512;

/// Renders `cam` tile by tile (crops of the same pinhole: the same focal lengths, the
/// principal point moved by the tile's offset, so each pixel sees exactly the rays it
/// would in one pass) straight into the reply's buffers: rgb8 bytes and, when `want_depth`,
/// little-endian 32FC1 depth (Σ w·z / α where the accumulated opacity shows a surface,
/// NaN elsewhere: REP 118's "no measurement"). Transient memory: the two buffers (3 or 7
/// bytes per pixel) and one tile's rasterizer state.
pub fn render_tiled<B: Backend<f32>>(
    backend: &mut B,
    g: &crate::splat::Gaussians<f32>,
    cam: &PinholeCamera,
    t: f64,
    opts: &crate::splat::RenderOptions<f32>,
    want_depth: bool,
) -> Result<(Vec<u8>, Option<Vec<u8>>), crate::splat::SplatError> {
    let intr = cam.intrinsics;
    let (w, h) = (intr.width, intr.height);
    // every tile clamps the projection Jacobian at the whole image's frustum
    let opts = crate::splat::RenderOptions {
        jacobian_clamp_of: Some(intr),
        ..opts.clone()
    };
    let opts = &opts;
    let mut rgb = vec![0u8; w * h * 3];
    let mut depth = want_depth.then(|| vec![0u8; w * h * 4]);
    for ty in (0..h).step_by(RENDER_TILE) {
        for tx in (0..w).step_by(RENDER_TILE) {
            let (tw, th) = (RENDER_TILE.min(w - tx), RENDER_TILE.min(h - ty));
            let sub = PinholeCamera {
                intrinsics: Pinhole {
                    width: tw,
                    height: th,
                    cx: intr.cx - tx as f64,
                    cy: intr.cy - ty as f64,
                    ..intr
                },
                pose: cam.pose,
            };
            let out = backend.forward(g, &sub, t, opts)?;
            for y in 0..th {
                let row = (ty + y) * w + tx;
                for x in 0..tw {
                    let (i, o) = (y * tw + x, row + x);
                    for c in 0..3 {
                        let v: f32 = out.color[i * 3 + c];
                        rgb[o * 3 + c] = (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
                    }
                    if let Some(d) = depth.as_mut() {
                        let a: f32 = out.alpha[i];
                        let z = if a >= MIN_SURFACE_ALPHA {
                            out.depth[i] / a
                        } else {
                            f32::NAN
                        };
                        d[o * 4..o * 4 + 4].copy_from_slice(&z.to_le_bytes());
                    }
                }
            }
        }
    }
    Ok((rgb, depth))
}

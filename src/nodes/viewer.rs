//! Owns the browser viewer's logic, independent of transport: what a page may ask
//! ([`ClientMsg`], validated like a render request: size, pose, field of view, time,
//! rate), how each page's renders are paced ([`ViewSession`]: one render in flight, the
//! newest view wins, a draft size while the view moves and the full size once it rests,
//! a refresh while the model trains), and which requests go out and which page each
//! reply belongs to ([`ViewerHub`]). The web server (`crate::web`) carries the pages'
//! messages, `cli::view` the render requests and the suite's topics.
//!
//! Rendering stays on the reconstruction node (the one place the 4D model lives): the
//! viewer asks it over `/stitch4d/render_request` like any client, for JPEG replies that
//! go to the page unchanged.

use std::collections::{HashMap, VecDeque};
use std::time::{Duration, Instant};

use glam::{DQuat, DVec3};
use serde::{Deserialize, Serialize};

use crate::geometry::Pose;
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::stitch4d::{RenderRequest, RenderResult};

/// The bounds a page's messages and renders are held to.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewerLimits {
    /// Largest WebSocket text message a page may send (bytes).
    pub max_message_bytes: usize,
    /// Messages per second a page may send on average, and in one burst.
    pub messages_per_s: f64,
    pub burst: f64,
    /// Render size while the view moves, and once it rests (width; height = width / 2).
    pub draft_width: u32,
    pub full_width: u32,
    /// JPEG quality of draft and full renders.
    pub draft_quality: u8,
    pub full_quality: u8,
    /// A render not answered within this long is given up (the page may ask again).
    pub reply_timeout: Duration,
    /// A resting view is rendered again this often while the model trains.
    pub refresh: Duration,
    /// How far from the world origin a view may be (m).
    pub max_distance_m: f64,
    /// Seconds outside the model's window a page may ask for (the node answers at the
    /// window's edge within its own margin).
    pub time_slack_s: f64,
    /// Pages open at once.
    pub max_clients: usize,
    /// Text messages waiting for a page that does not read; more and it is dropped.
    pub max_queued: usize,
}

impl Default for ViewerLimits {
    fn default() -> Self {
        Self {
            max_message_bytes: 4096,
            messages_per_s: 60.0,
            burst: 120.0,
            draft_width: 512,
            full_width: 1024,
            draft_quality: 70,
            full_quality: 90,
            reply_timeout: Duration::from_secs(5),
            refresh: Duration::from_secs(2),
            max_distance_m: 10_000.0,
            time_slack_s: 1.0,
            max_clients: 4,
            max_queued: 64,
        }
    }
}

/// How a view is projected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Projection {
    Pinhole,
    /// A full 360° panorama (width = 2 × height).
    Equirectangular,
}

/// A message from a page, as it arrives (JSON text).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ClientMsg {
    /// The view the page shows now: where the eye is (world, m), where it looks (yaw
    /// about world z from +x, pitch up from the horizon; radians), the horizontal field
    /// of view (degrees, pinhole only), the scene time (seconds on the cameras' clock;
    /// none: the newest frame, "live"), and whether the user is still moving it.
    View {
        position: [f64; 3],
        yaw: f64,
        pitch: f64,
        fov_deg: f64,
        projection: Projection,
        time_s: Option<f64>,
        moving: bool,
    },
    /// A full-size PNG of the current view.
    Snapshot,
}

/// A view the page asked for, checked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    pub pose: Pose,
    pub fov_deg: f64,
    pub projection: Projection,
    /// Scene time (ROS ns); none: the newest frame.
    pub time_ns: Option<u64>,
    pub moving: bool,
}

/// The model's window as the node's status last said (ROS ns).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ModelWindow {
    pub start_ns: u64,
    pub end_ns: u64,
    /// The node's training step (a newer one: a resting view is worth rendering again).
    pub step: u64,
}

/// What a page message was, once checked.
#[derive(Debug, Clone, PartialEq)]
pub enum Checked {
    View(View),
    Snapshot,
}

/// Reads and checks one page message; an error says what was wrong (the page is told and
/// goes on).
pub fn check_message(
    text: &str,
    limits: &ViewerLimits,
    window: Option<ModelWindow>,
) -> Result<Checked, String> {
    if text.len() > limits.max_message_bytes {
        return Err(format!(
            "message of {} bytes, more than {}",
            text.len(),
            limits.max_message_bytes
        ));
    }
    let msg: ClientMsg = serde_json::from_str(text).map_err(|e| format!("not a message: {e}"))?;
    match msg {
        ClientMsg::Snapshot => Ok(Checked::Snapshot),
        ClientMsg::View {
            position,
            yaw,
            pitch,
            fov_deg,
            projection,
            time_s,
            moving,
        } => {
            // JSON numbers are finite (serde_json refuses 1e400 as out of range), so every
            // number here is; only the bounds are checked
            let p = DVec3::from_array(position);
            if p.length() > limits.max_distance_m {
                return Err(format!(
                    "position {:.0} m from the origin, more than {:.0}",
                    p.length(),
                    limits.max_distance_m
                ));
            }
            if pitch.abs() > std::f64::consts::FRAC_PI_2 {
                return Err(format!("pitch {pitch} outside [-π/2, π/2]"));
            }
            if !(FOV_RANGE.0..=FOV_RANGE.1).contains(&fov_deg) {
                return Err(format!(
                    "field of view {fov_deg}° outside [{}, {}]",
                    FOV_RANGE.0, FOV_RANGE.1
                ));
            }
            let time_ns = match time_s {
                None => None,
                Some(t) => Some(check_time(t, limits, window)?),
            };
            Ok(Checked::View(View {
                pose: Pose {
                    rotation: look_rotation(yaw, pitch),
                    translation: p,
                },
                fov_deg,
                projection,
                time_ns,
                moving,
            }))
        }
    }
}

/// The horizontal fields of view a pinhole view may have (degrees).
pub const FOV_RANGE: (f64, f64) = (10.0, 150.0);

fn check_time(t: f64, limits: &ViewerLimits, window: Option<ModelWindow>) -> Result<u64, String> {
    if !t.is_finite() || t < 0.0 {
        return Err(format!("time {t} s is not a time on the cameras' clock"));
    }
    let Some(w) = window else {
        return Err("no model yet: its time window is not known".into());
    };
    let (lo, hi) = (w.start_ns as f64 / 1e9, w.end_ns as f64 / 1e9);
    if t < lo - limits.time_slack_s || t > hi + limits.time_slack_s {
        return Err(format!(
            "time {t:.3} s outside the model's window [{lo:.3}, {hi:.3}] s"
        ));
    }
    Ok((t.clamp(lo, hi) * 1e9).round() as u64)
}

/// The camera-to-world rotation of a body (x forward, y left, z up) turned `yaw` about
/// world z and tilted `pitch` up, without roll.
pub fn look_rotation(yaw: f64, pitch: f64) -> DQuat {
    // rotating about body y by -pitch tilts x (forward) towards +z
    DQuat::from_rotation_z(yaw) * DQuat::from_rotation_y(-pitch)
}

/// Yaw and pitch of a pose's forward axis (body x), the inverse of [`look_rotation`] for a
/// pose without roll.
pub fn yaw_pitch(rotation: DQuat) -> (f64, f64) {
    let f = rotation * DVec3::X;
    (f.y.atan2(f.x), f.z.clamp(-1.0, 1.0).asin())
}

/// Which size a render of a page is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Quality {
    /// Small and quick, while the view moves.
    Draft,
    /// Full size, once it rests.
    Full,
    /// Full size as PNG, when the page asks for a snapshot.
    Snapshot,
}

/// A render of one page on its way.
#[derive(Debug, Clone, Copy, PartialEq)]
struct InFlight {
    id: u64,
    generation: u64,
    quality: Quality,
    sent: Instant,
}

/// One page's pacing: the view it wants, what it was last shown, the render on its way.
#[derive(Debug)]
pub struct ViewSession {
    want: Option<View>,
    generation: u64,
    /// (view generation, quality, model step, when) of the last render shown.
    shown: Option<(u64, Quality, u64, Instant)>,
    in_flight: Option<InFlight>,
    snapshot: bool,
    /// After a refused render, none before this (a busy node is not asked again at once).
    retry_at: Option<Instant>,
    bucket: f64,
    bucket_at: Instant,
    /// Renders given up after the reply timeout.
    pub timed_out: u64,
}

impl ViewSession {
    pub fn new(now: Instant, limits: &ViewerLimits) -> Self {
        Self {
            want: None,
            generation: 0,
            shown: None,
            in_flight: None,
            snapshot: false,
            retry_at: None,
            bucket: limits.burst,
            bucket_at: now,
            timed_out: 0,
        }
    }

    /// Takes one message off the page's rate (a token bucket of `messages_per_s`, `burst`
    /// deep); false: over the rate, the message is dropped.
    pub fn admit(&mut self, now: Instant, limits: &ViewerLimits) -> bool {
        let dt = now.saturating_duration_since(self.bucket_at).as_secs_f64();
        self.bucket = (self.bucket + dt * limits.messages_per_s).min(limits.burst);
        self.bucket_at = now;
        if self.bucket >= 1.0 {
            self.bucket -= 1.0;
            true
        } else {
            false
        }
    }

    /// A checked message from the page.
    pub fn apply(&mut self, msg: Checked) {
        match msg {
            Checked::View(v) => {
                self.want = Some(v);
                self.generation += 1;
            }
            Checked::Snapshot => self.snapshot = true,
        }
    }

    /// The next render this page needs now, if any: none while one is on its way (until
    /// the reply timeout) or without a view; the snapshot first when asked for; a draft
    /// while the view moves and as the page's first image; the full size once it rests, and again every `refresh`
    /// while the model's step advances.
    pub fn next(
        &mut self,
        now: Instant,
        step: u64,
        limits: &ViewerLimits,
    ) -> Option<(Quality, View)> {
        if let Some(f) = self.in_flight {
            if now.saturating_duration_since(f.sent) < limits.reply_timeout {
                return None;
            }
            self.in_flight = None;
            self.timed_out += 1;
        }
        if self.retry_at.is_some_and(|t| now < t) {
            return None;
        }
        let v = self.want?;
        if self.snapshot {
            return Some((Quality::Snapshot, v));
        }
        // the first image comes quickly as a draft, then the full size
        let quality = if v.moving || self.shown.is_none() {
            Quality::Draft
        } else {
            Quality::Full
        };
        let due = match self.shown {
            None => true,
            Some((g, q, s, at)) => {
                g != self.generation
                    || q < quality
                    || (s < step && now.saturating_duration_since(at) >= limits.refresh)
            }
        };
        due.then_some((quality, v))
    }

    /// Marks render `id` of `quality` as sent now.
    pub fn sent(&mut self, id: u64, quality: Quality, now: Instant) {
        self.in_flight = Some(InFlight {
            id,
            generation: self.generation,
            quality,
            sent: now,
        });
        if quality == Quality::Snapshot {
            self.snapshot = false;
        }
    }

    /// The reply to `id` arrived (`ok`: a render, else a refusal): true when it is this
    /// page's render on its way (a reply after the timeout is shown no more). After a
    /// refusal the view is asked for again, [`RETRY_AFTER`] later.
    pub fn answered(&mut self, id: u64, step: u64, ok: bool, now: Instant) -> bool {
        match self.in_flight {
            Some(f) if f.id == id => {
                self.in_flight = None;
                if !ok {
                    self.retry_at = Some(now + RETRY_AFTER);
                    if f.quality == Quality::Snapshot {
                        self.snapshot = true;
                    }
                } else if f.quality != Quality::Snapshot {
                    self.shown = Some((f.generation, f.quality, step, now));
                }
                true
            }
            _ => false,
        }
    }
}

/// How long a page waits after a refused render before it asks again.
pub const RETRY_AFTER: Duration = Duration::from_millis(500);

/// The render request of `view` at `quality`, at the newest frame of `window` when the
/// view has no time of its own.
pub fn render_request(
    id: u64,
    view: &View,
    quality: Quality,
    window: ModelWindow,
    limits: &ViewerLimits,
) -> RenderRequest {
    let width = match quality {
        Quality::Draft => limits.draft_width,
        Quality::Full | Quality::Snapshot => limits.full_width,
    };
    let height = (width / 2).max(1);
    let (format, q) = match quality {
        Quality::Draft => ("jpeg", limits.draft_quality),
        Quality::Full => ("jpeg", limits.full_quality),
        Quality::Snapshot => ("png", 0),
    };
    let mut req = RenderRequest {
        id,
        scene_time: Time::from_nanos(view.time_ns.unwrap_or(window.end_ns)),
        pose: (&view.pose).into(),
        width,
        height,
        image_format: format.into(),
        jpeg_quality: q,
        // a view that moves on does not want an old frame: give up early
        deadline_ms: match quality {
            Quality::Draft => 500,
            _ => 3000,
        },
        ..Default::default()
    };
    match view.projection {
        Projection::Equirectangular => {
            req.projection = RenderRequest::PROJECTION_EQUIRECTANGULAR;
        }
        Projection::Pinhole => {
            req.projection = RenderRequest::PROJECTION_PINHOLE;
            let f = (width as f64 / 2.0) / (view.fov_deg.to_radians() / 2.0).tan();
            req.fx = f;
            req.fy = f;
            req.cx = width as f64 / 2.0 - 0.5;
            req.cy = height as f64 / 2.0 - 0.5;
        }
    }
    req
}

/// What goes to a page.
#[derive(Debug, Clone, PartialEq)]
pub enum Outgoing {
    /// A JSON text message (`{"type": …}`).
    Text(String),
    /// A binary message: [`FRAME_KIND_RENDER`] or [`FRAME_KIND_CLOUD`] …, see
    /// [`binary_message`].
    Binary(Vec<u8>),
}

/// Binary message kinds (the first byte).
pub const FRAME_KIND_RENDER: u8 = 1;
pub const FRAME_KIND_SNAPSHOT: u8 = 2;
pub const FRAME_KIND_CLOUD: u8 = 3;

/// A binary message: its kind, the length of a JSON header (u32 LE), the header, then
/// the payload (an encoded image, or the cloud's points).
pub fn binary_message(kind: u8, header: &serde_json::Value, payload: &[u8]) -> Vec<u8> {
    let h = header.to_string();
    let mut out = Vec::with_capacity(5 + h.len() + payload.len());
    out.push(kind);
    out.extend_from_slice(&(h.len() as u32).to_le_bytes());
    out.extend_from_slice(h.as_bytes());
    out.extend_from_slice(payload);
    out
}

/// The render of a page, from its reply: the header names the view it shows.
fn render_message(quality: Quality, view: &View, res: &RenderResult) -> Option<Outgoing> {
    let img = &res.compressed_image;
    if img.data.is_empty() {
        return None;
    }
    let (yaw, pitch) = yaw_pitch(view.pose.rotation);
    let t = view.pose.translation;
    let header = serde_json::json!({
        "id": res.id,
        "quality": quality,
        "format": img.format,
        "time_s": res.header.stamp.to_nanos() as f64 * 1e-9,
        "step": res.model_step,
        "latency_ms": res.latency_ms,
        "position": [t.x, t.y, t.z],
        "yaw": yaw,
        "pitch": pitch,
        "fov_deg": view.fov_deg,
        "projection": view.projection,
    });
    let kind = if quality == Quality::Snapshot {
        FRAME_KIND_SNAPSHOT
    } else {
        FRAME_KIND_RENDER
    };
    Some(Outgoing::Binary(binary_message(kind, &header, &img.data)))
}

/// An error message for a page.
pub fn error_message(what: &str) -> Outgoing {
    Outgoing::Text(serde_json::json!({"type": "error", "message": what}).to_string())
}

/// One page: its pacing and what waits to be sent to it.
struct Client {
    session: ViewSession,
    /// The view of each of its renders on its way, by request id.
    pending: HashMap<u64, (Quality, View)>,
    out: VecDeque<Outgoing>,
    /// Messages refused (malformed, over the rate), for the page's status.
    refused: u64,
    /// Whether the page has been told about its dropped messages since its last good one.
    told_rate: bool,
}

/// Every page of the viewer, the requests they need and the replies they get. One per
/// viewer node, behind a mutex shared by the page threads and the DDS loop.
pub struct ViewerHub {
    limits: ViewerLimits,
    clients: HashMap<u32, Client>,
    next_client: u32,
    /// Request ids: a per-process base (so replies to other clients on the shared result
    /// topic are not ours) plus a counter.
    id_base: u64,
    next_id: u64,
    owner: HashMap<u64, u32>,
    window: Option<ModelWindow>,
    /// The latest state messages, sent to a page when it joins.
    rig: Option<String>,
    status: Option<String>,
    cloud: Option<Vec<u8>>,
}

/// Why a page could not join.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Full(pub usize);

impl ViewerHub {
    /// A hub whose request ids start at `id_base` (choose it so that other clients of the
    /// render topic do not use those ids: `cli::view` takes a random high base).
    pub fn new(limits: ViewerLimits, id_base: u64) -> Self {
        Self {
            limits,
            clients: HashMap::new(),
            next_client: 1,
            id_base,
            next_id: 0,
            owner: HashMap::new(),
            window: None,
            rig: None,
            status: None,
            cloud: None,
        }
    }

    /// A new page; refused when `max_clients` are open. It is sent the latest rig, status
    /// and cloud first.
    pub fn join(&mut self, now: Instant) -> Result<u32, Full> {
        if self.clients.len() >= self.limits.max_clients {
            return Err(Full(self.limits.max_clients));
        }
        let id = self.next_client;
        self.next_client = self.next_client.wrapping_add(1).max(1);
        let mut out = VecDeque::new();
        for m in [&self.rig, &self.status].into_iter().flatten() {
            out.push_back(Outgoing::Text(m.clone()));
        }
        if let Some(c) = &self.cloud {
            out.push_back(Outgoing::Binary(c.clone()));
        }
        self.clients.insert(
            id,
            Client {
                session: ViewSession::new(now, &self.limits),
                pending: HashMap::new(),
                out,
                refused: 0,
                told_rate: false,
            },
        );
        Ok(id)
    }

    pub fn leave(&mut self, client: u32) {
        if let Some(c) = self.clients.remove(&client) {
            for id in c.pending.keys() {
                self.owner.remove(id);
            }
        }
    }

    pub fn clients(&self) -> usize {
        self.clients.len()
    }

    /// A text message from `client`: checked, rate-bounded; a refused one gets an error
    /// message back (one per burst of refusals over the rate).
    pub fn message(&mut self, client: u32, text: &str, now: Instant) {
        let (limits, window) = (&self.limits, self.window);
        let Some(c) = self.clients.get_mut(&client) else {
            return;
        };
        if !c.session.admit(now, limits) {
            c.refused += 1;
            if !c.told_rate {
                c.told_rate = true;
                push_bounded(
                    &mut c.out,
                    error_message(&format!(
                        "more than {} messages per second: messages dropped",
                        limits.messages_per_s
                    )),
                    limits.max_queued,
                );
            }
            return;
        }
        match check_message(text, limits, window) {
            Ok(m) => {
                c.told_rate = false;
                c.session.apply(m);
            }
            Err(e) => {
                c.refused += 1;
                push_bounded(&mut c.out, error_message(&e), limits.max_queued);
            }
        }
    }

    /// Messages a page sent that were refused.
    pub fn refused(&self, client: u32) -> u64 {
        self.clients.get(&client).map_or(0, |c| c.refused)
    }

    /// The node's status: the model's window and step (requests need them), and the
    /// status text every page gets.
    pub fn set_status(&mut self, window: Option<ModelWindow>, text: String) {
        self.window = window;
        self.broadcast(Outgoing::Text(text.clone()));
        self.status = Some(text);
    }

    /// The rig's cameras and bridges (sent to every page and kept for new ones).
    pub fn set_rig(&mut self, text: String) {
        self.broadcast(Outgoing::Text(text.clone()));
        self.rig = Some(text);
    }

    /// The Gaussians' centres (a [`FRAME_KIND_CLOUD`] message).
    pub fn set_cloud(&mut self, msg: Vec<u8>) {
        self.broadcast(Outgoing::Binary(msg.clone()));
        self.cloud = Some(msg);
    }

    /// A message to one page.
    pub fn send_to(&mut self, client: u32, msg: Outgoing) {
        let max = self.limits.max_queued;
        if let Some(c) = self.clients.get_mut(&client) {
            push_bounded(&mut c.out, msg, max);
        }
    }

    /// A text message to every page (a page that does not read loses the oldest).
    pub fn broadcast(&mut self, msg: Outgoing) {
        let max = self.limits.max_queued;
        for c in self.clients.values_mut() {
            push_bounded(&mut c.out, msg.clone(), max);
        }
    }

    /// The render requests due now (none before the node's status says a model exists).
    pub fn due(&mut self, now: Instant) -> Vec<RenderRequest> {
        let Some(window) = self.window.filter(|w| w.step > 0) else {
            return Vec::new();
        };
        let mut out = Vec::new();
        let mut ids: Vec<u32> = self.clients.keys().copied().collect();
        ids.sort_unstable();
        for cid in ids {
            let Some(c) = self.clients.get_mut(&cid) else {
                continue;
            };
            let Some((quality, view)) = c.session.next(now, window.step, &self.limits) else {
                continue;
            };
            let id = self.id_base + self.next_id;
            self.next_id += 1;
            c.session.sent(id, quality, now);
            // renders given up on are not waited for
            let stale: Vec<u64> = c.pending.keys().copied().filter(|k| *k != id).collect();
            for k in stale {
                c.pending.remove(&k);
                self.owner.remove(&k);
            }
            c.pending.insert(id, (quality, view));
            self.owner.insert(id, cid);
            out.push(render_request(id, &view, quality, window, &self.limits));
        }
        out
    }

    /// A reply on the result topic: routed to the page whose render it is (others' are
    /// not ours). A refusal is passed on as an error message.
    pub fn result(&mut self, res: &RenderResult, now: Instant) {
        let Some(cid) = self.owner.remove(&res.id) else {
            return;
        };
        let max = self.limits.max_queued;
        let Some(c) = self.clients.get_mut(&cid) else {
            return;
        };
        let Some((quality, view)) = c.pending.remove(&res.id) else {
            return;
        };
        let ok = res.status == RenderResult::STATUS_OK;
        if !c.session.answered(res.id, res.model_step, ok, now) {
            return;
        }
        if res.status != RenderResult::STATUS_OK {
            push_bounded(
                &mut c.out,
                error_message(&format!("render refused: {}", res.message)),
                max,
            );
            return;
        }
        if let Some(m) = render_message(quality, &view, res) {
            // an older frame still waiting is replaced by the newer one
            c.out.retain(|o| !is_render(o));
            push_bounded(&mut c.out, m, max);
        }
    }

    /// What waits to be sent to `client` (none: the page is gone).
    pub fn take_outgoing(&mut self, client: u32) -> Option<Vec<Outgoing>> {
        self.clients
            .get_mut(&client)
            .map(|c| c.out.drain(..).collect())
    }
}

fn is_render(o: &Outgoing) -> bool {
    matches!(o, Outgoing::Binary(b) if b.first() == Some(&FRAME_KIND_RENDER))
}

fn push_bounded(q: &mut VecDeque<Outgoing>, m: Outgoing, max: usize) {
    q.push_back(m);
    while q.len() > max.max(1) {
        q.pop_front();
    }
}

/// The subsampled Gaussian centres of a `sensor_msgs/PointCloud2` of `nodes::cloud`'s
/// layout (x, y, z, rgb float32 at offsets 0, 4, 8, 12) as a [`FRAME_KIND_CLOUD`]
/// message: at most `max_points`, each 3 float32 (LE) and 3 bytes of colour.
pub fn cloud_message(
    cloud: &crate::msgs::sensor_msgs::PointCloud2,
    max_points: usize,
) -> Result<Vec<u8>, String> {
    let offset = |name: &str| {
        cloud
            .fields
            .iter()
            .find(|f| f.name == name)
            .filter(|f| f.datatype == crate::msgs::sensor_msgs::PointField::FLOAT32)
            .map(|f| f.offset as usize)
            .ok_or_else(|| format!("point cloud without a float32 field {name:?}"))
    };
    let (ox, oy, oz) = (offset("x")?, offset("y")?, offset("z")?);
    let orgb = offset("rgb").ok();
    let step = cloud.point_step as usize;
    let n = (cloud.width as usize).saturating_mul(cloud.height as usize);
    let last = [ox, oy, oz, orgb.unwrap_or(0)]
        .into_iter()
        .max()
        .unwrap_or(0)
        + 4;
    if cloud.is_bigendian || step < last || cloud.data.len() < n.saturating_mul(step) {
        return Err(format!(
            "point cloud of {n} points, {step} bytes each, in {} bytes: not readable",
            cloud.data.len()
        ));
    }
    let stride = n.div_ceil(max_points.max(1)).max(1);
    let f32_at = |p: &[u8], o: usize| {
        let mut b = [0u8; 4];
        b.copy_from_slice(&p[o..o + 4]);
        f32::from_le_bytes(b)
    };
    let mut payload = Vec::new();
    let mut kept = 0u32;
    for k in (0..n).step_by(stride) {
        let p = &cloud.data[k * step..(k + 1) * step];
        let xyz = [f32_at(p, ox), f32_at(p, oy), f32_at(p, oz)];
        if !xyz.iter().all(|v| v.is_finite()) {
            continue;
        }
        for v in xyz {
            payload.extend_from_slice(&v.to_le_bytes());
        }
        let rgb = orgb.map_or(0x808080, |o| f32_at(p, o).to_bits());
        payload.extend_from_slice(&[(rgb >> 16) as u8, (rgb >> 8) as u8, rgb as u8]);
        kept += 1;
    }
    let header = serde_json::json!({"points": kept, "of": n});
    Ok(binary_message(FRAME_KIND_CLOUD, &header, &payload))
}

/// The rig's cameras and bridges for the page (its buttons and top view): each with its
/// position, yaw and pitch (a camera's roll is not kept: the page's views have none).
pub fn rig_message(rig: &crate::method::RigGeometry) -> String {
    let place = |name: String, p: &Pose| {
        let (yaw, pitch) = yaw_pitch(p.rotation);
        let t = p.translation;
        serde_json::json!({"name": name, "position": [t.x, t.y, t.z], "yaw": yaw, "pitch": pitch})
    };
    let cameras: Vec<serde_json::Value> = rig
        .poses
        .iter()
        .enumerate()
        .map(|(i, p)| place(format!("cam{i}"), p))
        .collect();
    let bridges: Vec<serde_json::Value> = rig
        .bridges
        .iter()
        .map(|b| {
            let mut v = place(
                format!("{}–{} {:.2}", b.endpoints[0], b.endpoints[1], b.fraction),
                &b.pose,
            );
            v["between"] = serde_json::json!(b.endpoints);
            v["fraction"] = serde_json::json!(b.fraction);
            v
        })
        .collect();
    serde_json::json!({"type": "rig", "cameras": cameras, "bridges": bridges}).to_string()
}

/// The live scores of the demo's client (`stitch4d live-eval` on `/diagnostics`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LivePsnr {
    pub trajectory_db: f64,
    pub seen_db: f64,
    /// Seconds after the client's start at which it scored.
    pub at_s: f64,
}

/// The name under which `stitch4d live-eval` publishes its scores on `/diagnostics`, and
/// the keys of its values.
pub const LIVE_EVAL_DIAGNOSTIC: &str = "stitch4d live-eval";
pub const LIVE_EVAL_KEYS: [&str; 3] = ["trajectory_psnr_db", "seen_psnr_db", "checkpoint_s"];

/// The live scores in a diagnostics message, when it carries the client's.
pub fn live_psnr(diag: &crate::msgs::diagnostic_msgs::DiagnosticArray) -> Option<LivePsnr> {
    let st = diag
        .status
        .iter()
        .find(|s| s.name == LIVE_EVAL_DIAGNOSTIC)?;
    let get = |k: &str| {
        st.values
            .iter()
            .find(|v| v.key == k)
            .and_then(|v| v.value.parse::<f64>().ok())
            .filter(|v| v.is_finite())
    };
    Some(LivePsnr {
        trajectory_db: get(LIVE_EVAL_KEYS[0])?,
        seen_db: get(LIVE_EVAL_KEYS[1])?,
        at_s: get(LIVE_EVAL_KEYS[2])?,
    })
}

/// The reconstruction node's status for the page, with the training rate measured over
/// the last two statuses, the live scores when a client scores, and the pages open.
pub fn status_message(
    s: &crate::msgs::stitch4d::ReconStatus,
    steps_per_s: f64,
    psnr: Option<LivePsnr>,
    pages: usize,
) -> String {
    let secs = |t: &Time| t.to_nanos() as f64 * 1e-9;
    serde_json::json!({
        "type": "status",
        "step": s.step,
        "gaussians": s.gaussians,
        "frames_trained": s.frames_trained,
        "frames_received": s.frames_received,
        "frames_in_window": s.frames_in_window,
        "window_start_s": secs(&s.window_start),
        "window_end_s": secs(&s.window_end),
        "model_p50_ms": s.model_p50_ms,
        "model_p99_ms": s.model_p99_ms,
        "render_p50_ms": s.render_p50_ms,
        "render_p99_ms": s.render_p99_ms,
        "renders_ok": s.renders_ok,
        "renders_failed": s.renders_failed,
        "step_ms": s.step_ms,
        "steps_per_s": steps_per_s,
        "live_psnr": psnr,
        "pages": pages,
    })
    .to_string()
}

/// The model's window and step in a status (none before its first frame).
pub fn model_window(s: &crate::msgs::stitch4d::ReconStatus) -> Option<ModelWindow> {
    let (start_ns, end_ns) = (s.window_start.to_nanos(), s.window_end.to_nanos());
    (end_ns > 0 && end_ns >= start_ns).then_some(ModelWindow {
        start_ns,
        end_ns,
        step: s.step,
    })
}

#[cfg(test)]
#[path = "viewer_tests.rs"]
mod tests;

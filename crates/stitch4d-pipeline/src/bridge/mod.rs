//! Owns MVBM bridge views (Stitch4D's multi-view bridging module), transport-independent:
//! where bridges go (`plan_bridges`, uniformly along each segment between adjacent camera
//! locations, checked disjoint from evaluation viewpoints by `check_disjoint`), the
//! `ViewSynthesizer` trait that renders a bridge panorama for one timestamp from the two
//! endpoint frames of that time, its geometric default `DepthWarpSynthesizer` (`warp`),
//! and the conversion of bridge panoramas into synthetic perspective observations.
//! Does not own depth estimation (`depth`) or view cutting (`ingest`).
//!
//! The paper uses a video diffusion model (SEVA) for bridges; it cannot run on CPU (see
//! notes/synthesis.md §1), so the trait lets one be plugged in later while the default is
//! bidirectional depth-based forward splatting with hole filling.

pub mod warp;

pub use warp::{
    push_pull, DepthWarpSynthesizer, DynamicPolicy, DynamicSource, StaticBridge, WarpParams,
};

use crate::geometry::{Erp, Pose, ViewSetParams};
use crate::img::ImageF32;
use crate::ingest::{perspective_views, ErpObservation, IngestError, PerspectiveObservation};
use glam::DVec3;

/// Errors from bridge planning and synthesis.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum BridgeError {
    /// Occurs when planning gets fewer than two cameras, coincident cameras or bad params.
    #[error("invalid bridge plan: {0}")]
    BadPlan(String),
    /// Occurs when a bridge lies within ε of an evaluation viewpoint (the protocol needs
    /// evaluation poses disjoint from every training pose).
    #[error("bridge {bridge} at {position:?} is {distance:.3} m from evaluation viewpoint {eval} (ε = {eps} m)")]
    TooCloseToEval {
        bridge: usize,
        eval: usize,
        position: [f64; 3],
        distance: f64,
        eps: f64,
    },
    /// Occurs when a request's images have inconsistent sizes or channels.
    #[error("invalid bridge request: {0}")]
    BadRequest(String),
    #[error(transparent)]
    Ingest(#[from] IngestError),
}

/// Where bridges go.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BridgePlanParams {
    /// K bridges per segment, at fractions j/(K+1), j = 1..K.
    pub per_segment: usize,
    /// Shift of every bridge along the segment (metres, toward the second camera). With
    /// K = 4 on a 10 m segment the bridges sit at 2.5, 4.5, 6.5, 8.5 m: half a metre from
    /// any viewpoint on a 1 m evaluation grid.
    pub offset_m: f64,
}

impl Default for BridgePlanParams {
    fn default() -> Self {
        Self {
            per_segment: 4,
            offset_m: 0.5,
        }
    }
}

/// Default ε of `check_disjoint` (metres).
pub const DEFAULT_EVAL_EPS: f64 = 0.25;

/// One planned bridge viewpoint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BridgePose {
    /// Segment index s: between cameras s and s + 1 of the planning order.
    pub segment: usize,
    /// Index j − 1 within the segment.
    pub index: usize,
    /// Fraction t along the segment (0 = first camera).
    pub fraction: f64,
    /// Interpolated pose: translation lerp, rotation slerp.
    pub pose: Pose,
    /// The two endpoint camera indices.
    pub endpoints: [usize; 2],
}

/// Bridges uniformly along each segment between consecutive cameras of `cameras` (the
/// order is the trajectory order, e.g. along the street).
pub fn plan_bridges(
    cameras: &[Pose],
    params: &BridgePlanParams,
) -> Result<Vec<BridgePose>, BridgeError> {
    if cameras.len() < 2 {
        return Err(BridgeError::BadPlan(format!(
            "need at least 2 cameras, got {}",
            cameras.len()
        )));
    }
    if !params.offset_m.is_finite() {
        return Err(BridgeError::BadPlan("offset is not finite".into()));
    }
    let mut out = Vec::new();
    for s in 0..cameras.len() - 1 {
        let (a, b) = (&cameras[s], &cameras[s + 1]);
        let len = a.translation.distance(b.translation);
        if len < 1e-6 {
            return Err(BridgeError::BadPlan(format!(
                "cameras {s} and {} coincide",
                s + 1
            )));
        }
        for j in 1..=params.per_segment {
            let t = j as f64 / (params.per_segment + 1) as f64 + params.offset_m / len;
            if !(t > 0.0 && t < 1.0) {
                return Err(BridgeError::BadPlan(format!(
                    "bridge {j} of segment {s} falls outside the segment (t = {t:.3}); \
                     reduce the offset"
                )));
            }
            out.push(BridgePose {
                segment: s,
                index: j - 1,
                fraction: t,
                pose: Pose::new(
                    a.rotation.slerp(b.rotation, t).normalize(),
                    a.translation.lerp(b.translation, t),
                ),
                endpoints: [s, s + 1],
            });
        }
    }
    Ok(out)
}

/// Errors if any bridge lies within `eps` metres of an evaluation position.
pub fn check_disjoint(
    bridges: &[BridgePose],
    eval_positions: &[DVec3],
    eps: f64,
) -> Result<(), BridgeError> {
    for (bi, b) in bridges.iter().enumerate() {
        for (ei, e) in eval_positions.iter().enumerate() {
            let distance = b.pose.translation.distance(*e);
            if distance < eps {
                return Err(BridgeError::TooCloseToEval {
                    bridge: bi,
                    eval: ei,
                    position: b.pose.translation.to_array(),
                    distance,
                    eps,
                });
            }
        }
    }
    Ok(())
}

/// One endpoint frame: a real camera's panorama at the bridge's timestamp, with its depth
/// (from a `depth::DepthProvider`) and optional dynamic mask / depth confidence.
#[derive(Clone, Debug)]
pub struct BridgeSource {
    pub pose: Pose,
    /// RGB in [0, 1].
    pub image: ImageF32,
    /// ERP range (metres), same size, 1 channel; non-finite = sky.
    pub range: ImageF32,
    /// 1 = dynamic.
    pub dynamic_mask: Option<ImageF32>,
    /// Depth confidence in [0, 1].
    pub depth_confidence: Option<ImageF32>,
}

/// Synthesize the panorama at `target` for one timestamp from its endpoint frames.
#[derive(Clone, Debug)]
pub struct BridgeRequest {
    pub target: Pose,
    /// Scene time of every source frame (they are synchronized); the geometric default
    /// only carries it along, a temporal generative model may condition on it.
    pub time: f64,
    /// Output size.
    pub erp: Erp,
    /// The endpoint frames (two for a segment; one or more are accepted).
    pub sources: Vec<BridgeSource>,
}

/// A synthesized bridge panorama.
#[derive(Clone, Debug)]
pub struct BridgeView {
    pub image: ImageF32,
    /// Per-pixel confidence in [0, 1]: high where both endpoints agree, ≤ ½ where only one
    /// sees the surface, near 0 in filled holes.
    pub confidence: ImageF32,
}

/// Renders bridge panoramas; the geometric default is `DepthWarpSynthesizer`, a generative
/// model (e.g. SEVA behind a process boundary) can implement it too.
pub trait ViewSynthesizer: Send + Sync {
    fn name(&self) -> &str;
    fn synthesize(&self, req: &BridgeRequest) -> Result<BridgeView, BridgeError>;
}

/// Wraps a bridge panorama as a synthetic `ErpObservation` (no dynamic mask: the
/// synthesizer already decided which source's dynamic pixels to keep).
pub fn bridge_observation(
    view: BridgeView,
    bridge: &BridgePose,
    location: usize,
    frame: usize,
    time: f64,
) -> ErpObservation {
    ErpObservation {
        pose: bridge.pose,
        location,
        frame,
        time,
        image: view.image,
        mask: None,
        synthetic: true,
        confidence: Some(view.confidence),
    }
}

/// The 120 perspective training views of a bridge panorama, marked `synthetic` and
/// carrying the resampled confidence.
pub fn bridge_perspective_views(
    obs: &ErpObservation,
    params: &ViewSetParams,
) -> Result<Vec<PerspectiveObservation>, BridgeError> {
    if !obs.synthetic || obs.confidence.is_none() {
        return Err(BridgeError::BadRequest(
            "bridge observations must be synthetic and carry a confidence map".into(),
        ));
    }
    Ok(perspective_views(obs, params)?)
}

/// For every frame and every bridge, synthesizes the bridge panorama from the endpoint
/// frames of that same frame index. `source(camera, frame)` supplies the endpoint data;
/// bridge b gets location index `first_location + b`.
pub fn synthesize_bridges(
    synth: &dyn ViewSynthesizer,
    bridges: &[BridgePose],
    times: &[f64],
    erp: Erp,
    first_location: usize,
    source: &dyn Fn(usize, usize) -> Result<BridgeSource, BridgeError>,
) -> Result<Vec<ErpObservation>, BridgeError> {
    let mut out = Vec::with_capacity(bridges.len() * times.len());
    for (f, &time) in times.iter().enumerate() {
        for (bi, b) in bridges.iter().enumerate() {
            let req = BridgeRequest {
                target: b.pose,
                time,
                erp,
                sources: vec![source(b.endpoints[0], f)?, source(b.endpoints[1], f)?],
            };
            let view = synth.synthesize(&req)?;
            out.push(bridge_observation(view, b, first_location + bi, f, time));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests;

#[cfg(test)]
mod scene_tests;

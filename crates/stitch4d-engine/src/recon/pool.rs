//! Owns the observation pool: what a frame brings (views and initial points), its
//! validation, and the per-set index by frame → kind → location that the batch sampler
//! draws from.

use super::ReconError;
use crate::geometry::PinholeCamera;
use crate::img::ImageF32;
use crate::train::init::TimedPoint;
use std::sync::Arc;

/// One training view.
#[derive(Clone, Debug)]
pub struct Observation {
    pub camera: PinholeCamera,
    /// Target RGB in [0, 1], the camera's size (shared: feeders keep no second copy).
    pub image: Arc<ImageF32>,
    /// Per-pixel confidence (1 or 3 channels, the camera's size), e.g. of a bridge view.
    pub confidence: Option<Arc<ImageF32>>,
    /// Scalar weight of its reconstruction loss (Stitch4D's β(δ); 1 for plain views).
    pub beta: f32,
    /// Real camera index, or for bridge views `num_cameras + bridge index`.
    pub location: usize,
    /// Whether the view is synthesized (a bridge view) rather than captured.
    pub synthetic: bool,
}

/// Depth-unprojected points of one location at one frame (for initial Gaussians).
#[derive(Clone, Debug)]
pub struct LocatedPoints {
    pub location: usize,
    pub points: Vec<TimedPoint>,
}

/// What one frame set brings into the engine.
#[derive(Clone, Debug)]
pub struct FrameInput {
    /// Increasing frame identifier (bag frame index, or stream sequence number).
    pub id: u64,
    /// Model time of the frame (see `recon::TimeMap`).
    pub time: f32,
    /// Views, real and bridge, in the order the sampler indexes them.
    pub observations: Vec<Observation>,
    /// Points per location, in location order.
    pub points: Vec<LocatedPoints>,
}

impl FrameInput {
    /// Checks every observation (sizes, channels, finite values); nothing is added when
    /// anything is wrong.
    pub fn validate(&self) -> Result<(), ReconError> {
        if !self.time.is_finite() {
            return Err(ReconError::BadFrame {
                frame: self.id,
                detail: format!("time {} is not finite", self.time),
            });
        }
        for (index, o) in self.observations.iter().enumerate() {
            let bad = |detail: String| ReconError::BadObservation {
                frame: self.id,
                index,
                detail,
            };
            let (w, h) = (o.camera.intrinsics.width, o.camera.intrinsics.height);
            o.camera
                .intrinsics
                .validate()
                .map_err(|e| bad(format!("camera: {e}")))?;
            if !(o.camera.pose.translation.is_finite() && o.camera.pose.rotation.is_finite()) {
                return Err(bad("camera pose is not finite".into()));
            }
            if o.image.width != w || o.image.height != h || o.image.channels != 3 {
                return Err(bad(format!(
                    "image {}x{}x{} for a {w}x{h} camera (RGB expected)",
                    o.image.width, o.image.height, o.image.channels
                )));
            }
            if o.image.data.iter().any(|v| !v.is_finite()) {
                return Err(bad("image has non-finite values".into()));
            }
            if let Some(c) = &o.confidence {
                if c.width != w || c.height != h || !(c.channels == 1 || c.channels == 3) {
                    return Err(bad(format!(
                        "confidence {}x{}x{} for a {w}x{h} camera (1 or 3 channels expected)",
                        c.width, c.height, c.channels
                    )));
                }
                if c.data.iter().any(|v| !v.is_finite() || *v < 0.0) {
                    return Err(bad("confidence has negative or non-finite values".into()));
                }
            }
            if !(o.beta.is_finite() && o.beta >= 0.0) {
                return Err(bad(format!("beta {} must be finite and ≥ 0", o.beta)));
            }
        }
        for lp in &self.points {
            if lp
                .points
                .iter()
                .any(|p| !p.pos.is_finite() || !p.time.is_finite())
            {
                return Err(ReconError::BadFrame {
                    frame: self.id,
                    detail: format!("location {}: non-finite initial point", lp.location),
                });
            }
        }
        Ok(())
    }
}

/// The observations of one location and kind at one frame.
#[derive(Clone, Debug)]
pub(crate) struct LocationViews {
    pub location: usize,
    pub views: Vec<Arc<Observation>>,
}

/// One frame of a set's pool: `kinds[0]` real, `kinds[1]` bridge views, each grouped by
/// location in order of first appearance.
#[derive(Clone, Debug)]
pub(crate) struct PoolFrame {
    pub id: u64,
    pub time: f32,
    /// Steps that trained this frame (`RecentSampling` trains the least-trained recent
    /// frame first).
    pub draws: u64,
    pub kinds: [Vec<LocationViews>; 2],
}

impl PoolFrame {
    pub fn new(id: u64, time: f32) -> Self {
        Self {
            id,
            time,
            draws: 0,
            kinds: [Vec::new(), Vec::new()],
        }
    }

    pub fn push(&mut self, o: Arc<Observation>) {
        let k = &mut self.kinds[usize::from(o.synthetic)];
        match k.iter_mut().find(|l| l.location == o.location) {
            Some(l) => l.views.push(o),
            None => k.push(LocationViews {
                location: o.location,
                views: vec![o],
            }),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.kinds.iter().all(|k| k.is_empty())
    }

    pub fn count(&self, kind: usize) -> usize {
        self.kinds[kind].iter().map(|l| l.views.len()).sum()
    }
}

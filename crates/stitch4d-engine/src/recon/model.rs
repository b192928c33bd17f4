//! Owns the trained model as renderers see it: one joint set or one set per location
//! (with the baseline's two ways of rendering), and the published snapshot that render
//! requests read while the engine trains.

use super::ReconError;
use crate::geometry::PinholeCamera;
use crate::img::ImageF32;
use crate::splat::{Appearance, Backend, Gaussians, RenderOptions};
use glam::DVec3;
use serde::Serialize;
use std::sync::{Arc, RwLock};

/// How a per-location model renders a camera.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PerLocationRender {
    /// All per-location sets placed together in the world frame and rasterised as one (the
    /// paper's "w/o MVJOM, MVBM" baseline and the definition): each set's Gaussians
    /// are unconstrained outside its own camera's views, so they may occlude the other
    /// location's surfaces. The default and the reported `per-location` row.
    Union,
    /// Only the set of the location nearest to the render camera: a stronger reference
    /// that needs a choice per render and cannot show seams; reported as
    /// `per-location-nearest`, never as the baseline.
    Nearest,
}

/// One set per location, with each location's camera centre and their union.
#[derive(Clone, Debug)]
pub struct PerLocationModel {
    pub sets: Vec<(DVec3, Gaussians)>,
    /// The sets appended in location order (`None` when the appearance is `full`: each set
    /// has its own feature decoder, so one rasterisation of the union is undefined and the
    /// union falls back to the nearest set, with a warning at construction).
    union: Option<Gaussians>,
}

impl PerLocationModel {
    /// Builds the union once (renders reuse it).
    pub fn new(sets: Vec<(DVec3, Gaussians)>) -> Result<Self, ReconError> {
        let union = match sets.first() {
            Some((_, first)) if first.appearance == Appearance::Lite => {
                let mut u = first.clone();
                for (_, g) in &sets[1..] {
                    u.append(g)?;
                }
                Some(u)
            }
            Some(_) => {
                tracing::warn!(
                    "per-location with full appearance: the union of sets with separate \
                     decoders is undefined; renders use the nearest location's set"
                );
                None
            }
            None => None,
        };
        Ok(Self { sets, union })
    }

    /// Whether `Union` renders really use the union (see the `union` field).
    pub fn has_union(&self) -> bool {
        self.union.is_some()
    }

    fn nearest(&self, camera: &PinholeCamera) -> Option<&Gaussians> {
        let c = camera.centre();
        self.sets
            .iter()
            .min_by(|a, b| a.0.distance(c).total_cmp(&b.0.distance(c)))
            .map(|e| &e.1)
    }
}

/// A trained model of one method.
#[derive(Clone, Debug)]
#[allow(clippy::large_enum_variant)] // one value per trained method; never in bulk
pub enum TrainedModel {
    /// One shared set.
    Joint(Gaussians),
    /// One set per location (see [`PerLocationRender`] for how it renders).
    PerLocation(PerLocationModel),
}

impl TrainedModel {
    pub fn num_gaussians(&self) -> usize {
        match self {
            TrainedModel::Joint(g) => g.len(),
            TrainedModel::PerLocation(p) => p.sets.iter().map(|(_, g)| g.len()).sum(),
        }
    }

    /// The set that renders `camera` under `mode` (`None` for an empty per-location
    /// list); joint models ignore `mode`.
    pub fn model_for(&self, camera: &PinholeCamera, mode: PerLocationRender) -> Option<&Gaussians> {
        match self {
            TrainedModel::Joint(g) => Some(g),
            TrainedModel::PerLocation(p) => match (mode, &p.union) {
                (PerLocationRender::Union, Some(u)) => Some(u),
                _ => p.nearest(camera),
            },
        }
    }

    /// Renders `camera` at model time `t` (per-location models: the union, the baseline's
    /// definition).
    pub fn render<B: Backend<f32>>(
        &self,
        backend: &mut B,
        camera: &PinholeCamera,
        t: f32,
    ) -> Result<ImageF32, ReconError> {
        self.render_as(backend, camera, t, PerLocationRender::Union)
    }

    /// Renders `camera` at model time `t`, per-location models as `mode` says.
    pub fn render_as<B: Backend<f32>>(
        &self,
        backend: &mut B,
        camera: &PinholeCamera,
        t: f32,
        mode: PerLocationRender,
    ) -> Result<ImageF32, ReconError> {
        let m = self
            .model_for(camera, mode)
            .ok_or_else(|| ReconError::NoData("per-location model without locations".into()))?;
        let opts = render_options(m.appearance);
        Ok(backend.forward(m, camera, t as f64, &opts)?.color_image())
    }
}

/// Render options of the evaluation and of snapshots: Lite on a black background, Full
/// with the decoder's own background, Δt detached (SpacetimeGS).
pub fn render_options(a: Appearance) -> RenderOptions<f32> {
    RenderOptions {
        background: match a {
            Appearance::Lite => vec![0.0; 3],
            Appearance::Full => Vec::new(),
        },
        detach_dt: true,
        jacobian_clamp_of: None,
    }
}

/// A consistent, read-only state of the engine's model, published after a step.
#[derive(Clone, Debug)]
pub struct Snapshot {
    /// Engine steps done when it was taken.
    pub step: u64,
    /// Model time range of the frames in the pool then (`None` before any frame).
    pub time_range: Option<(f32, f32)>,
    /// Frames in the pool then.
    pub frames: usize,
    /// `None` before the first step (nothing initialised yet).
    pub model: Option<TrainedModel>,
}

/// A shareable handle to the latest [`Snapshot`]: cloning it is cheap, [`SnapshotCell::load`]
/// returns the current `Arc` (the lock is held only to copy or swap the pointer, never
/// while a step or a render runs).
#[derive(Clone, Debug)]
pub struct SnapshotCell(Arc<RwLock<Arc<Snapshot>>>);

impl SnapshotCell {
    pub fn new(s: Snapshot) -> Self {
        Self(Arc::new(RwLock::new(Arc::new(s))))
    }

    /// The latest snapshot.
    pub fn load(&self) -> Arc<Snapshot> {
        match self.0.read() {
            Ok(g) => Arc::clone(&g),
            // a writer panicked mid-swap: the pointer itself is still whole
            Err(p) => Arc::clone(&p.into_inner()),
        }
    }

    pub(crate) fn store(&self, s: Snapshot) {
        let s = Arc::new(s);
        match self.0.write() {
            Ok(mut g) => *g = s,
            Err(p) => *p.into_inner() = s,
        }
    }
}

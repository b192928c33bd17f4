//! Owns the one reconstruction engine: a step-able, incremental optimiser of SpacetimeGS
//! Gaussian sets that every training command, every compared method and the
//! reconstruction node drive (`stitch4d eval`, `train`, `bench-learn`).
//!
//! The engine holds the Gaussian set(s) (one shared set, or one per location for the
//! per-location baseline), their Adam state and density-control schedule, a pool of
//! observations by frame (real perspective views and bridge views, each with model time,
//! camera, per-pixel confidence, β weight and kind), the loss terms as a configured list
//! ([`LossTerm`]) and [`Engine::step`]. Frames come in through [`Engine::add_frame`], before
//! the first step (the offline commands add the whole clip) or between steps (a live
//! stream): the first step initialises each set from the depth-unprojected points of the
//! frames it has; a frame added later adds Gaussians from its own points where they are
//! far from the current set (SpacetimeGS's isolated-point rule, applied per new frame; the
//! warm start of 3DGStream, Sun et al., CVPR 2024, in spirit: the set carries over, new
//! Gaussians only where the new frame shows something the set does not cover).
//!
//! **Time.** The engine works in *model time*, the unit of the Gaussians' temporal
//! centres and scales. Whoever feeds it maps stamps with a [`TimeMap`] fixed when the
//! stream starts: `t = (stamp − origin) / unit` (origin: the first frame's stamp; unit:
//! the clip length for a recorded clip, so the clip spans [0, 1], or
//! `TimeMap::live(unit_s)` for an endless stream). The mapping never changes while the
//! engine runs — the Gaussians' temporal parameters are in model units — so a moving
//! window moves in t, not the other way round.
//!
//! **Sliding window** ([`WindowConfig`]): when set, frames older than `span` (model time)
//! behind the newest frame leave the pool, and Gaussians whose temporal support lies wholly
//! before the window start are pruned. The bound is stated on [`WindowConfig`].
//!
//! **Serving** ([`SnapshotCell`]): after every `snapshot_every` steps the engine publishes
//! an immutable [`Snapshot`] (the current sets, cloned) by swapping an `Arc` under a lock
//! held only for the pointer swap, so a renderer never waits for a training step and never
//! sees a half-updated set.
//!
//! Layering: the engine reads no bags and no ground truth; it depends on
//! `splat::Backend` and the `train` building blocks (loss, Adam, densification, initial
//! points, seam terms, checkpoints) only.

pub mod config;
pub mod engine;
pub mod model;
pub mod pool;
pub mod stats;

pub use config::{
    EngineConfig, InterTerm, LossTerm, RealFractionRamp, RecentSampling, SetLayout, TimeMap,
    WindowConfig,
};
pub use engine::{Engine, FrameAdded, Rig, StepEvent, StepReport};
pub use model::{PerLocationModel, PerLocationRender, Snapshot, SnapshotCell, TrainedModel};
pub use pool::{FrameInput, LocatedPoints, Observation};
pub use stats::{loss_window, DrawnViews, SetStats, StepPhases, TrainStats};

/// Errors of the engine. Every input problem names what was wrong; none leaves the
/// engine in a changed state.
#[derive(Debug, thiserror::Error)]
pub enum ReconError {
    /// Occurs when the configuration is unusable.
    #[error("invalid engine config: {0}")]
    Config(String),
    /// Occurs when an observation of a frame is malformed (sizes, NaN values).
    #[error("frame {frame}, observation {index}: {detail}")]
    BadObservation {
        frame: u64,
        index: usize,
        detail: String,
    },
    /// Occurs when a frame is malformed or conflicts with the pool (duplicate id, NaN time).
    #[error("frame {frame}: {detail}")]
    BadFrame { frame: u64, detail: String },
    /// Occurs when a set has nothing to train on (no views, no initial points).
    #[error("{0}")]
    NoData(String),
    /// Occurs when a checkpoint cannot be written, read, or does not fit this engine.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    #[error(transparent)]
    Splat(#[from] crate::splat::SplatError),
    #[error(transparent)]
    Loss(#[from] crate::train::loss::LossError),
    #[error(transparent)]
    Adam(#[from] crate::train::adam::AdamError),
    #[error(transparent)]
    Densify(#[from] crate::train::densify::DensifyError),
    #[error(transparent)]
    Seam(#[from] crate::train::seam::SeamError),
    #[error(transparent)]
    CheckpointFile(#[from] crate::train::checkpoint::CheckpointError),
}

impl From<crate::train::resident::ViewStepError> for ReconError {
    fn from(e: crate::train::resident::ViewStepError) -> Self {
        use crate::train::resident::ViewStepError as E;
        match e {
            E::Splat(e) => e.into(),
            E::Loss(e) => e.into(),
            E::Densify(e) => e.into(),
            E::Seam(e) => e.into(),
        }
    }
}

//! Owns the Stitch4D method orchestration (MVJOM: multi-view joint optimisation): building
//! each compared method's training set from a scene bag's *training topics only*
//! (`dataset`), and each method as a configuration of the one reconstruction engine
//! (`recon::Engine`) with the offline run that feeds it (`mvjom`). The seam-aware terms
//! β(δ) and L_inter are `train::seam` (re-exported here). Does not own the optimisation
//! loop (`recon`), the rasterizer (`splat`), the optimiser building blocks (`train`), depth
//! (`depth`), bridge synthesis (`bridge`) or evaluation (`eval`).
//!
//! Ground truth never enters here: the builder reads bags through
//! `training_reader::TrainingReader` (topic filter: `/scene/info`, `/cam*`, `/tf_static`).
//! The ground-truth depth upper bound is a `depth::DepthProvider` that only the
//! evaluation module constructs, and every report names the provider used.
//!
//! Methods (`--method`, the paper's Table 1 rows):
//! - `per-location`: each location optimised alone (its own Gaussians, its own real views),
//!   the paper's "SpacetimeGS per location" / "w/o MVJOM, MVBM". Fair budget: it splits the
//!   scene's `iterations` steps evenly over the locations (`iterations / L` each, schedules
//!   scaled), and every joint model runs `iterations` steps on one set with L× the
//!   per-location Gaussian caps. Renders rasterise all sets placed together in the world
//!   frame (the paper's and the definition; each set's Gaussians are unconstrained
//!   outside its own camera's views and may occlude the other's surfaces). The evaluation
//!   also reports `per-location-nearest` — the same trained sets, each render using only
//!   the nearest location's set — as a stronger reference, never as the baseline.
//! - `no-bridge`: one shared set, joint over all real views, no bridge views ("w/o MVBM").
//! - `no-inter`: joint with bridge views and β, without L_inter.
//! - `stitch4d`: the full method (joint, bridges, β, L_inter).

pub mod dataset;
pub mod mvjom;
pub mod refine;
/// Tiny generated scenes for the tests of this crate and of the nodes above it (feature
/// `test-support`; never in a build that serves).
#[cfg(any(test, feature = "test-support"))]
#[doc(hidden)]
pub mod test_scene;

pub use crate::recon::{
    loss_window, DrawnViews, PerLocationModel, PerLocationRender, SetStats, TrainStats,
    TrainedModel,
};
pub use crate::train::seam::{
    beta, boundaries, boundary_distance, gamma, inter_loss, Boundary, InterLoss,
};
pub use dataset::{
    build_training_set, build_training_set_with, read_scene, set_bridges, set_depth,
    set_depth_with_history, set_views, RigGeometry, RigPlan, SampleView, SceneFrames, SetImages,
    SetViews, TrainView, TrainingSet, ViewSelection,
};
pub use mvjom::{
    engine_config, feed_training_set, frame_input, initialised_engine, rig_of, run_config,
    set_frame_input, train_method, train_method_with,
};

use crate::splat::Appearance;
use crate::train::adam::AdamConfig;
use crate::train::densify::DensifyConfig;
use serde::{Deserialize, Serialize};

/// Errors of the method pipeline. Wrapped errors are boxed to keep `Result`s small.
#[derive(Debug, thiserror::Error)]
pub enum MethodError {
    #[error("bag {path}: {source}")]
    Bag {
        path: String,
        #[source]
        source: Box<crate::bag::BagError>,
    },
    /// Occurs when the bag's contents cannot support training (too few frames, …).
    #[error("invalid scene input: {0}")]
    BadInput(String),
    /// Occurs when the configuration is unusable.
    #[error("invalid method config: {0}")]
    Config(String),
    #[error(transparent)]
    Depth(Box<crate::depth::DepthError>),
    #[error(transparent)]
    Ingest(Box<crate::ingest::IngestError>),
    #[error(transparent)]
    Bridge(Box<crate::bridge::BridgeError>),
    #[error(transparent)]
    Splat(Box<crate::splat::SplatError>),
    #[error(transparent)]
    Loss(Box<crate::train::loss::LossError>),
    #[error(transparent)]
    Adam(Box<crate::train::adam::AdamError>),
    #[error(transparent)]
    Densify(Box<crate::train::densify::DensifyError>),
    #[error(transparent)]
    Seam(Box<crate::train::seam::SeamError>),
    #[error(transparent)]
    Recon(Box<crate::recon::ReconError>),
}

macro_rules! boxed_from {
    ($($v:ident: $t:ty),*) => {
        $(impl From<$t> for MethodError {
            fn from(e: $t) -> Self {
                MethodError::$v(Box::new(e))
            }
        })*
    };
}

boxed_from!(
    Depth: crate::depth::DepthError,
    Ingest: crate::ingest::IngestError,
    Bridge: crate::bridge::BridgeError,
    Splat: crate::splat::SplatError,
    Loss: crate::train::loss::LossError,
    Adam: crate::train::adam::AdamError,
    Densify: crate::train::densify::DensifyError,
    Seam: crate::train::seam::SeamError
);

/// Which compared method to train.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum MethodKind {
    /// Full method: joint, bridges, β, L_inter.
    Stitch4d,
    /// Each location alone (SpacetimeGS per location).
    PerLocation,
    /// Joint without bridge views.
    NoBridge,
    /// Joint with bridges, without L_inter.
    NoInter,
}

impl MethodKind {
    pub const ALL: [MethodKind; 4] = [
        MethodKind::Stitch4d,
        MethodKind::PerLocation,
        MethodKind::NoBridge,
        MethodKind::NoInter,
    ];

    /// The name used in reports and JSON keys.
    pub fn name(self) -> &'static str {
        match self {
            MethodKind::Stitch4d => "stitch4d",
            MethodKind::PerLocation => "per-location",
            MethodKind::NoBridge => "no-bridge",
            MethodKind::NoInter => "no-inter",
        }
    }

    pub fn uses_bridges(self) -> bool {
        matches!(self, MethodKind::Stitch4d | MethodKind::NoInter)
    }

    pub fn uses_inter(self) -> bool {
        self == MethodKind::Stitch4d
    }

    /// β(δ) belongs to the seam-aware joint objective; the per-location baseline and the
    /// no-bridge ablation train plain SpacetimeGS losses.
    pub fn uses_beta(self) -> bool {
        self.uses_bridges()
    }
}

/// Appearance model selection for the CLI (`--appearance lite|full`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum AppearanceArg {
    /// RGB per Gaussian.
    Lite,
    /// 9 features per Gaussian decoded by the SpacetimeGS MLP.
    Full,
}

impl From<AppearanceArg> for Appearance {
    fn from(a: AppearanceArg) -> Self {
        match a {
            AppearanceArg::Lite => Appearance::Lite,
            AppearanceArg::Full => Appearance::Full,
        }
    }
}

/// Seam-aware loss weights (DESIGN.md). Defaults are this project's choices (the paper
/// gives none): τ = 2 m makes β fall to 1 + 0.04·λ at a real camera 5 m from the
/// boundary of a 10 m segment while bridges within a metre of it get almost the full
/// 1 + λ; L_inter pairs are sampled at δ ∈ [0, `inter_max_offset_m`]. λ_inter = 0.05
/// (was 0.2): see "Mini-profile choices" on [`Profile`] for the measurement.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
#[serde(default, deny_unknown_fields)]
pub struct SeamConfig {
    /// λ_seam in β(δ) = 1 + λ_seam·exp(−δ²/2τ²).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = 1.0))]
    pub lambda_seam: f64,
    /// τ (metres) of β.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = 2.0))]
    pub tau_seam: f64,
    /// Weight λ_inter of L_inter in the step loss.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = 0.05))]
    pub lambda_inter: f64,
    /// τ_inter (metres) of γ(δ) = exp(−δ²/2τ_inter²).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = 2.0))]
    pub tau_inter: f64,
    /// Largest distance δ of an L_inter camera pair from its boundary (each camera of the
    /// pair sits at δ on its side of the boundary plane).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = 1.5))]
    pub inter_max_offset_m: f64,
    /// One L_inter pair every n steps.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = 1))]
    pub inter_every: u64,
}

impl Default for SeamConfig {
    fn default() -> Self {
        Self {
            lambda_seam: 1.0,
            tau_seam: 2.0,
            lambda_inter: 0.05,
            tau_inter: 2.0,
            inter_max_offset_m: 1.5,
            inter_every: 1,
        }
    }
}

/// Everything a method's training needs besides the bag (one serde struct, filled from a
/// `--profile` preset and overridden by flags).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MethodConfig {
    /// Perspective view side (pixels) of real and bridge training views.
    pub view_size: usize,
    /// Side (pixels) of the bridge views when it differs from `view_size` (`None`: the
    /// same): smaller bridge views supervise the coarse structure only.
    pub bridge_view_size: Option<usize>,
    /// Which of the 120 views per panorama are used.
    pub views: ViewSelection,
    /// Field of view of the regular views (degrees).
    pub view_fov_deg: f64,
    /// Bridges per segment (MVBM) and their shift along the segment (see
    /// `bridge::BridgePlanParams`).
    pub bridges_per_segment: usize,
    pub bridge_offset_m: f64,
    /// Probability that a batch slot draws a real view (the rest draw bridge views) when
    /// the method has bridges.
    pub real_fraction: f64,
    /// A schedule of `real_fraction` over the steps (`None`: constant); its steps scale
    /// with [`MethodConfig::with_steps`].
    pub real_fraction_ramp: Option<crate::recon::RealFractionRamp>,
    /// Loss weight of every bridge view relative to a real view (× β(δ); 1: equal).
    pub bridge_weight: f64,
    /// Exponent applied to a bridge view's per-pixel confidence before it weighs the loss
    /// (1: as the warp gives it; > 1 suppresses the uncertain pixels more).
    pub bridge_confidence_power: f64,
    /// Whether bridge views' gradients count towards densification (`recon::EngineConfig`).
    pub densify_from_bridges: bool,
    /// The depth warp's `WarpParams::min_parallax_deg` for bridge synthesis (0: off).
    pub bridge_min_parallax_deg: f64,
    /// Depth refinement from the reconstruction (`None`: off, the default; see
    /// [`refine::DepthRefine`] for what was measured).
    pub depth_refine: Option<refine::DepthRefine>,
    /// Optimiser steps per scene, the same total for every method (fair budget):
    /// `per-location` splits them evenly over its L locations (each location's run gets
    /// `iterations / L` steps with its densification and learning-rate schedule scaled by
    /// 1/L, see [`MethodConfig::with_steps`]); joint models run all of them on one set.
    /// With batch B both spend `iterations × B` view renders per scene in total.
    pub iterations: u64,
    /// Views per step.
    pub batch_size: usize,
    /// Side (pixels) of the two L_inter renders (they only need the boundary region's
    /// structure, so they may be smaller than the training views).
    pub inter_view_size: usize,
    /// SSIM weight λ of the photometric loss.
    pub lambda_ssim: f64,
    pub appearance: AppearanceArg,
    /// Camera-position noise as a fraction of the inter-location distance, applied to the
    /// training poses only (a fixed offset per camera of exactly that length in a seeded
    /// random direction).
    pub pose_noise: f64,
    pub seed: u64,
    /// Initial points: every n-th ERP pixel of each real panorama's estimated depth.
    pub init_stride: usize,
    /// Initial points: upper bound per location (joint models get this × the number of
    /// locations, as does `densify.max_gaussians`, so all methods share one total budget).
    pub init_max_points: usize,
    /// Initial points farther than this (metres) are dropped.
    pub init_max_depth: f32,
    /// Fraction of the most isolated points kept per later frame (SpacetimeGS).
    pub init_later_keep: f32,
    /// Initial opacity.
    pub init_opacity: f32,
    pub seam: SeamConfig,
    pub adam: AdamConfig,
    pub densify: DensifyConfig,
}

impl Default for MethodConfig {
    fn default() -> Self {
        Self::profile(Profile::Mini)
    }
}

/// Size presets (`--profile`).
///
/// Fair budget (all profiles): every method gets `iterations` optimiser steps × `batch_size`
/// views per scene; `per-location` splits the steps evenly over its locations (schedules
/// scaled, [`MethodConfig::with_steps`]); the Gaussian caps `init_max_points` and
/// `densify.max_gaussians` are per location, joint models get L× them. (Before this, the
/// per-location baseline ran `iterations` steps *per location*, i.e. 2× the joint models'
/// budget on the two-location mini scenes.)
///
/// How the mini profile's values were chosen (every experiment, its scenes and command)
/// is the experiment log in docs/RESULTS.md, "How the mini profile was chosen".
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Profile {
    /// The test preset (`ci`, also spelled `test`): the whole pipeline on one small bag
    /// in seconds — 24-px training views, ~2,300 Gaussians. For tests and smoke runs, not
    /// for real cameras (use `mini`).
    #[cfg_attr(feature = "clap", value(alias = "test"))]
    #[serde(alias = "test")]
    Ci,
    /// The CPU default for the mini suite (3 scenes × 4 methods × 2 settings ≤ 30 min on
    /// 2 cores).
    Mini,
    /// The paper's protocol: 120 views at 512 px, 60 000 iterations, batch 4.
    Paper,
}

impl MethodConfig {
    /// The preset of `p` (see [`Profile`]); flags override single fields afterwards.
    pub fn profile(p: Profile) -> Self {
        let base = Self {
            view_size: 64,
            bridge_view_size: None,
            views: ViewSelection::Centres,
            view_fov_deg: 90.0,
            bridges_per_segment: 9,
            bridge_offset_m: 0.5,
            real_fraction: 0.75,
            real_fraction_ramp: None,
            bridge_weight: 1.0,
            bridge_confidence_power: 1.0,
            depth_refine: None,
            bridge_min_parallax_deg: 0.0,
            densify_from_bridges: true,
            iterations: 600,
            batch_size: 2,
            inter_view_size: 48,
            lambda_ssim: crate::train::loss::DEFAULT_LAMBDA_SSIM,
            appearance: AppearanceArg::Lite,
            pose_noise: 0.0,
            seed: 0,
            init_stride: 2,
            init_max_points: 15_000,
            init_max_depth: 400.0,
            init_later_keep: 0.1,
            init_opacity: 0.5,
            seam: SeamConfig::default(),
            adam: AdamConfig {
                // Short CPU runs: colours move 4× faster than SpacetimeGS's 2.5e-3
                lr_features: 1e-2,
                lr_means_max_steps: 600,
                ..AdamConfig::default()
            },
            densify: DensifyConfig {
                start_iter: 200,
                stop_iter: 400,
                every: 200,
                prune_stop_iter: 400,
                opacity_reset_every: 0,
                max_gaussians: 30_000,
                ..DensifyConfig::default()
            },
        };
        match p {
            Profile::Mini => base,
            Profile::Ci => Self {
                view_size: 24,
                inter_view_size: 16,
                iterations: 12,
                init_stride: 8,
                init_max_points: 3000,
                adam: AdamConfig {
                    lr_means_max_steps: 12,
                    ..base.adam.clone()
                },
                densify: DensifyConfig {
                    start_iter: 4,
                    stop_iter: 8,
                    every: 4,
                    prune_stop_iter: 8,
                    ..base.densify.clone()
                },
                ..base
            },
            Profile::Paper => Self {
                view_size: 512,
                inter_view_size: 512,
                views: ViewSelection::All,
                iterations: 60_000,
                batch_size: 4,
                init_stride: 1,
                init_max_points: 1_000_000,
                init_later_keep: 0.25,
                init_opacity: 0.1,
                adam: AdamConfig {
                    lr_means_max_steps: 60_000,
                    ..AdamConfig::default()
                },
                densify: DensifyConfig {
                    stop_iter: 18_000,
                    prune_stop_iter: 18_000,
                    ..DensifyConfig::default()
                },
                ..base
            },
        }
    }

    /// Full setting: score every n-th frame (ci 3, mini 2: LPIPS dominates the CPU
    /// evaluation time; paper 1).
    pub fn full_eval_stride(p: Profile) -> usize {
        match p {
            Profile::Ci => 3,
            Profile::Mini => 2,
            Profile::Paper => 1,
        }
    }

    /// This config with `steps` optimiser steps and the step-indexed schedules (the
    /// densification window and period, the prune window, the opacity-reset period and the
    /// means' learning-rate decay length) scaled by `steps / iterations`, so a shortened run
    /// keeps the same schedule shape (used to split the per-scene step budget over
    /// per-location runs). Scaled values are rounded and kept ≥ 1 where they were ≥ 1.
    pub fn with_steps(&self, steps: u64) -> Self {
        let mut c = self.clone();
        let steps = steps.max(1);
        let from = self.iterations.max(1);
        let scale = |v: u64| -> u64 {
            if v == 0 {
                0
            } else {
                ((v as u128 * steps as u128 + from as u128 / 2) / from as u128).max(1) as u64
            }
        };
        c.iterations = steps;
        c.adam.lr_means_max_steps = scale(self.adam.lr_means_max_steps);
        c.densify.start_iter = scale(self.densify.start_iter);
        c.densify.stop_iter = scale(self.densify.stop_iter);
        c.densify.every = scale(self.densify.every);
        c.densify.prune_stop_iter = scale(self.densify.prune_stop_iter);
        c.densify.opacity_reset_every = scale(self.densify.opacity_reset_every);
        c.real_fraction_ramp = self
            .real_fraction_ramp
            .map(|r| crate::recon::RealFractionRamp {
                start: scale(r.start),
                stop: scale(r.stop).max(scale(r.start) + 1),
                end: r.end,
            });
        if let Some(r) = &mut c.depth_refine {
            r.at_steps = r.at_steps.iter().map(|&s| scale(s)).collect();
            r.at_steps.dedup();
        }
        c
    }

    /// The bridge synthesizer of this config (the depth warp with the method's settings).
    pub fn synthesizer(&self) -> crate::bridge::DepthWarpSynthesizer {
        let mut s = crate::bridge::DepthWarpSynthesizer::default();
        s.params.min_parallax_deg = self.bridge_min_parallax_deg as f32;
        s
    }

    /// Checks ranges (typed error naming the field).
    pub fn validate(&self) -> Result<(), MethodError> {
        let bad = |s: String| Err(MethodError::Config(s));
        if self.view_size < 4 {
            return bad(format!("view_size {} < 4", self.view_size));
        }
        if let Some(b) = self.bridge_view_size.filter(|&b| b < 4) {
            return bad(format!("bridge_view_size {b} < 4"));
        }
        if self.inter_view_size < 2 {
            return bad(format!("inter_view_size {} < 2", self.inter_view_size));
        }
        if self.batch_size == 0 {
            return bad("batch_size must be ≥ 1".into());
        }
        if !(0.0..=1.0).contains(&self.real_fraction) {
            return bad(format!(
                "real_fraction {} not in [0, 1]",
                self.real_fraction
            ));
        }
        if !(self.bridge_weight.is_finite() && self.bridge_weight >= 0.0) {
            return bad(format!("bridge_weight {} must be ≥ 0", self.bridge_weight));
        }
        if !(self.bridge_confidence_power.is_finite() && self.bridge_confidence_power > 0.0) {
            return bad(format!(
                "bridge_confidence_power {} must be > 0",
                self.bridge_confidence_power
            ));
        }
        if let Some(e) = self.real_fraction_ramp.and_then(|r| r.problem()) {
            return bad(e);
        }
        if !(self.bridge_min_parallax_deg.is_finite() && self.bridge_min_parallax_deg >= 0.0) {
            return bad(format!(
                "bridge_min_parallax_deg {} must be ≥ 0",
                self.bridge_min_parallax_deg
            ));
        }
        if let Some(e) = self.depth_refine.as_ref().and_then(|r| r.problem()) {
            return bad(e);
        }
        if !(self.pose_noise.is_finite() && self.pose_noise >= 0.0) {
            return bad(format!("pose_noise {} must be ≥ 0", self.pose_noise));
        }
        if self.init_stride == 0 {
            return bad("init_stride must be ≥ 1".into());
        }
        let s = &self.seam;
        for (n, v) in [
            ("lambda_seam", s.lambda_seam),
            ("tau_seam", s.tau_seam),
            ("lambda_inter", s.lambda_inter),
            ("tau_inter", s.tau_inter),
            ("inter_max_offset_m", s.inter_max_offset_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("seam.{n} = {v} must be finite and ≥ 0"));
            }
        }
        Ok(())
    }
}

//! Owns the fitting benchmark: the SpacetimeGS backbone (the reconstruction engine,
//! `recon`, in its joint layout on real views only) fitted to the real views of chosen
//! camera locations of a scene bag, and the measurement that it learns: a PSNR-vs-steps
//! curve, and evaluation on the bag's "seen" evaluation views and on held-out
//! training-style views.
//!
//! Its training data comes from the method's one pipeline
//! (`method::build_training_set_with`, without bridges): the same reader, dynamic masks,
//! depth providers, view cut and unprojection as every method and the live nodes; the
//! benchmark keeps the views at [`view_indices`] of the fitted locations, and the
//! initial points of `init_frames` frames, and feeds them as the `no-bridge` method does
//! (β = 1, no L_inter). What stays here is the benchmark's own: its config and schedule,
//! the held-out views (the same panoramas cut in a turned view set, never trained on), the
//! curve and the report.
//!
//! Depth for initialisation ([`DepthChoice`], the protocol's one choice):
//! - `ground-sphere` (training path): `depth::GroundSphereDepth`, a geometric prior
//!   needing no ground truth: rays going down end on the flat ground at the camera height
//!   of `/scene/info`, every other ray (and ground beyond it) on a sphere of radius
//!   `far_m` around the camera.
//! - `stereo` (default, training path): the cross-location spherical plane-sweep stereo
//!   with ground prior (`depth::SphericalSweepStereo`, default parameters) on every camera
//!   of each frame set; pixels with no range, or past the far sphere, take the
//!   ground-sphere prior (`depth::FilledByPrior`).
//! - `upper-bound`: the bag's `/gt` depth (the protocol's ground-truth provider), its
//!   holes filled the same way — an upper bound only; every report names the depth
//!   source it used.
//!
//! With several locations (`FitConfig::locations`) all their real views go into one
//! engine (plain joint fitting, not the Stitch4D method).
//!
//! Ground-truth evaluation images are read only through `bag::ground_truth::EvalViewReader`
//! into [`EvalTarget`], a type the engine does not accept.

use super::protocol::{read_ground_truth, GtFrameDepth, ProtocolError};
use crate::bag::ground_truth::EvalViewReader;
use crate::bag::BagError;
use crate::depth::{DepthProvider, FilledByPrior, GroundSphereDepth, SphericalSweepStereo};
use crate::eval::lpips::{Lpips, LpipsError};
use crate::geometry::{
    erp_to_pinhole, view_set, Pinhole, PinholeCamera, Pose, ViewSetParams, ViewSpec,
};
use crate::img::ImageF32;
use crate::method::{
    build_training_set_with, feed_training_set, read_scene, MethodConfig, MethodError, MethodKind,
    TrainView, TrainingSet, ViewSelection,
};
use crate::metrics::{self, MetricError};
use crate::msgs::stitch4d::{SceneInfo, CONDITION_SEEN};
use crate::recon::{Engine, EngineConfig, ReconError, StepEvent};
use crate::splat::{Appearance, Backend, CpuBackend, Gaussians, RenderOptions, SplatError};
use crate::train::resident::ResidentStep;
use glam::DQuat;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::Instant;

/// Environment variable naming an LPIPS-Alex safetensors file; LPIPS is reported when set.
pub const LPIPS_ENV: &str = "STITCH4D_LPIPS_WEIGHTS";

/// Errors from loading, fitting and evaluating a location.
#[derive(Debug, thiserror::Error)]
pub enum FitError {
    /// Occurs when the bag cannot be read or is not a scene bag.
    #[error(transparent)]
    Bag(#[from] BagError),
    /// Occurs when a requested location is not a camera of the bag.
    #[error("location {location} out of range: the bag has {cameras} cameras")]
    Location { location: usize, cameras: usize },
    /// Occurs when the fit settings are unusable (sizes, counts).
    #[error("invalid fit config: {0}")]
    Config(String),
    /// Occurs when an evaluation view message is malformed.
    #[error("evaluation view {index}: {detail}")]
    EvalView { index: usize, detail: String },
    /// Occurs when the method's pipeline cannot build the training set.
    #[error(transparent)]
    Method(#[from] MethodError),
    /// Occurs when the bag's ground truth (the upper bound) cannot be read.
    #[error(transparent)]
    Protocol(Box<ProtocolError>),
    #[error(transparent)]
    Recon(#[from] ReconError),
    #[error(transparent)]
    Render(#[from] SplatError),
    #[error(transparent)]
    Metric(#[from] MetricError),
    #[error(transparent)]
    Lpips(#[from] LpipsError),
}

impl From<ProtocolError> for FitError {
    fn from(e: ProtocolError) -> Self {
        FitError::Protocol(Box::new(e))
    }
}

/// Where initialisation depth comes from (see the module docs): the protocol's one depth
/// choice; the fitting benchmark takes `ground-sphere`, `stereo` and `upper-bound`.
pub use super::protocol::DepthChoice;

/// What to fit and how.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FitConfig {
    /// Camera locations whose real views are trained together (one Gaussian set).
    pub locations: Vec<usize>,
    /// Side of the square training views (px).
    pub view_size: usize,
    /// How many of the 120 views per frame (evenly spaced indices; 120 = all).
    pub views: usize,
    /// Held-out training-style views per location: centre views of a view set turned by
    /// `HELD_OUT_YAW_DEG` about the vertical, spread over the frames.
    pub held_out: usize,
    /// Radius of the far sphere of the ground-sphere prior (m).
    pub far_m: f64,
    pub depth: DepthChoice,
    pub appearance: Appearance,
    /// Frames whose views are unprojected for the initial points (evenly spread).
    pub init_frames: usize,
    /// Curve sampling interval in iterations (0: only start and end).
    pub eval_every: u64,
    /// Training views whose PSNR forms the curve's `train_psnr` (a fixed subset).
    pub curve_train_views: usize,
    /// Side of the evaluation renders (px); 0 = `view_size`. Ground-truth views are
    /// box-downsampled to it and their intrinsics scaled.
    pub eval_size: usize,
    /// Engine steps.
    pub iterations: u64,
    /// Checkpoint interval in steps (`stitch4d train`; 0: only at the end).
    pub checkpoint_every: u64,
    /// Progress-message interval in steps.
    pub log_every: u64,
    /// Panorama pixel stride of the initial points' unprojection (the method pipeline's
    /// `init_stride`; the engine's `init.max_points`, `later_frames_keep`, `init_opacity`
    /// select and build them).
    pub init_stride: usize,
    /// The engine (joint layout; its `extent_fallback_m` is replaced by `far_m / 3`).
    pub engine: EngineConfig,
}

/// Yaw of the held-out view set relative to the training one (half the 10° side offset
/// plus a little, so no held-out view coincides with a training view).
pub const HELD_OUT_YAW_DEG: f64 = 23.0;

impl Default for FitConfig {
    fn default() -> Self {
        let mut engine = EngineConfig {
            batch_size: 4,
            ..EngineConfig::default()
        };
        // the CPU rasterizer's practical size; 120 views at 64 px fill ~60 000 in 1000 steps
        engine.densify.max_gaussians = 200_000;
        let mut cfg = Self {
            locations: vec![0],
            view_size: 64,
            views: 120,
            held_out: 20,
            far_m: 30.0,
            depth: DepthChoice::Stereo,
            appearance: Appearance::Lite,
            init_frames: 3,
            eval_every: 500,
            curve_train_views: 16,
            eval_size: 0,
            iterations: 3000,
            checkpoint_every: 300,
            log_every: 30,
            init_stride: crate::train::init::InitConfig::default().pixel_stride,
            engine,
        };
        scale_schedule(&mut cfg, 3000);
        cfg
    }
}

/// Adapts SpacetimeGS's 30 000-step schedules to `iterations` steps: densification
/// from 1/6 to 1/2 of the run every 1/15 (SpacetimeGS's 500 / 9000 / 100 out of 30 000,
/// coarsened so a short run gets several rounds), opacity resets off below 3000 steps
/// (a reset needs hundreds of steps to recover), pruning until 3/4, position-lr decay over
/// the run. Also sets `iterations` and the log / checkpoint intervals.
pub fn scale_schedule(cfg: &mut FitConfig, iterations: u64) {
    let it = iterations.max(1);
    cfg.iterations = iterations;
    cfg.engine.adam.lr_means_max_steps = it;
    cfg.engine.stats_window = crate::recon::loss_window(iterations);
    let d = &mut cfg.engine.densify;
    d.start_iter = (it / 6).max(1);
    d.stop_iter = (it / 2).max(1);
    d.every = (it / 15).max(1);
    d.prune_stop_iter = (3 * it / 4).max(1);
    d.opacity_reset_every = if it >= 3000 { it / 10 } else { 0 };
    cfg.log_every = (it / 100).max(1);
    cfg.checkpoint_every = (it / 10).max(1);
}

/// The training side of a fit: the method pipeline's training set restricted to the
/// fitted locations (their real views at [`view_indices`], their initial points of the
/// init frames), and the held-out views.
#[derive(Clone, Debug)]
pub struct SceneViews {
    pub info: SceneInfo,
    /// The restricted training set (no bridges; `init_points` empty for locations not
    /// fitted and outside the init frames).
    pub set: TrainingSet,
    /// The training views (`set.real`'s), frame-major, then location, then view order.
    pub views: Vec<TrainView>,
    /// Held-out training-style views (same panoramas, turned view set; never trained on).
    pub held_out: Vec<TrainView>,
    /// The method settings the set was built with (and is fed with).
    pub method: MethodConfig,
}

/// A ground-truth evaluation view (from `/eval/views`). Deliberately not a `TrainView`.
#[derive(Clone, Debug)]
pub struct EvalTarget {
    pub camera: PinholeCamera,
    pub time: f32,
    pub image: ImageF32,
    pub frame: usize,
    pub heading: usize,
}

/// Mean image metrics over a set of views.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    pub views: usize,
    pub psnr: f64,
    pub ssim: f64,
    /// LPIPS-Alex when weights were given (`STITCH4D_LPIPS_WEIGHTS`).
    pub lpips: Option<f64>,
}

/// One sample of the learning curve.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    pub iteration: u64,
    /// Training wall time so far (evaluation excluded), seconds.
    pub seconds: f64,
    /// Mean PSNR over a fixed subset of training views (dB).
    pub train_psnr: f64,
    /// Mean PSNR over the seen evaluation views (dB).
    pub seen_psnr: f64,
}

/// The outcome of [`fit`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitReport {
    pub bag: String,
    pub locations: Vec<usize>,
    /// The depth source of the initialisation (`upper-bound` means ground truth was used).
    pub depth_source: String,
    pub appearance: Appearance,
    pub view_size: usize,
    pub train_views: usize,
    pub initial_gaussians: usize,
    pub final_gaussians: usize,
    pub iterations: u64,
    /// Training wall time (s), evaluation excluded.
    pub train_seconds: f64,
    pub curve: Vec<CurvePoint>,
    /// Seen evaluation views before training (the initialisation).
    pub seen_initial: Metrics,
    pub seen: Metrics,
    pub held_out: Metrics,
    pub train: Metrics,
}

/// Evenly spaced indices into the 120-view set: `k·120/n` (n = 20 gives the 20 centre
/// views, one per dodecahedron direction).
pub fn view_indices(n: usize) -> Vec<usize> {
    let n = n.clamp(1, 120);
    (0..n).map(|k| k * 120 / n).collect()
}

fn frame_time(frame: usize, frames: usize) -> f32 {
    if frames <= 1 {
        0.5
    } else {
        frame as f32 / (frames - 1) as f32
    }
}

fn check_locations(info: &SceneInfo, locations: &[usize]) -> Result<(), FitError> {
    if locations.is_empty() {
        return Err(FitError::Config("no locations given".into()));
    }
    let cameras = info.num_cameras as usize;
    for &location in locations {
        if location >= cameras {
            return Err(FitError::Location { location, cameras });
        }
    }
    Ok(())
}

/// The frames whose points initialise the model: `k = init_frames` evenly spread over
/// `n` (the first and the last among them).
fn init_frame_indices(init_frames: usize, n: usize) -> Vec<usize> {
    let k = init_frames.clamp(1, n.max(1));
    (0..k)
        .map(|i| if k == 1 { 0 } else { i * (n - 1) / (k - 1) })
        .collect()
}

/// The method settings of the fit's training set: its view size and initial-point
/// stride, the whole view set (cut down by [`view_indices`] afterwards), no pose noise.
fn method_config(cfg: &FitConfig) -> MethodConfig {
    MethodConfig {
        view_size: cfg.view_size,
        views: ViewSelection::All,
        bridge_view_size: None,
        pose_noise: 0.0,
        init_stride: cfg.init_stride.max(1),
        init_max_depth: cfg.engine.init.max_depth.max(cfg.far_m as f32 * 2.0),
        ..MethodConfig::default()
    }
}

/// Reads the bag's training topics through the method's pipeline and keeps the views and
/// initial points of `cfg.locations` (module docs).
pub fn load_views(bag: &Path, cfg: &FitConfig) -> Result<SceneViews, FitError> {
    if cfg.view_size < 8 || cfg.view_size > 1024 {
        return Err(FitError::Config(format!(
            "view_size {} must be in 8..=1024",
            cfg.view_size
        )));
    }
    let scene = read_scene(bag)?;
    let info = scene.info.clone();
    check_locations(&info, &cfg.locations)?;
    let n = scene.frames.len();
    if n < 3 {
        return Err(FitError::Config(format!(
            "the bag has {n} frame sets: the training pipeline's dynamic masks need at least 3"
        )));
    }
    let prior = GroundSphereDepth { far_m: cfg.far_m };
    let gt = match cfg.depth {
        DepthChoice::UpperBound => Some(read_ground_truth(bag)?),
        _ => None,
    };
    let stereo;
    let upper;
    let depth: &dyn DepthProvider = match (cfg.depth, &gt) {
        (DepthChoice::GroundSphere, _) => &prior,
        (DepthChoice::Stereo, _) => {
            stereo = FilledByPrior {
                inner: SphericalSweepStereo::default(),
                prior,
            };
            &stereo
        }
        (DepthChoice::UpperBound, Some(gt)) => {
            upper = FilledByPrior {
                inner: GtFrameDepth { gt },
                prior,
            };
            &upper
        }
        (DepthChoice::UpperBound, None) | (DepthChoice::Mono, _) => {
            return Err(FitError::Config(
                "depth mono is the protocol's (stitch4d eval --depth mono); the fitting \
                 benchmark takes ground-sphere, stereo or upper-bound"
                    .into(),
            ))
        }
    };
    let method = method_config(cfg);
    let kept = view_indices(cfg.views);
    let frames: Vec<usize> = (0..n).collect();
    let mut set = build_training_set_with(&scene, &frames, &method, depth, false, |plan| {
        plan.keep_views(&kept)
    })?;
    set.real.retain(|v| cfg.locations.contains(&v.location));
    let init_times: Vec<f32> = init_frame_indices(cfg.init_frames, n)
        .into_iter()
        .map(|f| set.frame_times[f])
        .collect();
    for (c, pts) in set.init_points.iter_mut().enumerate() {
        if cfg.locations.contains(&c) {
            pts.retain(|p| init_times.contains(&p.time));
        } else {
            pts.clear();
        }
    }
    let views: Vec<TrainView> = set.real.iter().map(|v| v.view.clone()).collect();
    // held-out: centre views of the turned set, spread over directions and frames
    let all = view_set(&ViewSetParams {
        size: cfg.view_size,
        fov_deg: method.view_fov_deg,
        ..Default::default()
    });
    let yaw = DQuat::from_rotation_z(HELD_OUT_YAW_DEG.to_radians());
    let centres: Vec<&ViewSpec> = all
        .iter()
        .filter(|s| s.kind == crate::geometry::ViewKind::Centre)
        .collect();
    let mut held_out = Vec::new();
    for &loc in &cfg.locations {
        let pose = set.camera_poses[loc];
        for k in 0..cfg.held_out {
            let s = centres[(k * 7) % centres.len()];
            let slot = (k * 3) % set.frames.len();
            let rot = yaw * s.rotation;
            held_out.push(TrainView {
                camera: PinholeCamera {
                    intrinsics: s.intrinsics,
                    pose: Pose::new(pose.rotation * rot, pose.translation),
                },
                time: set.frame_times[set.frames[slot]],
                image: std::sync::Arc::new(erp_to_pinhole(
                    &set.panoramas[slot][loc],
                    rot,
                    &s.intrinsics,
                    false,
                )),
                weight_map: None,
                view_weight: 1.0,
                synthetic: false,
            });
        }
    }
    Ok(SceneViews {
        info,
        set,
        views,
        held_out,
        method,
    })
}

/// The engine configuration of a fit (joint layout on real views; extent fallback
/// `far_m / 3` for a single panorama position).
pub fn engine_config(cfg: &FitConfig) -> EngineConfig {
    let mut e = cfg.engine.clone();
    e.appearance = cfg.appearance;
    e.layout = crate::recon::SetLayout::Joint;
    e.extent_fallback_m = (cfg.far_m / 3.0).max(1.0);
    e
}

/// Feeds the fit's training set to `engine` frame by frame, as the `no-bridge` method
/// feeds a built set (`method::feed_training_set`: real views with β = 1, each
/// location's points of that frame).
pub fn feed_views<B: Backend<f32> + ResidentStep>(
    engine: &mut Engine<B>,
    scene: &SceneViews,
) -> Result<(), FitError> {
    feed_training_set(engine, &scene.set, MethodKind::NoBridge, &scene.method)?;
    Ok(())
}

impl SceneViews {
    /// Drops the initial points, for an engine that already holds its Gaussians (resumed
    /// from a checkpoint): only the views are fed then.
    pub fn drop_points(&mut self) {
        self.set.init_points.iter_mut().for_each(Vec::clear);
    }
}

/// Pinhole intrinsics for the image resized to `w`×`h` (continuous coordinates scale;
/// pixel centres stay at i + 0.5).
pub fn scale_intrinsics(p: &Pinhole, w: usize, h: usize) -> Pinhole {
    let (sx, sy) = (w as f64 / p.width as f64, h as f64 / p.height as f64);
    Pinhole {
        width: w,
        height: h,
        fx: p.fx * sx,
        fy: p.fy * sy,
        cx: p.cx * sx,
        cy: p.cy * sy,
    }
}

/// The "seen" `/eval/views` of `locations` (views at the camera positions with other
/// headings), resized to `size`. Evaluation only.
pub fn seen_targets(
    bag: &Path,
    info: &SceneInfo,
    locations: &[usize],
    size: usize,
) -> Result<Vec<EvalTarget>, FitError> {
    let frames = info.frames.max(1) as usize;
    let mut out = Vec::new();
    for (index, v) in EvalViewReader::open(bag)?.enumerate() {
        let v = v?;
        if v.condition != CONDITION_SEEN || !locations.contains(&(v.viewpoint as usize)) {
            continue;
        }
        let bad = |detail: String| FitError::EvalView { index, detail };
        let image = crate::msgs::convert::image_to_rgb(&v.image).map_err(|e| bad(e.to_string()))?;
        let ci = &v.camera_info;
        if ci.width as usize != image.width || ci.height as usize != image.height {
            return Err(bad(format!(
                "camera_info {}x{} vs image {}x{}",
                ci.width, ci.height, image.width, image.height
            )));
        }
        let intr = Pinhole::from_k_ros(image.width, image.height, &ci.k);
        intr.validate().map_err(|e| bad(e.to_string()))?;
        let pose = v.pose.to_pose().map_err(|e| bad(e.to_string()))?;
        let h = (size as f64 * image.height as f64 / image.width as f64).round() as usize;
        let h = h.max(1);
        out.push(EvalTarget {
            camera: PinholeCamera {
                intrinsics: scale_intrinsics(&intr, size, h),
                pose,
            },
            time: frame_time(v.frame as usize, frames),
            image: image.resample_box(size, h),
            frame: v.frame as usize,
            heading: v.heading as usize,
        });
    }
    Ok(out)
}

/// The LPIPS network from `STITCH4D_LPIPS_WEIGHTS`, if set.
pub fn lpips_from_env() -> Result<Option<Lpips>, FitError> {
    match std::env::var_os(LPIPS_ENV) {
        Some(p) if !p.is_empty() => Ok(Some(Lpips::load(Path::new(&p))?)),
        _ => Ok(None),
    }
}

/// Mean PSNR / SSIM (/ LPIPS) of `model` over (camera, time, image) targets.
pub fn evaluate<'a, B: Backend<f32>>(
    backend: &mut B,
    model: &Gaussians,
    opts: &RenderOptions<f32>,
    targets: impl Iterator<Item = (&'a PinholeCamera, f32, &'a ImageF32)>,
    lpips: Option<&Lpips>,
    with_ssim: bool,
) -> Result<Metrics, FitError> {
    let mut m = Metrics::default();
    let mut lp = 0.0;
    // LPIPS-Alex needs ≥ 31 px a side; smaller views report LPIPS as absent, not an error.
    let mut lpips_too_small = false;
    for (cam, t, img) in targets {
        let r = backend.forward(model, cam, t as f64, opts)?.color_image();
        m.psnr += metrics::psnr(&r, img)?;
        if with_ssim {
            m.ssim += metrics::ssim(&r, img)?;
        }
        if let Some(l) = lpips {
            let min_side = crate::eval::lpips::MIN_SIDE;
            if img.width < min_side || img.height < min_side {
                lpips_too_small = true;
            } else if !lpips_too_small {
                lp += l.distance(&r, img)?;
            }
        }
        m.views += 1;
    }
    if lpips_too_small {
        tracing::warn!(
            "LPIPS not reported: views are smaller than {} px a side",
            crate::eval::lpips::MIN_SIDE
        );
    }
    if m.views > 0 {
        let n = m.views as f64;
        m.psnr /= n;
        m.ssim /= n;
        m.lpips = lpips.filter(|_| !lpips_too_small).map(|_| lp / n);
    }
    Ok(m)
}

fn eval_targets(t: &[EvalTarget]) -> impl Iterator<Item = (&PinholeCamera, f32, &ImageF32)> {
    t.iter().map(|e| (&e.camera, e.time, &e.image))
}

fn view_targets(v: &[TrainView]) -> impl Iterator<Item = (&PinholeCamera, f32, &ImageF32)> {
    v.iter().map(|e| (&e.camera, e.time, &*e.image))
}

/// Fits `cfg.locations` of `bag` for `cfg.iterations` engine steps and measures the
/// learning curve and the final metrics. `progress` shows a progress bar.
pub fn fit(bag: &Path, cfg: &FitConfig, progress: bool) -> Result<FitReport, FitError> {
    let scene = load_views(bag, cfg)?;
    let eval_size = if cfg.eval_size == 0 {
        cfg.view_size
    } else {
        cfg.eval_size
    };
    let seen = seen_targets(bag, &scene.info, &cfg.locations, eval_size)?;
    let lpips = lpips_from_env()?;
    let ecfg = engine_config(cfg);
    let opts = ecfg.render_options();
    let mut engine = Engine::new(ecfg, CpuBackend::new())?;
    feed_views(&mut engine, &scene)?;
    engine.initialise()?;
    let model_now = |e: &mut Engine<CpuBackend<f32>>| -> Result<Gaussians, FitError> {
        match e.model()? {
            Some(crate::recon::TrainedModel::Joint(g)) => Ok(g),
            _ => Err(FitError::Config(
                "the fit engine must hold one joint set".into(),
            )),
        }
    };
    let initial_gaussians = engine.num_gaussians();
    let mut eval_backend = CpuBackend::<f32>::new();
    // fixed training subset for the curve: evenly spread over all views
    let nc = cfg.curve_train_views.clamp(1, scene.views.len());
    let curve_views: Vec<TrainView> = (0..nc)
        .map(|k| scene.views[k * scene.views.len() / nc].clone())
        .collect();
    let model0 = model_now(&mut engine)?;
    let seen_initial = evaluate(
        &mut eval_backend,
        &model0,
        &opts,
        eval_targets(&seen),
        lpips.as_ref(),
        true,
    )?;
    let mut curve = Vec::new();
    let mut seconds = 0.0;
    let mut sample =
        |model: &Gaussians, iteration: u64, seconds: f64| -> Result<CurvePoint, FitError> {
            let tp = evaluate(
                &mut eval_backend,
                model,
                &opts,
                view_targets(&curve_views),
                None,
                false,
            )?;
            let sp = evaluate(
                &mut eval_backend,
                model,
                &opts,
                eval_targets(&seen),
                None,
                false,
            )?;
            Ok(CurvePoint {
                iteration,
                seconds,
                train_psnr: tp.psnr,
                seen_psnr: sp.psnr,
            })
        };
    curve.push(sample(&model0, 0, 0.0)?);
    let total = cfg.iterations;
    let pb = if progress {
        crate::util::progress_bar(total, "fit")
    } else {
        indicatif::ProgressBar::hidden()
    };
    // training time excludes the curve's evaluations
    let mut t0 = Instant::now();
    engine.train_to(total, |engine, event| -> Result<(), FitError> {
        let rep = match event {
            StepEvent::Before { .. } => {
                t0 = Instant::now();
                return Ok(());
            }
            StepEvent::After(rep) => rep,
        };
        seconds += t0.elapsed().as_secs_f64();
        pb.inc(1);
        if rep.step % cfg.log_every.max(1) == 0 {
            pb.set_message(format!("loss {:.4} {} gaussians", rep.loss, rep.gaussians));
        }
        let at_sample = cfg.eval_every > 0 && rep.step % cfg.eval_every == 0;
        if at_sample || rep.step == total {
            curve.push(sample(&model_now(engine)?, rep.step, seconds)?);
        }
        Ok(())
    })?;
    pb.finish_and_clear();
    let model = &model_now(&mut engine)?;
    let seen_m = evaluate(
        &mut eval_backend,
        model,
        &opts,
        eval_targets(&seen),
        lpips.as_ref(),
        true,
    )?;
    let held = evaluate(
        &mut eval_backend,
        model,
        &opts,
        view_targets(&scene.held_out),
        lpips.as_ref(),
        true,
    )?;
    let train_m = evaluate(
        &mut eval_backend,
        model,
        &opts,
        view_targets(&curve_views),
        lpips.as_ref(),
        true,
    )?;
    Ok(FitReport {
        bag: bag.display().to_string(),
        locations: cfg.locations.clone(),
        depth_source: cfg.depth.name().to_string(),
        appearance: cfg.appearance,
        view_size: cfg.view_size,
        train_views: scene.views.len(),
        initial_gaussians,
        final_gaussians: model.len(),
        iterations: engine.steps(),
        train_seconds: seconds,
        curve,
        seen_initial,
        seen: seen_m,
        held_out: held,
        train: train_m,
    })
}

impl FitReport {
    /// A plain-text table of the curve and the final metrics.
    pub fn to_table(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "bag {}  locations {:?}  depth {}  appearance {:?}  {} views at {} px",
            self.bag,
            self.locations,
            self.depth_source,
            self.appearance,
            self.train_views,
            self.view_size
        );
        let _ = writeln!(
            s,
            "gaussians {} -> {}  iterations {}  train time {:.1} s",
            self.initial_gaussians, self.final_gaussians, self.iterations, self.train_seconds
        );
        let _ = writeln!(
            s,
            "\n{:>9} {:>9} {:>11} {:>10}",
            "iteration", "seconds", "train PSNR", "seen PSNR"
        );
        for c in &self.curve {
            let _ = writeln!(
                s,
                "{:>9} {:>9.1} {:>11.2} {:>10.2}",
                c.iteration, c.seconds, c.train_psnr, c.seen_psnr
            );
        }
        let _ = writeln!(
            s,
            "\n{:<14} {:>5} {:>8} {:>7} {:>7}",
            "set", "views", "PSNR", "SSIM", "LPIPS"
        );
        for (name, m) in [
            ("seen (init)", &self.seen_initial),
            ("seen", &self.seen),
            ("held-out", &self.held_out),
            ("train subset", &self.train),
        ] {
            let lp = m.lpips.map_or("-".to_string(), |v| format!("{v:.4}"));
            let _ = writeln!(
                s,
                "{:<14} {:>5} {:>8.2} {:>7.4} {:>7}",
                name, m.views, m.psnr, m.ssim, lp
            );
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Pose;
    use crate::util::Rng;

    #[test]
    fn init_frames_spread_from_first_to_last() {
        assert_eq!(init_frame_indices(3, 10), vec![0, 4, 9]);
        assert_eq!(init_frame_indices(1, 10), vec![0]);
        assert_eq!(init_frame_indices(20, 4), vec![0, 1, 2, 3]);
    }

    #[test]
    fn box_resample_preserves_constant_and_mean() {
        let mut img = ImageF32::new(10, 6, 1);
        for (i, v) in img.data.iter_mut().enumerate() {
            *v = (i % 7) as f32;
        }
        let small = img.resample_box(4, 3);
        let mean = |i: &ImageF32| i.data.iter().sum::<f32>() / i.data.len() as f32;
        assert!((mean(&small) - mean(&img)).abs() < 1e-4);
        let flat = ImageF32::from_vec(5, 5, 1, vec![0.25; 25]).unwrap();
        assert!(flat
            .resample_box(3, 3)
            .data
            .iter()
            .all(|v| (v - 0.25).abs() < 1e-6));
        let p = Pinhole::from_fov(128, 128, 90.0);
        let q = scale_intrinsics(&p, 48, 48);
        assert!((q.hfov_deg() - 90.0).abs() < 1e-9 && (q.cx - 24.0).abs() < 1e-12);
    }

    /// `evaluate` renders each target once and averages PSNR / SSIM / LPIPS; a target that
    /// is the model's own render scores perfectly.
    #[test]
    fn evaluate_scores_own_render_perfectly() {
        use crate::splat::Gaussian;
        let mut model = Gaussians::new(Appearance::Lite, false);
        model.push(&Gaussian::isotropic(
            [3.0, 0.0, 0.0],
            0.5,
            2.0,
            &[0.8, 0.3, 0.2],
        ));
        let cam = PinholeCamera {
            intrinsics: Pinhole::from_fov(32, 32, 60.0),
            pose: Pose::default(),
        };
        let opts = RenderOptions::default();
        let mut b = CpuBackend::<f32>::new();
        let own = b.forward(&model, &cam, 0.5, &opts).unwrap().color_image();
        let grey = ImageF32::from_vec(32, 32, 3, vec![0.5; 32 * 32 * 3]).unwrap();
        let lp = Lpips::from_bytes(&crate::eval::lpips::random_weights_safetensors(
            &mut Rng::new(3),
        ))
        .unwrap();
        let targets = [(&cam, 0.5f32, &own), (&cam, 0.5f32, &grey)];
        let m = evaluate(
            &mut b,
            &model,
            &opts,
            targets.iter().map(|(c, t, i)| (*c, *t, *i)),
            Some(&lp),
            true,
        )
        .unwrap();
        assert_eq!(m.views, 2);
        let grey_psnr = metrics::psnr(&own, &grey).unwrap();
        // the own render's PSNR is capped by the metric; the mean must exceed the grey one
        assert!(m.psnr > grey_psnr + 10.0, "{} vs {grey_psnr}", m.psnr);
        let own_ssim = 1.0;
        let grey_ssim = metrics::ssim(&own, &grey).unwrap();
        assert!((m.ssim - 0.5 * (own_ssim + grey_ssim)).abs() < 1e-5);
        let grey_lp = lp.distance(&own, &grey).unwrap();
        let mean_lp = m.lpips.unwrap();
        assert!(
            (mean_lp - 0.5 * grey_lp).abs() < 1e-6,
            "{mean_lp} vs {grey_lp}"
        );
    }

    #[test]
    fn view_indices_are_even() {
        assert_eq!(view_indices(20), (0..20).map(|k| 6 * k).collect::<Vec<_>>());
        assert_eq!(view_indices(500).len(), 120);
    }
}

//! Owns fitting the real views of scene-bag camera locations with the SpacetimeGS
//! backbone (the reconstruction engine, `recon`, in its joint layout on real views only)
//! and measuring that it learns: ERP → 120 perspective training views per frame
//! (`geometry::view_set` + `erp_to_pinhole`), initial Gaussians from depth-unprojected
//! points, the training loop with a PSNR-vs-iterations curve, and evaluation on the bag's
//! "seen" evaluation views and on held-out training-style views.
//!
//! Depth for initialisation ([`DepthChoice`], the protocol's one choice):
//! - `ground-sphere` (training path): a geometric prior needing no ground truth.
//!   Rays going down hit the flat ground plane z = z_cam − camera height (the height is
//!   in `/scene/info`); every other ray, and ground hits beyond the sphere, end on a
//!   sphere of radius `far_m` around the camera. Optical depth of a pixel whose optical ray
//!   is r = ((x−cx)/fx, (y−cy)/fy, 1), world direction d = R·r: ground z = h / (−d_z),
//!   sphere z = R / ‖d‖. (The stereo/ground-prior `DepthProvider` of the method branch is
//!   the intended replacement once merged.)
//! - `stereo` (default, training path): the cross-location spherical plane-sweep stereo with ground prior
//!   (`depth::SphericalSweepStereo`, default parameters) on every camera of the frame set,
//!   keeping the fitted locations' range maps; unmatched pixels and ranges past the far
//!   sphere fall back to the ground-sphere prior. Measured (intersection, location 0, 20
//!   views at 48 px, 300 steps): seen-view PSNR at initialisation 17.8 dB (ground-sphere
//!   12.7, upper-bound 13.1), after training 31.53 dB (ground-sphere 31.19, upper-bound
//!   31.50) — seen views share the camera centre, so depth matters little there.
//! - `upper-bound`: the bag's `/gt` depth, read through `bag::ground_truth` — an upper
//!   bound only; every report names the depth source it used.
//!
//! With several locations (`FitConfig::locations`) all their real views go into one
//! engine; each location's prior uses its own far sphere, which disagree away from the
//! cameras (plain joint fitting, not the Stitch4D method).
//!
//! Ground-truth evaluation images are read only through `bag::ground_truth::EvalViewReader`
//! into [`EvalTarget`], a type the engine does not accept.

use crate::bag::ground_truth::{EvalViewReader, GroundTruthReader};
use crate::bag::BagError;
use crate::eval::lpips::{Lpips, LpipsError};
use crate::geometry::{
    erp_range_to_pinhole_z, erp_to_pinhole, view_set, Pinhole, PinholeCamera, Pose, ViewSetParams,
    ViewSpec,
};
use crate::img::ImageF32;
use crate::method::TrainView;
use crate::metrics::{self, MetricError};
use crate::msgs::stitch4d::{SceneInfo, CONDITION_SEEN};
use crate::recon::{
    Engine, EngineConfig, FrameInput, LocatedPoints, Observation, ReconError, StepEvent,
};
use crate::splat::{Appearance, Backend, CpuBackend, Gaussians, RenderOptions, SplatError};
use crate::train::init::{unproject, InitError, InitFrame, TimedPoint};
use crate::train::resident::ResidentStep;
use crate::training_reader::TrainingReader;
use glam::{DQuat, DVec3};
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
    /// Occurs when the bag holds no frame of the requested locations.
    #[error("the bag has no frames for locations {0:?}")]
    NoFrames(Vec<usize>),
    /// Occurs when the upper-bound (/gt) or stereo depth lacks a map for a frame.
    #[error("{source_name} depth: no range map for camera {camera} at frame {frame}")]
    MissingDepth {
        source_name: &'static str,
        camera: usize,
        frame: usize,
    },
    /// Occurs when the stereo depth provider rejects its input.
    #[error(transparent)]
    Depth(#[from] crate::depth::DepthError),
    /// Occurs when an evaluation view message is malformed.
    #[error("evaluation view {index}: {detail}")]
    EvalView { index: usize, detail: String },
    #[error(transparent)]
    Recon(#[from] ReconError),
    #[error(transparent)]
    Init(#[from] InitError),
    #[error(transparent)]
    Render(#[from] SplatError),
    #[error(transparent)]
    Metric(#[from] MetricError),
    #[error(transparent)]
    Lpips(#[from] LpipsError),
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
    /// Pixel stride of the initial points' unprojection (the engine's `init.max_points`,
    /// `later_frames_keep`, `init_opacity` select and build them).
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

/// One location's panorama at one frame (ERP in [0, 1]).
#[derive(Clone, Debug)]
pub struct LocationFrame {
    pub location: usize,
    pub frame_index: usize,
    /// Normalised time frame / (frames − 1) (0.5 for a single frame).
    pub time: f32,
    pub pose: Pose,
    pub rgb: ImageF32,
}

/// The training-side data of the fitted locations.
#[derive(Clone, Debug)]
pub struct SceneViews {
    pub info: SceneInfo,
    pub frames: Vec<LocationFrame>,
    /// The view specs in use (a subset of the 120).
    pub specs: Vec<ViewSpec>,
    /// Training views, frame-major then spec order.
    pub views: Vec<TrainView>,
    /// Held-out training-style views (same panoramas, turned view set; never trained on).
    pub held_out: Vec<TrainView>,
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

/// Reads the bag's training topics and cuts the views of `cfg.locations`.
pub fn load_views(bag: &Path, cfg: &FitConfig) -> Result<SceneViews, FitError> {
    if cfg.view_size < 8 || cfg.view_size > 1024 {
        return Err(FitError::Config(format!(
            "view_size {} must be in 8..=1024",
            cfg.view_size
        )));
    }
    let reader = TrainingReader::open(bag)?;
    let info = reader.info().clone();
    check_locations(&info, &cfg.locations)?;
    let mut raw = Vec::new();
    for set in reader {
        let set = set?;
        for cf in set.cameras {
            if cfg.locations.contains(&cf.camera) {
                raw.push((cf.camera, set.frame_index, cf.pose, cf.rgb));
            }
        }
    }
    if raw.is_empty() {
        return Err(FitError::NoFrames(cfg.locations.clone()));
    }
    let n_frames = raw.iter().map(|r| r.1 + 1).max().unwrap_or(1);
    let frames: Vec<LocationFrame> = raw
        .into_iter()
        .map(|(location, frame_index, pose, rgb)| LocationFrame {
            location,
            frame_index,
            time: frame_time(frame_index, n_frames),
            pose,
            rgb,
        })
        .collect();
    let params = ViewSetParams {
        size: cfg.view_size,
        ..Default::default()
    };
    let all = view_set(&params);
    let specs: Vec<ViewSpec> = view_indices(cfg.views).iter().map(|&i| all[i]).collect();
    let cut = |f: &LocationFrame, rot: DQuat, spec: &ViewSpec| TrainView {
        camera: PinholeCamera {
            intrinsics: spec.intrinsics,
            pose: Pose::new(f.pose.rotation * rot, f.pose.translation),
        },
        time: f.time,
        image: std::sync::Arc::new(erp_to_pinhole(&f.rgb, rot, &spec.intrinsics, false)),
        weight_map: None,
        view_weight: 1.0,
        synthetic: false,
    };
    let views: Vec<TrainView> = frames
        .iter()
        .flat_map(|f| specs.iter().map(move |s| (f, s)))
        .map(|(f, s)| cut(f, s.rotation, s))
        .collect();
    // held-out: centre views of the turned set, spread over directions and frames
    let yaw = DQuat::from_rotation_z(HELD_OUT_YAW_DEG.to_radians());
    let centres: Vec<&ViewSpec> = all
        .iter()
        .filter(|s| s.kind == crate::geometry::ViewKind::Centre)
        .collect();
    let mut held_out = Vec::new();
    for &loc in &cfg.locations {
        let lf: Vec<&LocationFrame> = frames.iter().filter(|f| f.location == loc).collect();
        if lf.is_empty() {
            return Err(FitError::NoFrames(vec![loc]));
        }
        for k in 0..cfg.held_out {
            let s = centres[(k * 7) % centres.len()];
            let f = lf[(k * 3) % lf.len()];
            held_out.push(cut(f, yaw * s.rotation, s));
        }
    }
    Ok(SceneViews {
        info,
        frames,
        specs,
        views,
        held_out,
    })
}

/// Optical-z depth of the ground-sphere prior for a pinhole camera (module docs).
pub fn ground_sphere_depth(camera: &PinholeCamera, height: f64, far_m: f64) -> ImageF32 {
    let intr = &camera.intrinsics;
    let rot = camera.rot_world_optical();
    let mut out = ImageF32::new(intr.width, intr.height, 1);
    for y in 0..intr.height {
        for x in 0..intr.width {
            let r = intr.ray(x as f64 + 0.5, y as f64 + 0.5);
            let d: DVec3 = rot * r;
            let sphere = far_m / d.length();
            let z = if d.z < -1e-6 && height > 0.0 {
                (height / -d.z).min(sphere)
            } else {
                sphere
            };
            out.data[y * intr.width + x] = z as f32;
        }
    }
    out
}

/// The initial points: unprojected from `cfg.init_frames` frames of every location (all
/// selected views), with depth from `cfg.depth`, as (location, frame index, points).
pub fn initial_points(
    bag: &Path,
    scene: &SceneViews,
    cfg: &FitConfig,
) -> Result<Vec<(usize, usize, Vec<TimedPoint>)>, FitError> {
    let n_frames = scene
        .frames
        .iter()
        .map(|f| f.frame_index + 1)
        .max()
        .unwrap_or(1);
    let k = cfg.init_frames.clamp(1, n_frames);
    let chosen: Vec<usize> = (0..k)
        .map(|i| {
            if k == 1 {
                0
            } else {
                i * (n_frames - 1) / (k - 1)
            }
        })
        .collect();
    let gt = match cfg.depth {
        DepthChoice::UpperBound => {
            let mut maps = Vec::new();
            for g in GroundTruthReader::open(bag)? {
                let g = g?;
                if chosen.contains(&g.frame_index) && cfg.locations.contains(&g.camera) {
                    if let Some(d) = g.depth {
                        maps.push((g.camera, g.frame_index, d));
                    }
                }
            }
            maps
        }
        DepthChoice::Stereo => stereo_ranges(bag, &scene.info, &chosen, &cfg.locations)?,
        DepthChoice::GroundSphere => Vec::new(),
        DepthChoice::Mono => {
            return Err(FitError::Config(
                "depth mono is the protocol's (stitch4d eval --depth mono); the fitting \
                 benchmark takes ground-sphere, stereo or upper-bound"
                    .into(),
            ))
        }
    };
    let height = scene.info.camera_height_m;
    let mut depths = Vec::new();
    let mut picks = Vec::new();
    let per_frame = scene.specs.len();
    for (fi, f) in scene.frames.iter().enumerate() {
        if !chosen.contains(&f.frame_index) {
            continue;
        }
        let range = match cfg.depth {
            DepthChoice::UpperBound | DepthChoice::Stereo | DepthChoice::Mono => Some(
                gt.iter()
                    .find(|g| g.0 == f.location && g.1 == f.frame_index)
                    .map(|g| &g.2)
                    .ok_or(FitError::MissingDepth {
                        source_name: cfg.depth.name(),
                        camera: f.location,
                        frame: f.frame_index,
                    })?,
            ),
            DepthChoice::GroundSphere => None,
        };
        for (si, spec) in scene.specs.iter().enumerate() {
            let vi = fi * per_frame + si;
            let cam = &scene.views[vi].camera;
            let depth = match range {
                Some(r) => {
                    let mut z = erp_range_to_pinhole_z(r, spec.rotation, &spec.intrinsics);
                    // sky (no range) and anything past the far sphere end on the sphere
                    let prior = ground_sphere_depth(cam, height, cfg.far_m);
                    for (d, p) in z.data.iter_mut().zip(&prior.data) {
                        if !d.is_finite() || *d <= 0.0 || *d > *p {
                            *d = *p;
                        }
                    }
                    z
                }
                None => ground_sphere_depth(cam, height, cfg.far_m),
            };
            depths.push(depth);
            picks.push((fi, vi));
        }
    }
    let mut init = cfg.engine.init.clone();
    init.pixel_stride = cfg.init_stride;
    init.max_depth = init.max_depth.max(cfg.far_m as f32 * 2.0);
    let mut out: Vec<(usize, usize, Vec<TimedPoint>)> = Vec::new();
    for (&(fi, vi), d) in picks.iter().zip(&depths) {
        let f = &scene.frames[fi];
        let frame = InitFrame {
            camera: &scene.views[vi].camera,
            time: scene.views[vi].time,
            image: &scene.views[vi].image,
            depth: d,
            mask: None,
        };
        let pts = unproject(std::slice::from_ref(&frame), &init)?;
        match out.last_mut() {
            Some(last) if last.0 == f.location && last.1 == f.frame_index => last.2.extend(pts),
            _ => out.push((f.location, f.frame_index, pts)),
        }
    }
    Ok(out)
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

/// Feeds the scene's views and initial points to `engine`, frame by frame (each frame
/// with the views of all fitted locations).
pub fn feed_scene<B: Backend<f32> + ResidentStep>(
    engine: &mut Engine<B>,
    scene: &SceneViews,
    points: Vec<(usize, usize, Vec<TimedPoint>)>,
) -> Result<(), FitError> {
    let per_frame = scene.specs.len();
    let mut ids: Vec<usize> = scene.frames.iter().map(|f| f.frame_index).collect();
    ids.sort_unstable();
    ids.dedup();
    let mut points = points;
    for id in ids {
        let mut observations = Vec::new();
        let mut time = 0.5;
        for (fi, f) in scene.frames.iter().enumerate() {
            if f.frame_index != id {
                continue;
            }
            time = f.time;
            for v in &scene.views[fi * per_frame..(fi + 1) * per_frame] {
                observations.push(Observation {
                    camera: v.camera,
                    image: v.image.clone(),
                    confidence: v.weight_map.clone(),
                    beta: v.view_weight,
                    location: f.location,
                    synthetic: v.synthetic,
                });
            }
        }
        let (mine, rest): (Vec<_>, Vec<_>) = points.into_iter().partition(|p| p.1 == id);
        points = rest;
        engine.add_frame(FrameInput {
            id: id as u64,
            time,
            observations,
            points: mine
                .into_iter()
                .map(|(location, _, points)| LocatedPoints { location, points })
                .collect(),
        })?;
    }
    Ok(())
}

/// ERP range maps `(camera, frame, range)` of `locations` at `frames` from
/// `SphericalSweepStereo` run on all cameras of each frame set (training topics only).
fn stereo_ranges(
    bag: &Path,
    info: &SceneInfo,
    frames: &[usize],
    locations: &[usize],
) -> Result<Vec<(usize, usize, ImageF32)>, FitError> {
    use crate::depth::{DepthCamera, DepthInputs, DepthProvider, SphericalSweepStereo};
    let provider = SphericalSweepStereo::new(Default::default());
    let mut out = Vec::new();
    for set in TrainingReader::open(bag)? {
        let set = set?;
        if !frames.contains(&set.frame_index) {
            continue;
        }
        let inputs = DepthInputs {
            frame_index: None,
            earlier: Vec::new(),
            cameras: set
                .cameras
                .iter()
                .map(|c| DepthCamera {
                    pose: c.pose,
                    image: c.rgb.clone(),
                    dynamic_mask: None,
                    height_above_ground: (info.camera_height_m > 0.0)
                        .then_some(info.camera_height_m),
                })
                .collect(),
        };
        let maps = provider.estimate(&inputs)?;
        for (c, m) in set.cameras.iter().zip(maps) {
            if locations.contains(&c.camera) {
                out.push((c.camera, set.frame_index, m));
            }
        }
    }
    Ok(out)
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
    let points = initial_points(bag, &scene, cfg)?;
    let ecfg = engine_config(cfg);
    let opts = ecfg.render_options();
    let mut engine = Engine::new(ecfg, CpuBackend::new())?;
    feed_scene(&mut engine, &scene, points)?;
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
    fn ground_sphere_depth_hits_the_ground_and_the_sphere() {
        // camera 2 m up looking straight down: centre pixel hits the ground at z = 2
        let down = PinholeCamera {
            intrinsics: Pinhole::from_fov(9, 9, 60.0),
            pose: Pose::look_along(DVec3::new(0.0, 0.0, 2.0), DVec3::new(0.0, 0.0, -1.0)),
        };
        let d = ground_sphere_depth(&down, 2.0, 30.0);
        assert!((d.get(4, 4, 0) - 2.0).abs() < 1e-4, "{}", d.get(4, 4, 0));
        // looking up: every pixel on the far sphere, optical z = R·cos(angle) ≤ R
        let up = PinholeCamera {
            pose: Pose::look_along(DVec3::ZERO, DVec3::Z),
            ..down
        };
        let d = ground_sphere_depth(&up, 2.0, 30.0);
        assert!((d.get(4, 4, 0) - 30.0).abs() < 1e-3);
        assert!(d.get(0, 0, 0) < 30.0 && d.get(0, 0, 0) > 20.0);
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

//! Owns the U-S4D evaluation protocol run from scene bags: the settings (`full`: train on
//! every frame; `temporal`: every 4th frame held out, frames with index % 4 == 3, so 3 and
//! 7 of 10, evaluated on those), the conditions (`trajectory`: the `/eval/views` virtual
//! viewpoints between cameras; `seen`: the views at the camera locations), training every
//! compared method (`method`) per scene and setting, and scoring PSNR / SSIM / LPIPS.
//!
//! **Separation of ground truth.** Training input comes from `method::read_scene`
//! (training topics only). This module is the only place that opens `/eval/views`
//! (`EvalViewReader`) and `/gt/*` (`GroundTruthReader`): the former for scoring renders,
//! the latter for the depth diagnostics (AbsRel, δ<1.25 of the provider's depth; IoU of the
//! estimated dynamic masks) and — only with `--depth upper-bound` — as the depth that
//! feeds training, in which case every report says so.
//!
//! Evaluation frames: `temporal` scores the held-out frames; `full` scores every
//! `full_eval_stride`-th frame (1 = all frames; profiles may thin it for CPU budgets, and
//! the report records the stride).

use super::lpips::Lpips;
use crate::bag::ground_truth::{EvalViewReader, GroundTruthReader};
use crate::bridge::{check_disjoint, DEFAULT_EVAL_EPS};
use crate::depth::{
    depth_errors, DepthError, DepthInputs, DepthMap, DepthProvider, GroundTruthDepth,
    SphericalSweepStereo,
};
use crate::geometry::{Pinhole, PinholeCamera};
use crate::img::ImageF32;
use crate::ingest::mask_iou;
use crate::method::{
    build_training_set, read_scene, train_method_with, MethodConfig, MethodError, MethodKind,
    PerLocationRender, TrainStats, TrainedModel, TrainingSet,
};
use crate::metrics;

/// Report name of the per-location sets rendered nearest-set-only (a reference row next to
/// the `per-location` baseline, which renders their union).
pub const PER_LOCATION_NEAREST: &str = "per-location-nearest";
use crate::msgs::convert::image_to_rgb;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Errors of the protocol. Wrapped errors are boxed to keep `Result`s small.
#[derive(Debug, thiserror::Error)]
pub enum ProtocolError {
    #[error(transparent)]
    Method(Box<MethodError>),
    #[error("bag {path}: {source}")]
    Bag {
        path: String,
        #[source]
        source: Box<crate::bag::BagError>,
    },
    #[error("bag {path}: evaluation view {index}: {detail}")]
    BadView {
        path: String,
        index: usize,
        detail: String,
    },
    #[error("bag {path}: {detail}")]
    Missing { path: String, detail: String },
    /// Occurs when an evaluation view names a frame the scene does not have.
    #[error("evaluation view of frame {frame} but the scene has {frames} frames")]
    UnknownFrame { frame: usize, frames: usize },
    /// Occurs when a planned bridge lies within ε of a trajectory evaluation viewpoint
    /// (the protocol's trajectory views must be disjoint from input and bridge poses).
    #[error(
        "bag {path}: {source}; the protocol needs bridges disjoint from the evaluation \
         viewpoints: change bridges_per_segment or bridge_offset_m"
    )]
    BridgeNearEval {
        path: String,
        #[source]
        source: Box<crate::bridge::BridgeError>,
    },
    #[error(transparent)]
    Metric(Box<metrics::MetricError>),
    #[error(transparent)]
    Lpips(Box<super::lpips::LpipsError>),
    #[error("cannot write {path}: {detail}")]
    Write { path: String, detail: String },
}

impl From<crate::recon::ReconError> for ProtocolError {
    fn from(e: crate::recon::ReconError) -> Self {
        ProtocolError::Method(Box::new(MethodError::from(e)))
    }
}

impl From<MethodError> for ProtocolError {
    fn from(e: MethodError) -> Self {
        ProtocolError::Method(Box::new(e))
    }
}

impl From<metrics::MetricError> for ProtocolError {
    fn from(e: metrics::MetricError) -> Self {
        ProtocolError::Metric(Box::new(e))
    }
}

impl From<super::lpips::LpipsError> for ProtocolError {
    fn from(e: super::lpips::LpipsError) -> Self {
        ProtocolError::Lpips(Box::new(e))
    }
}

/// Train/test split of the protocol.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Setting {
    /// Train on all frames ("full reconstruction").
    Full,
    /// Hold out every 4th frame (index % 4 == 3), evaluate on those.
    Temporal,
}

impl Setting {
    pub const ALL: [Setting; 2] = [Setting::Full, Setting::Temporal];
    pub fn name(self) -> &'static str {
        match self {
            Setting::Full => "full",
            Setting::Temporal => "temporal",
        }
    }
}

/// Evaluation condition.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Condition {
    Trajectory,
    Seen,
}

impl Condition {
    pub const ALL: [Condition; 2] = [Condition::Trajectory, Condition::Seen];
    pub fn name(self) -> &'static str {
        match self {
            Condition::Trajectory => "trajectory",
            Condition::Seen => "seen",
        }
    }

    /// Key of the cell scoring only the ground-truth dynamic pixels of this condition's
    /// views (`eval::regions`), next to [`Self::name`]'s cell in a report's cells.
    pub fn dynamic_name(self) -> &'static str {
        match self {
            Condition::Trajectory => "trajectory-dynamic",
            Condition::Seen => "seen-dynamic",
        }
    }
}

/// Whether `frame` is held out by the temporal setting (U-S4D: every 4th frame, the test
/// frames 3 and 7 of 10).
pub fn held_out(frame: usize) -> bool {
    frame % 4 == 3
}

/// (training frames, evaluation frames) of `setting` for a bag of `n` frames; `full`
/// evaluates every `full_stride`-th frame.
pub fn split(n: usize, setting: Setting, full_stride: usize) -> (Vec<usize>, Vec<usize>) {
    match setting {
        Setting::Full => (
            (0..n).collect(),
            (0..n).step_by(full_stride.max(1)).collect(),
        ),
        Setting::Temporal => (
            (0..n).filter(|&f| !held_out(f)).collect(),
            (0..n).filter(|&f| held_out(f)).collect(),
        ),
    }
}

/// Which depth feeds training: one choice for every command that trains (`eval`,
/// `train`, `bench-learn`); a command that cannot use one says so by name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum DepthChoice {
    /// Cross-location spherical sweep stereo + ground prior (the default; the protocol's
    /// "estimated depth").
    Stereo,
    /// The bag's simulator depth (`/gt`): an upper bound, never a headline result (also
    /// spelled `gt-upper-bound`).
    #[serde(alias = "gt-upper-bound")]
    #[cfg_attr(feature = "clap", value(alias = "gt-upper-bound"))]
    UpperBound,
    /// A monocular ONNX model (`--mono-model`), each cube face aligned by the stereo depth
    /// (`eval` only).
    Mono,
    /// Ground plane from the known camera height + far sphere, no matching (`train` and
    /// `bench-learn` only: the fitting benchmark's initialisation).
    GroundSphere,
}

impl DepthChoice {
    /// The name used in reports and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            DepthChoice::Stereo => "stereo",
            DepthChoice::UpperBound => "upper-bound",
            DepthChoice::Mono => "mono",
            DepthChoice::GroundSphere => "ground-sphere",
        }
    }
}

/// One evaluation view from `/eval/views`.
#[derive(Clone, Debug)]
pub struct EvalSample {
    pub condition: Condition,
    pub frame: usize,
    pub viewpoint: usize,
    pub segment: usize,
    pub heading: usize,
    pub offset_m: f64,
    pub camera: PinholeCamera,
    pub image: ImageF32,
    /// Ground-truth dynamic mask of the view (1 channel in {0, 1}) when the bag has
    /// `/gt/eval/dynamic_mask`; scores the dynamic regions.
    pub dynamic_mask: Option<ImageF32>,
}

/// Reads all evaluation views of a bag (evaluation only), with their dynamic masks where
/// the bag has them.
pub fn read_eval_views(path: &Path) -> Result<Vec<EvalSample>, ProtocolError> {
    let ps = path.display().to_string();
    let reader = EvalViewReader::open(path).map_err(|source| ProtocolError::Bag {
        path: ps.clone(),
        source: Box::new(source),
    })?;
    let mut out = Vec::new();
    let max_views = crate::limits::get().max_eval_views;
    for (index, m) in reader.enumerate() {
        if index as u64 >= max_views {
            return Err(ProtocolError::BadView {
                path: ps.clone(),
                index,
                detail: format!(
                    "more than {max_views} evaluation views ({})",
                    crate::limits::RAISE_HINT
                ),
            });
        }
        let ev = m.map_err(|source| ProtocolError::Bag {
            path: ps.clone(),
            source: Box::new(source),
        })?;
        let bad = |detail: String| ProtocolError::BadView {
            path: ps.clone(),
            index,
            detail,
        };
        let condition = match ev.condition.as_str() {
            crate::msgs::stitch4d::CONDITION_TRAJECTORY => Condition::Trajectory,
            crate::msgs::stitch4d::CONDITION_SEEN => Condition::Seen,
            c => return Err(bad(format!("unknown condition {c:?}"))),
        };
        let image = image_to_rgb(&ev.image).map_err(|e| bad(e.to_string()))?;
        let (w, h) = (
            ev.camera_info.width as usize,
            ev.camera_info.height as usize,
        );
        if image.width != w || image.height != h {
            return Err(bad(format!(
                "image {}x{} but camera_info {w}x{h}",
                image.width, image.height
            )));
        }
        let pose = ev.pose.to_pose().map_err(|e| bad(e.to_string()))?;
        out.push(EvalSample {
            condition,
            frame: ev.frame as usize,
            viewpoint: ev.viewpoint as usize,
            segment: ev.segment as usize,
            heading: ev.heading as usize,
            offset_m: ev.offset_m,
            camera: PinholeCamera {
                intrinsics: Pinhole::from_k_ros(w, h, &ev.camera_info.k),
                pose,
            },
            image,
            dynamic_mask: None,
        });
    }
    attach_eval_masks(path, &mut out)?;
    Ok(out)
}

/// Gives each view of `views` (in `/eval/views` order) its mask from
/// `/gt/eval/dynamic_mask`; a mask naming no view, of another size, or a second mask for
/// one view is an error naming it.
fn attach_eval_masks(path: &Path, views: &mut [EvalSample]) -> Result<(), ProtocolError> {
    let ps = path.display().to_string();
    let bag_err = |source| ProtocolError::Bag {
        path: ps.clone(),
        source: Box::new(source),
    };
    for m in crate::bag::ground_truth::EvalMaskReader::open(path).map_err(bag_err)? {
        let m = m.map_err(bag_err)?;
        let bad = |detail: String| ProtocolError::BadView {
            path: ps.clone(),
            index: m.view,
            detail,
        };
        let n = views.len();
        let v = views
            .get_mut(m.view)
            .ok_or_else(|| bad(format!("a dynamic mask for view {} of {n}", m.view)))?;
        if (m.mask.width, m.mask.height) != (v.image.width, v.image.height) {
            return Err(bad(format!(
                "dynamic mask {}x{} but the view is {}x{}",
                m.mask.width, m.mask.height, v.image.width, v.image.height
            )));
        }
        if v.dynamic_mask.is_some() {
            return Err(bad("a second dynamic mask for the view".into()));
        }
        v.dynamic_mask = Some(m.mask);
    }
    Ok(())
}

/// Ground truth of a bag keyed by (frame, camera): range maps and dynamic masks.
pub(crate) struct GroundTruth {
    depth: BTreeMap<(usize, usize), ImageF32>,
    masks: BTreeMap<(usize, usize), ImageF32>,
}

pub(crate) fn read_ground_truth(path: &Path) -> Result<GroundTruth, ProtocolError> {
    let ps = path.display().to_string();
    let reader = GroundTruthReader::open(path).map_err(|source| ProtocolError::Bag {
        path: ps.clone(),
        source: Box::new(source),
    })?;
    let mut gt = GroundTruth {
        depth: BTreeMap::new(),
        masks: BTreeMap::new(),
    };
    for f in reader {
        let f = f.map_err(|source| ProtocolError::Bag {
            path: ps.clone(),
            source: Box::new(source),
        })?;
        if let Some(d) = f.depth {
            gt.depth.insert((f.frame_index, f.camera), d);
        }
        if let Some(m) = f.dynamic_mask {
            gt.masks.insert((f.frame_index, f.camera), m);
        }
    }
    Ok(gt)
}

/// The ground-truth depth upper bound as a per-frame provider (built here only).
pub(crate) struct GtFrameDepth<'a> {
    pub(crate) gt: &'a GroundTruth,
}

impl DepthProvider for GtFrameDepth<'_> {
    fn name(&self) -> String {
        "ground-truth depth (UPPER BOUND, not the protocol's estimated depth)".into()
    }
    /// The maps of the set's frame (`DepthInputs::frame_index`), one per camera.
    fn estimate_with_confidence(&self, inputs: &DepthInputs) -> Result<Vec<DepthMap>, DepthError> {
        let f = inputs.frame_index.ok_or_else(|| {
            DepthError::BadInput("the ground-truth upper bound needs the set's frame index".into())
        })?;
        let maps: Option<Vec<ImageF32>> = (0..inputs.cameras.len())
            .map(|c| self.gt.depth.get(&(f, c)).cloned())
            .collect();
        let maps = maps
            .ok_or_else(|| DepthError::BadInput(format!("bag has no /gt depth for frame {f}")))?;
        GroundTruthDepth::new(maps, 1000.0).estimate_with_confidence(inputs)
    }
}

/// Protocol settings.
#[derive(Clone, Debug, Serialize)]
pub struct ProtocolConfig {
    pub methods: Vec<MethodKind>,
    pub settings: Vec<Setting>,
    pub method: MethodConfig,
    pub depth: DepthChoice,
    /// LPIPS-Alex weights; `None`: LPIPS is reported as null.
    pub lpips_weights: Option<PathBuf>,
    /// Full setting: score every n-th frame.
    pub full_eval_stride: usize,
    /// Evaluation views per contact sheet (0: no sheets).
    pub sheet_views: usize,
    /// Range cap of the depth diagnostics (metres).
    pub depth_eval_max_range: f32,
    /// Profile name, for the report.
    pub profile: String,
    /// Rasterizer backends for training and evaluation renders (`--backend`; not part of
    /// report.json, which holds results only).
    #[serde(skip)]
    pub backends: crate::gpu::BackendFactory,
}

/// Mean metrics of one (method, setting, condition) cell.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct CellMetrics {
    pub psnr: f64,
    pub ssim: f64,
    /// `None` when no LPIPS weights were given.
    pub lpips: Option<f64>,
    /// Views scored.
    pub views: usize,
}

/// Depth and mask diagnostics of one setting's training set against ground truth.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Diagnostics {
    pub depth_abs_rel: f64,
    pub depth_delta1: f64,
    /// The same over the stereo's filled pixels only (confidence below the fill threshold
    /// of depth refinement, `MethodConfig::depth_refine`; absent when refinement is off).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub depth_filled: Option<DepthScore>,
    /// Per depth-refinement round (`method::refine`) of each method with bridges: the fused
    /// depth's errors, overall and on the same filled pixels.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub refined_depth: Vec<RefinedDepthScore>,
    pub mask_iou: f64,
    /// Bridges at least ε from every trajectory evaluation viewpoint.
    pub bridges_disjoint_from_eval: bool,
    /// Smallest bridge-to-evaluation-viewpoint distance (metres; null without bridges).
    pub bridge_min_eval_distance_m: f64,
}

/// Mean AbsRel and δ<1.25 of a depth over the slots and cameras of a training set.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct DepthScore {
    pub abs_rel: f64,
    pub delta1: f64,
}

/// The depth of one refinement round, scored.
#[derive(Clone, Debug, Default, Serialize)]
pub struct RefinedDepthScore {
    pub method: String,
    pub round: usize,
    pub after_steps: u64,
    pub all: DepthScore,
    pub filled: DepthScore,
}

/// Mean errors of `depth` (`[slot][camera]`) against the ground truth, on every pixel or on
/// the pixels whose confidence in `region_of` (same layout) is below `filled_below`.
fn depth_score(
    depth: &[Vec<DepthMap>],
    region_of: &[Vec<DepthMap>],
    frames: &[usize],
    gt: &GroundTruth,
    max_range: f32,
    filled_below: Option<f32>,
) -> DepthScore {
    let (mut ar, mut d1, mut n) = (0.0, 0.0, 0usize);
    for (s, &f) in frames.iter().enumerate() {
        for (c, d) in depth.get(s).into_iter().flatten().enumerate() {
            let Some(g) = gt.depth.get(&(f, c)) else {
                continue;
            };
            let region = filled_below.map(|thr| {
                let mut r = region_of[s][c].confidence.clone();
                r.data
                    .iter_mut()
                    .for_each(|v| *v = f32::from(u8::from(*v < thr)));
                r
            });
            if let Ok(e) = depth_errors(&d.range, g, region.as_ref(), max_range) {
                ar += e.abs_rel;
                d1 += e.delta1;
                n += 1;
            }
        }
    }
    let mean = |v: f64| if n > 0 { v / n as f64 } else { f64::NAN };
    DepthScore {
        abs_rel: mean(ar),
        delta1: mean(d1),
    }
}

/// Seconds per stage of one setting.
#[derive(Clone, Debug, Default, Serialize)]
pub struct SettingTimings {
    pub build: crate::method::dataset::BuildTimings,
    pub build_s: f64,
    /// Per method: training seconds.
    pub train_s: BTreeMap<String, f64>,
    /// Per method: evaluation (render + metrics) seconds.
    pub eval_s: BTreeMap<String, f64>,
}

/// Everything measured for one scene.
#[derive(Clone, Debug, Default, Serialize)]
pub struct SceneReport {
    pub name: String,
    pub area: String,
    pub depth_provider: String,
    pub depth_upper_bound: bool,
    pub profile: String,
    pub pose_noise: f64,
    pub appearance: String,
    pub full_eval_stride: usize,
    /// The per-scene optimisation budget every method shares: optimiser steps (split
    /// evenly over the locations by `per-location`), views per step, and the Gaussian caps
    /// per location (joint models get L× them).
    pub steps_per_scene: u64,
    pub batch_size: usize,
    pub init_points_per_location: usize,
    pub max_gaussians_per_location: usize,
    /// `setting` → diagnostics.
    pub diagnostics: BTreeMap<String, Diagnostics>,
    /// `setting` → timings. Wall-clock measurements go to `timings.json`, not into
    /// `report.json`, so the same seed and profile give a byte-identical report.
    #[serde(skip)]
    pub timings: BTreeMap<String, SettingTimings>,
    #[serde(skip)]
    pub total_s: f64,
    /// `method` → `setting` → training statistics.
    pub train: BTreeMap<String, BTreeMap<String, TrainStats>>,
    /// `method` → `setting` → `condition` → metrics.
    pub metrics: BTreeMap<String, BTreeMap<String, BTreeMap<String, CellMetrics>>>,
    /// Paths of the contact sheets written, relative to the output directory.
    pub sheets: Vec<String>,
    /// How `per-location` rendered: "union" (the sets placed together; the baseline's
    /// definition) or "nearest" (full appearance, where a union of sets with separate
    /// decoders is undefined); null when it did not run.
    pub per_location_render: Option<String>,
    /// Set for a recording without `/eval/views` (a real camera network): what was scored
    /// instead ([`RECORDING_EVAL`]). Absent for scene bags with ground-truth views.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub evaluation_views: Option<String>,
    /// What the bag reader could not use or found damaged (a truncated or corrupt file,
    /// messages not used, by reason and count). Absent for a clean bag.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub input_warnings: Vec<String>,
}

/// What a recording without ground-truth views is scored on (the paper's real-world
/// evaluation does the same).
pub const RECORDING_EVAL: &str = concat!(
    "recording without /eval/views: temporal split only, seen views resampled from the ",
    "held-out frames' own panoramas at each camera (4 headings, 90° field of view, a quarter ",
    "of the panorama's width in pixels); trajectory views and the full setting need ground ",
    "truth and are not scored"
);

/// Seen views of a recording: for every frame in `frames` and every camera, 4 level
/// headings (the camera's own forward direction first, then counter-clockwise) resampled
/// from that frame's panorama, at a size matching the panorama's resolution (a 90° view
/// of a quarter of its width).
pub fn panorama_seen_views(
    scene: &crate::method::SceneFrames,
    frames: &[usize],
) -> Vec<EvalSample> {
    let mut out = Vec::new();
    for &f in frames {
        let Some(set) = scene.frames.get(f) else {
            continue;
        };
        for cam in &set.cameras {
            let size = (cam.rgb.width / 4).clamp(8, 256);
            let intr = Pinhole::from_fov(size, size, 90.0);
            let fwd = cam.pose.rotation * glam::DVec3::X;
            let flat = glam::DVec2::new(fwd.x, fwd.y);
            let flat = if flat.length() > 1e-6 {
                flat.normalize()
            } else {
                glam::DVec2::X
            };
            for heading in 0..4 {
                let a = std::f64::consts::FRAC_PI_2 * heading as f64;
                let d = flat * a.cos() + glam::DVec2::new(-flat.y, flat.x) * a.sin();
                let pose = crate::geometry::Pose::look_along(
                    cam.pose.translation,
                    glam::DVec3::new(d.x, d.y, 0.0),
                );
                // view body → panorama body
                let rot = (cam.pose.rotation.conjugate() * pose.rotation).normalize();
                let image = crate::geometry::erp_to_pinhole(&cam.rgb, rot, &intr, false);
                out.push(EvalSample {
                    condition: Condition::Seen,
                    frame: f,
                    viewpoint: cam.camera,
                    segment: cam.camera,
                    heading,
                    offset_m: 0.0,
                    camera: PinholeCamera {
                        intrinsics: intr,
                        pose,
                    },
                    image,
                    dynamic_mask: None,
                });
            }
        }
    }
    out
}

/// Contact-sheet rows: (render, ground truth) pairs.
pub type SheetRows = Vec<(ImageF32, ImageF32)>;

/// Metrics of one rendered evaluation view.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ViewMetrics {
    pub psnr: f64,
    pub ssim: f64,
    /// `None` when no LPIPS model was given.
    pub lpips: Option<f64>,
}

/// PSNR, SSIM and (with a model) LPIPS of `render` against `gt`.
pub fn view_metrics(
    render: &ImageF32,
    gt: &ImageF32,
    lpips: Option<&Lpips>,
) -> Result<ViewMetrics, ProtocolError> {
    view_metrics_given_ssim(render, gt, metrics::ssim(render, gt)?, lpips)
}

/// [`view_metrics`] of `render`, and with a ground-truth `mask` the metrics of its dynamic
/// region (`regions::dynamic_region_metrics`; `None` below its pixel minimum), from one
/// SSIM map for both.
pub fn view_and_region_metrics(
    render: &ImageF32,
    gt: &ImageF32,
    mask: Option<&ImageF32>,
    lpips: Option<&Lpips>,
) -> Result<(ViewMetrics, Option<ViewMetrics>), ProtocolError> {
    let Some(mask) = mask else {
        return Ok((view_metrics(render, gt, lpips)?, None));
    };
    let (ssim, map) = metrics::ssim_map(render, gt)?;
    Ok((
        view_metrics_given_ssim(render, gt, ssim, lpips)?,
        super::regions::dynamic_region_metrics_with_map(render, gt, mask, &map, lpips)?,
    ))
}

/// [`view_metrics`] with the view's SSIM already computed (e.g. with its map).
fn view_metrics_given_ssim(
    render: &ImageF32,
    gt: &ImageF32,
    ssim: f64,
    lpips: Option<&Lpips>,
) -> Result<ViewMetrics, ProtocolError> {
    Ok(ViewMetrics {
        psnr: metrics::psnr(render, gt)?,
        ssim,
        lpips: match lpips {
            Some(l) => Some(l.distance(render, gt)?),
            None => None,
        },
    })
}

impl CellMetrics {
    /// The cell of `views`: the arithmetic mean of each metric over the views (every view
    /// weighs the same, as in the U-S4D tables); LPIPS only when every view has it.
    /// `None` for no views (the cell is then absent from the report, never a 0).
    pub fn mean_of(views: &[ViewMetrics]) -> Option<CellMetrics> {
        if views.is_empty() {
            return None;
        }
        let n = views.len() as f64;
        let lp: Option<Vec<f64>> = views.iter().map(|v| v.lpips).collect();
        Some(CellMetrics {
            psnr: views.iter().map(|v| v.psnr).sum::<f64>() / n,
            ssim: views.iter().map(|v| v.ssim).sum::<f64>() / n,
            lpips: lp.map(|l| l.iter().sum::<f64>() / n),
            views: views.len(),
        })
    }
}

/// The evaluation views of one cell: condition `cond`, frame in `test_frames`.
pub fn cell_samples<'a>(
    evals: &'a [EvalSample],
    cond: Condition,
    test_frames: &[usize],
) -> Vec<&'a EvalSample> {
    evals
        .iter()
        .filter(|e| e.condition == cond && test_frames.contains(&e.frame))
        .collect()
}

/// What [`score_views`] measured.
#[derive(Debug, Default)]
pub struct ScoredViews {
    /// One per sample, in order.
    pub views: Vec<ViewMetrics>,
    /// The dynamic-region metrics of the samples with a mask of ≥
    /// [`super::regions::MIN_DYNAMIC_PIXELS`] dynamic pixels.
    pub dynamic: Vec<ViewMetrics>,
    /// The contact sheet's `sheet_views` (render, ground truth) pairs
    /// (`regions::sheet_picks`: the most dynamic views, then the first).
    pub sheet: SheetRows,
}

/// Renders `model` at every sample (per-location models as `mode` says) at the sample's
/// model time `frame_times[frame]`, and scores it: whole views, and the dynamic region of
/// samples with a ground-truth mask.
pub fn score_views(
    model: &TrainedModel,
    mode: PerLocationRender,
    samples: &[&EvalSample],
    frame_times: &[f32],
    lpips: Option<&Lpips>,
    sheet_views: usize,
    backends: &crate::gpu::BackendFactory,
) -> Result<ScoredViews, ProtocolError> {
    let mut backend = backends.make();
    score_views_with(
        &mut |ev, t| Ok(model.render_as(&mut backend, &ev.camera, t, mode)?),
        samples,
        frame_times,
        lpips,
        sheet_views,
    )
}

/// How a scored image is made for an evaluation sample at model time `t`.
pub type RenderFn<'a> = dyn FnMut(&EvalSample, f32) -> Result<ImageF32, ProtocolError> + 'a;

/// [`score_views`] with the images from `render` (a model's renders, or a reference such
/// as [`flat_mean_colour`]).
pub fn score_views_with(
    render: &mut RenderFn<'_>,
    samples: &[&EvalSample],
    frame_times: &[f32],
    lpips: Option<&Lpips>,
    sheet_views: usize,
) -> Result<ScoredViews, ProtocolError> {
    let mut out = ScoredViews {
        views: Vec::with_capacity(samples.len()),
        ..Default::default()
    };
    let masks: Vec<Option<&ImageF32>> = samples.iter().map(|s| s.dynamic_mask.as_ref()).collect();
    let picks = super::regions::sheet_picks(&masks, sheet_views);
    for (i, ev) in samples.iter().enumerate() {
        let t = *frame_times
            .get(ev.frame)
            .ok_or_else(|| ProtocolError::Missing {
                path: String::new(),
                detail: format!(
                    "evaluation view of frame {} but the scene has {} frames",
                    ev.frame,
                    frame_times.len()
                ),
            })?;
        let r = render(ev, t)?;
        let (whole, dynamic) =
            view_and_region_metrics(&r, &ev.image, ev.dynamic_mask.as_ref(), lpips)?;
        out.views.push(whole);
        out.dynamic.extend(dynamic);
        if picks.binary_search(&i).is_ok() {
            out.sheet.push((r, ev.image.clone()));
        }
    }
    Ok(out)
}

/// Report name of the flat reference: each evaluation view replaced by one colour, the
/// mean of its own ground truth (a floor that needs no model; a render that does not beat
/// it by several dB has not reconstructed the view).
pub const FLAT_MEAN_COLOUR: &str = "flat-mean-colour";

/// The image of `gt`'s size filled with `gt`'s mean colour (per channel).
pub fn flat_mean_colour(gt: &ImageF32) -> ImageF32 {
    let (c, n) = (gt.channels, gt.width * gt.height);
    if c == 0 || n == 0 {
        return gt.clone();
    }
    let mut mean = vec![0.0f64; c];
    for px in gt.data.chunks_exact(c) {
        for (m, v) in mean.iter_mut().zip(px) {
            *m += *v as f64;
        }
    }
    let mean: Vec<f32> = mean.iter().map(|m| (m / n as f64) as f32).collect();
    let mut out = gt.clone();
    for px in out.data.chunks_exact_mut(c) {
        px.copy_from_slice(&mean);
    }
    out
}

/// Condition name → cell metrics of `model` on the evaluation frames `test_frames`
/// (conditions without views are absent), plus the contact-sheet rows of every condition.
/// Views with ground-truth dynamic masks add the cells [`Condition::dynamic_name`] (only
/// the dynamic pixels; absent when no view has a scored region); trajectory views on
/// several segments add one cell per segment ([`segment_key`]).
// The inputs are the cell's data (model, views, frames, times) and the scoring resources
// (LPIPS, sheet size, backends), all used directly: a parameter struct would only rename them.
#[allow(clippy::too_many_arguments)]
pub fn score_cells(
    model: &TrainedModel,
    mode: PerLocationRender,
    evals: &[EvalSample],
    test_frames: &[usize],
    frame_times: &[f32],
    lpips: Option<&Lpips>,
    sheet_views: usize,
    backends: &crate::gpu::BackendFactory,
) -> Result<(BTreeMap<String, CellMetrics>, SheetRows), ProtocolError> {
    let mut backend = backends.make();
    score_cells_with(
        &mut |ev, t| Ok(model.render_as(&mut backend, &ev.camera, t, mode)?),
        evals,
        test_frames,
        frame_times,
        lpips,
        sheet_views,
    )
}

/// [`score_cells`] with the images from `render` (see [`score_views_with`]).
pub fn score_cells_with(
    render: &mut RenderFn<'_>,
    evals: &[EvalSample],
    test_frames: &[usize],
    frame_times: &[f32],
    lpips: Option<&Lpips>,
    sheet_views: usize,
) -> Result<(BTreeMap<String, CellMetrics>, SheetRows), ProtocolError> {
    let mut cells = BTreeMap::new();
    let mut rows = Vec::new();
    for cond in Condition::ALL {
        let samples = cell_samples(evals, cond, test_frames);
        let scored = score_views_with(render, &samples, frame_times, lpips, sheet_views)?;
        rows.extend(scored.sheet);
        if let Some(m) = CellMetrics::mean_of(&scored.views) {
            cells.insert(cond.name().to_string(), m);
        }
        if let Some(m) = CellMetrics::mean_of(&scored.dynamic) {
            cells.insert(cond.dynamic_name().to_string(), m);
        }
        if cond == Condition::Trajectory {
            cells.extend(segment_cells(&samples, &scored.views));
        }
    }
    Ok((cells, rows))
}

/// Key of the trajectory cell of camera-to-camera segment `k` ([`segment_cells`]).
pub fn segment_key(k: usize) -> String {
    format!("trajectory-segment{k}")
}

/// A camera network of more than two cameras has a trajectory per segment: the cell of
/// each segment's views on its own ([`segment_key`]); none for a single segment.
fn segment_cells(samples: &[&EvalSample], views: &[ViewMetrics]) -> BTreeMap<String, CellMetrics> {
    let mut by: BTreeMap<usize, Vec<ViewMetrics>> = BTreeMap::new();
    for (s, v) in samples.iter().zip(views) {
        by.entry(s.segment).or_default().push(*v);
    }
    if by.len() < 2 {
        return BTreeMap::new();
    }
    by.into_iter()
        .filter_map(|(k, v)| Some((segment_key(k), CellMetrics::mean_of(&v)?)))
        .collect()
}

/// Camera centres of the trajectory evaluation views.
fn trajectory_positions(evals: &[EvalSample]) -> Vec<glam::DVec3> {
    evals
        .iter()
        .filter(|e| e.condition == Condition::Trajectory)
        .map(|e| e.camera.centre())
        .collect()
}

fn diagnostics(
    set: &TrainingSet,
    gt: &GroundTruth,
    traj: &[glam::DVec3],
    max_range: f32,
    filled_below: Option<f32>,
) -> Diagnostics {
    let all = depth_score(&set.depth, &set.depth, &set.frames, gt, max_range, None);
    let (mut iou, mut ni) = (0.0, 0usize);
    for (s, &f) in set.frames.iter().enumerate() {
        for c in 0..set.num_cameras {
            if let Some(m) = gt.masks.get(&(f, c)) {
                if let Ok(v) = mask_iou(&set.masks[s][c], m) {
                    iou += v;
                    ni += 1;
                }
            }
        }
    }
    Diagnostics {
        depth_abs_rel: all.abs_rel,
        depth_delta1: all.delta1,
        depth_filled: filled_below
            .map(|t| depth_score(&set.depth, &set.depth, &set.frames, gt, max_range, Some(t))),
        refined_depth: Vec::new(),
        mask_iou: if ni > 0 { iou / ni as f64 } else { f64::NAN },
        bridges_disjoint_from_eval: check_disjoint(&set.bridges, traj, DEFAULT_EVAL_EPS).is_ok(),
        bridge_min_eval_distance_m: set
            .bridges
            .iter()
            .flat_map(|b| traj.iter().map(move |e| b.pose.translation.distance(*e)))
            .fold(f64::NAN, f64::min),
    }
}

/// Runs the protocol on one bag; contact sheets go to `out_dir`.
pub fn evaluate_scene(
    bag: &Path,
    cfg: &ProtocolConfig,
    lpips: Option<&Lpips>,
    out_dir: &Path,
) -> Result<SceneReport, ProtocolError> {
    evaluate_scene_with_depth(bag, cfg, lpips, out_dir, None)
}

/// `evaluate_scene` with the provider for `DepthChoice::Mono` (loaded once per suite by
/// the caller: `depth::OnnxMonoDepth`, aligned to the default stereo); `None` makes
/// `Mono` an error.
pub fn evaluate_scene_with_depth(
    bag: &Path,
    cfg: &ProtocolConfig,
    lpips: Option<&Lpips>,
    out_dir: &Path,
    mono: Option<&dyn DepthProvider>,
) -> Result<SceneReport, ProtocolError> {
    let start = Instant::now();
    let scene = read_scene(bag)?;
    let mut evals = read_eval_views(bag)?;
    let gt = read_ground_truth(bag)?;
    // A recording of real cameras has no ground truth: score what it allows.
    let recording = evals.is_empty();
    let mut settings = cfg.settings.clone();
    if recording {
        if !gt.depth.is_empty() || !gt.masks.is_empty() {
            return Err(ProtocolError::Missing {
                path: bag.display().to_string(),
                detail: "no /eval/views messages, but ground truth (/gt/*): a damaged scene bag?"
                    .into(),
            });
        }
        if settings.contains(&Setting::Full) {
            tracing::warn!(
                "{}: a recording without /eval/views: the full setting trains on every frame and leaves nothing to score; only the temporal split is evaluated",
                bag.display()
            );
        }
        settings = vec![Setting::Temporal];
        let (_, held) = split(scene.frames.len(), Setting::Temporal, 1);
        if held.is_empty() {
            return Err(ProtocolError::Missing {
                path: bag.display().to_string(),
                detail: format!(
                    "a recording of {} frame sets has no held-out frame (the temporal split holds out every 4th, index % 4 == 3): record at least 4",
                    scene.frames.len()
                ),
            });
        }
        evals = panorama_seen_views(&scene, &held);
        tracing::info!(
            "{}: no /eval/views (a recording): scoring {} seen views resampled from the {} held-out frames' panoramas",
            bag.display(),
            evals.len(),
            held.len()
        );
    }
    let mut input_warnings = scene.warnings.clone();
    if !recording {
        // Views of frames the bag does not have (a cut bag, or views of another scene)
        // are not scored, and the report says so; none left is an error.
        let frames = scene.frames.len();
        let before = evals.len();
        evals.retain(|v| v.frame < frames);
        let gone = before - evals.len();
        if evals.is_empty() {
            return Err(ProtocolError::Missing {
                path: bag.display().to_string(),
                detail: format!(
                    "none of the {before} evaluation views names one of the bag's {frames} frames"
                ),
            });
        }
        if gone > 0 {
            let w = format!(
                "{gone} of {before} evaluation views name frames the bag does not have (frame ≥ {frames}); they are not scored"
            );
            tracing::warn!("{}: {w}", bag.display());
            input_warnings.push(w);
        }
    }
    let stereo = SphericalSweepStereo::default();
    let gt_depth = GtFrameDepth { gt: &gt };
    let depth: &dyn DepthProvider = match cfg.depth {
        DepthChoice::Stereo => &stereo,
        DepthChoice::UpperBound => &gt_depth,
        DepthChoice::GroundSphere => {
            return Err(MethodError::Config(
                "--depth ground-sphere is the fitting benchmark's initialisation (train, \
                 bench-learn); the protocol takes stereo, mono or upper-bound"
                    .into(),
            )
            .into())
        }
        DepthChoice::Mono => mono.ok_or_else(|| {
            MethodError::Config("--depth mono needs a mono-depth model (--mono-model)".into())
        })?,
    };
    let mut rep = SceneReport {
        name: scene.name.clone(),
        area: scene.info.area.clone(),
        depth_provider: depth.name(),
        depth_upper_bound: cfg.depth == DepthChoice::UpperBound,
        profile: cfg.profile.clone(),
        pose_noise: cfg.method.pose_noise,
        appearance: format!("{:?}", cfg.method.appearance).to_lowercase(),
        full_eval_stride: cfg.full_eval_stride,
        steps_per_scene: cfg.method.iterations,
        batch_size: cfg.method.batch_size,
        init_points_per_location: cfg.method.init_max_points,
        max_gaussians_per_location: cfg.method.densify.max_gaussians,
        diagnostics: BTreeMap::new(),
        timings: BTreeMap::new(),
        total_s: 0.0,
        train: BTreeMap::new(),
        metrics: BTreeMap::new(),
        sheets: Vec::new(),
        per_location_render: None,
        evaluation_views: recording.then(|| RECORDING_EVAL.to_string()),
        input_warnings,
    };
    let with_bridges = cfg.methods.iter().any(|m| m.uses_bridges());
    let traj = trajectory_positions(&evals);
    for &setting in &settings {
        let (train_frames, test_frames) = split(scene.frames.len(), setting, cfg.full_eval_stride);
        let t0 = Instant::now();
        let set = build_training_set(&scene, &train_frames, &cfg.method, depth, with_bridges)?;
        let mut tim = SettingTimings {
            build: set.timings,
            build_s: t0.elapsed().as_secs_f64(),
            ..Default::default()
        };
        tracing::info!(
            "{} {}: training set {} real + {} bridge views in {:.1} s",
            scene.name,
            setting.name(),
            set.real.len(),
            set.bridge_views.len(),
            tim.build_s
        );
        // The protocol's trajectory views must be novel: no bridge view may be
        // synthesised at (or within ε of) one of their positions.
        check_disjoint(
            &set.bridges,
            &trajectory_positions(&evals),
            DEFAULT_EVAL_EPS,
        )
        .map_err(|source| ProtocolError::BridgeNearEval {
            path: bag.display().to_string(),
            source: Box::new(source),
        })?;
        rep.diagnostics.insert(
            setting.name().into(),
            diagnostics(
                &set,
                &gt,
                &traj,
                cfg.depth_eval_max_range,
                cfg.method.depth_refine.as_ref().map(|r| r.fill_below),
            ),
        );
        for &kind in &cfg.methods {
            let mut refined = Vec::new();
            let fill_below = cfg
                .method
                .depth_refine
                .as_ref()
                .map_or(0.0, |r| r.fill_below);
            let (model, stats) = train_method_with(
                kind,
                &set,
                &cfg.method,
                &cfg.backends,
                &mut |round, after_steps, depth| {
                    let max = cfg.depth_eval_max_range;
                    refined.push(RefinedDepthScore {
                        method: kind.name().into(),
                        round,
                        after_steps,
                        all: depth_score(depth, &set.depth, &set.frames, &gt, max, None),
                        filled: depth_score(
                            depth,
                            &set.depth,
                            &set.frames,
                            &gt,
                            max,
                            Some(fill_below),
                        ),
                    });
                },
            )?;
            if let Some(d) = rep.diagnostics.get_mut(setting.name()) {
                d.refined_depth.extend(refined);
            }
            tim.train_s.insert(kind.name().into(), stats.seconds);
            tracing::info!(
                "{} {} {}: trained {} steps in {:.1} s ({} Gaussians)",
                scene.name,
                setting.name(),
                kind.name(),
                stats.iterations,
                stats.seconds,
                stats.gaussians
            );
            rep.train
                .entry(kind.name().into())
                .or_default()
                .insert(setting.name().into(), stats);
            // The per-location sets are also scored rendered nearest-set-only, as a
            // reference row (see `method::PerLocationRender`).
            let mut variants = vec![(kind.name().to_string(), PerLocationRender::Union)];
            if let TrainedModel::PerLocation(p) = &model {
                rep.per_location_render =
                    Some(if p.has_union() { "union" } else { "nearest" }.into());
                if p.has_union() {
                    variants.push((PER_LOCATION_NEAREST.into(), PerLocationRender::Nearest));
                }
            }
            for (name, mode) in variants {
                let t1 = Instant::now();
                let (cells, rows) = score_cells(
                    &model,
                    mode,
                    &evals,
                    &test_frames,
                    &set.frame_times,
                    lpips,
                    cfg.sheet_views,
                    &cfg.backends,
                )?;
                if !cells.is_empty() {
                    rep.metrics
                        .entry(name.clone())
                        .or_default()
                        .insert(setting.name().into(), cells);
                }
                tim.eval_s.insert(name.clone(), t1.elapsed().as_secs_f64());
                // rows is empty unless sheet_views > 0
                if !rows.is_empty() {
                    let rel = PathBuf::from("sheets").join(format!(
                        "{}_{}_{}.png",
                        scene.name,
                        name,
                        setting.name()
                    ));
                    super::report::write_contact_sheet(&out_dir.join(&rel), &rows)?;
                    rep.sheets.push(rel.display().to_string());
                }
            }
        }
        // The floor every method must clear: each view's own mean colour (PSNR and SSIM;
        // no LPIPS, to keep the suite's budget).
        let (flat, _) = score_cells_with(
            &mut |ev, _| Ok(flat_mean_colour(&ev.image)),
            &evals,
            &test_frames,
            &set.frame_times,
            None,
            0,
        )?;
        if !flat.is_empty() {
            rep.metrics
                .entry(FLAT_MEAN_COLOUR.into())
                .or_default()
                .insert(setting.name().into(), flat);
        }
        rep.timings.insert(setting.name().into(), tim);
    }
    rep.total_s = start.elapsed().as_secs_f64();
    Ok(rep)
}

/// `method` → `setting` → `condition` → metrics.
pub type Cells = BTreeMap<String, BTreeMap<String, BTreeMap<String, CellMetrics>>>;

/// The suite: every scene's report and the per-cell means over scenes, over all of them
/// and per scene group.
#[derive(Clone, Debug, Serialize)]
pub struct SuiteReport {
    pub scenes: Vec<SceneReport>,
    /// `method` → `setting` → `condition` → mean metrics over scenes.
    pub mean: Cells,
    /// Group ([`scene_group`], e.g. "s1") → its scenes' names and means; present only
    /// when the suite has scenes of more than one group.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub groups: BTreeMap<String, SceneGroup>,
}

/// The scenes of one group and their means.
#[derive(Clone, Debug, Serialize)]
pub struct SceneGroup {
    pub scenes: Vec<String>,
    pub mean: Cells,
}

/// The group of a scene named like the suite's bags, `<area>_s<k>` → `s<k>` (U-S4D's two
/// scenes per area; the method was tuned on the bundled s1 scenes only); any other name
/// is its own group "other".
pub fn scene_group(name: &str) -> String {
    match name.rsplit_once("_s") {
        Some((_, k)) if !k.is_empty() && k.bytes().all(|b| b.is_ascii_digit()) => {
            format!("s{k}")
        }
        _ => "other".into(),
    }
}

impl SuiteReport {
    /// The report of `scenes`: means over all of them, and per group when there are
    /// several groups.
    pub fn new(scenes: Vec<SceneReport>) -> Self {
        let mean = mean_over_scenes(&scenes);
        let mut by: BTreeMap<String, Vec<SceneReport>> = BTreeMap::new();
        for sc in &scenes {
            by.entry(scene_group(&sc.name))
                .or_default()
                .push(sc.clone());
        }
        let groups = if by.len() > 1 {
            by.into_iter()
                .map(|(g, v)| {
                    let group = SceneGroup {
                        scenes: v.iter().map(|x| x.name.clone()).collect(),
                        mean: mean_over_scenes(&v),
                    };
                    (g, group)
                })
                .collect()
        } else {
            BTreeMap::new()
        };
        Self {
            scenes,
            mean,
            groups,
        }
    }
}

/// Means over scenes per cell: every scene weighs the same whatever its view count (the
/// U-S4D tables average per-scene means), `views` is the total over scenes, and LPIPS is
/// null when any scene lacks it. A cell missing from some scene (a method or setting not
/// run there) is left out of the mean, with a warning, rather than averaged over the
/// scenes that have it.
pub fn mean_over_scenes(scenes: &[SceneReport]) -> Cells {
    let mut acc: BTreeMap<(String, String, String), Vec<CellMetrics>> = BTreeMap::new();
    for s in scenes {
        for (m, st) in &s.metrics {
            for (se, cs) in st {
                for (c, v) in cs {
                    acc.entry((m.clone(), se.clone(), c.clone()))
                        .or_default()
                        .push(*v);
                }
            }
        }
    }
    let mut out = Cells::new();
    for ((m, se, c), v) in acc {
        if v.len() != scenes.len() {
            tracing::warn!(
                "{m}/{se}/{c} was scored in {} of {} scenes: left out of the mean",
                v.len(),
                scenes.len()
            );
            continue;
        }
        let n = v.len() as f64;
        let lp: Option<Vec<f64>> = v.iter().map(|x| x.lpips).collect();
        out.entry(m).or_default().entry(se).or_default().insert(
            c,
            CellMetrics {
                psnr: v.iter().map(|x| x.psnr).sum::<f64>() / n,
                ssim: v.iter().map(|x| x.ssim).sum::<f64>() / n,
                lpips: lp.map(|l| l.iter().sum::<f64>() / n),
                views: v.iter().map(|x| x.views).sum(),
            },
        );
    }
    out
}

/// Loads LPIPS from `path` (flag/config) or env `STITCH4D_LPIPS_WEIGHTS`; `None` with a
/// warning when neither names a readable file (LPIPS is then reported as null).
/// The LPIPS v0.1 AlexNet weights shipped in the repository (BSD-2/BSD-3, see
/// `weights/README.md`), relative to the repository root.
pub const BUNDLED_LPIPS_WEIGHTS: &str = "weights/lpips_alex_v0.1.safetensors";

/// The shipped weights, looked up under the working directory (a user runs from the
/// clone) and then under the source tree the binary was built from.
pub fn bundled_lpips_weights() -> Option<PathBuf> {
    [
        PathBuf::from(BUNDLED_LPIPS_WEIGHTS),
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../..")
            .join(BUNDLED_LPIPS_WEIGHTS),
    ]
    .into_iter()
    .find(|p| p.is_file())
}

pub fn load_lpips(path: Option<&Path>) -> (Option<Lpips>, Option<PathBuf>) {
    let p = path
        .map(Path::to_path_buf)
        .or_else(|| std::env::var_os("STITCH4D_LPIPS_WEIGHTS").map(PathBuf::from))
        .or_else(bundled_lpips_weights);
    match p {
        None => {
            tracing::warn!(
                "no LPIPS weights (--lpips-weights, STITCH4D_LPIPS_WEIGHTS, or {BUNDLED_LPIPS_WEIGHTS} \
                 of the repository): LPIPS is reported as null"
            );
            (None, None)
        }
        Some(p) => match Lpips::load(&p) {
            Ok(l) => (Some(l), Some(p)),
            Err(e) => {
                tracing::warn!(
                    "LPIPS weights {}: {e}; LPIPS is reported as null",
                    p.display()
                );
                (None, None)
            }
        },
    }
}

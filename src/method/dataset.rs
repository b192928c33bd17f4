//! Owns the training-set builder: scene bag (training topics only) → frames kept by the
//! setting → dynamic masks (`ingest`) → per-frame depth (`FrameDepth`, default
//! cross-location stereo) → bridge panoramas (`bridge`, MVBM) → perspective training views
//! with seam weights β(δ) and bridge confidences, plus the depth-unprojected initial points.
//!
//! The reader is `bag::scene_bag::TrainingReader`, whose topic filter admits only
//! `/scene/info`, `/cam*` and `/tf_static`: `/gt/*` and `/eval/*` are never opened here.
//!
//! Size profile: the paper cuts 120 views of 512 px per panorama; on CPU a profile picks a
//! subset ([`ViewSelection`]) and a size (`MethodConfig::view_size`).

use super::{MethodConfig, MethodError};
use crate::bag::scene_bag::{FrameSet, TrainingReader};
use crate::bridge::{
    plan_bridges, BridgePlanParams, BridgePose, BridgeRequest, BridgeSource, DepthWarpSynthesizer,
    ViewSynthesizer,
};
use crate::depth::{
    DepthCamera, DepthInputs, DepthMap, DepthProvider, OnnxMonoDepth, SphericalSweepStereo,
};
use crate::geometry::{
    erp_to_pinhole, view_set, Erp, PinholeCamera, Pose, ViewKind, ViewSetParams,
};
use crate::img::ImageF32;
use crate::ingest::{dynamic_masks, DynamicMaskParams};
use crate::msgs::stitch4d::SceneInfo;
use crate::train::init::TimedPoint;
use crate::train::seam::{boundaries, boundary_distance, Boundary};
use crate::util::Rng;
use glam::DVec3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

/// Which of the 120 views of each panorama become training views.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ViewSelection {
    /// All 120 (the paper).
    All,
    /// The 20 centre views (one per dodecahedron direction; they cover the sphere).
    Centres,
    /// The 20 centre and the 20 wide views.
    CentresWide,
}

impl ViewSelection {
    fn keeps(self, k: ViewKind) -> bool {
        match self {
            ViewSelection::All => true,
            ViewSelection::Centres => k == ViewKind::Centre,
            ViewSelection::CentresWide => matches!(k, ViewKind::Centre | ViewKind::Wide),
        }
    }
}

/// A scene bag's training input, read through the training reader only.
#[derive(Clone, Debug)]
pub struct SceneFrames {
    /// File stem of the bag.
    pub name: String,
    pub info: SceneInfo,
    pub frames: Vec<FrameSet>,
}

/// Reads every frame set of a scene bag through `TrainingReader`.
pub fn read_scene(path: &Path) -> Result<SceneFrames, MethodError> {
    let err = |source| MethodError::Bag {
        path: path.display().to_string(),
        source: Box::new(source),
    };
    let mut reader = TrainingReader::open(path).map_err(err)?;
    let mut frames = Vec::new();
    for f in reader.by_ref() {
        frames.push(f.map_err(err)?);
    }
    for w in reader.warnings() {
        tracing::warn!("{}: {w}", path.display());
    }
    let info = reader.info().clone();
    if frames.is_empty() {
        return Err(MethodError::BadInput(format!(
            "{}: no frame sets",
            path.display()
        )));
    }
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "scene".into());
    Ok(SceneFrames { name, info, frames })
}

/// Depth for one frame set, by frame index (so a per-frame reference can be plugged in
/// by the evaluation harness; estimators ignore the index).
pub trait FrameDepth: Send + Sync {
    /// Name for reports (e.g. "spherical-sweep-stereo").
    fn name(&self) -> String;
    fn depth(&self, frame_index: usize, inputs: &DepthInputs)
        -> Result<Vec<DepthMap>, MethodError>;
}

/// The default: `depth::SphericalSweepStereo` across locations.
#[derive(Clone, Debug, Default)]
pub struct StereoDepth(pub SphericalSweepStereo);

impl FrameDepth for StereoDepth {
    fn name(&self) -> String {
        format!("spherical-sweep-stereo ({})", self.0.name())
    }
    /// Matching runs at most at the panorama's own width (no upsampling of small inputs).
    fn depth(&self, _f: usize, inputs: &DepthInputs) -> Result<Vec<DepthMap>, MethodError> {
        let w = inputs.cameras.first().map_or(0, |c| c.image.width);
        let mut s = self.0.clone();
        s.params.work_width = s.params.work_width.min(w.max(4));
        Ok(s.estimate_with_confidence(inputs)?)
    }
}

/// A monocular ONNX model (`depth::mono`) whose faces are aligned to metric scale by the
/// default stereo (`StereoDepth`, ground prior included), frame by frame.
#[derive(Clone, Debug)]
pub struct MonoDepth {
    pub mono: Arc<OnnxMonoDepth>,
    pub stereo: StereoDepth,
}

impl MonoDepth {
    pub fn new(mono: OnnxMonoDepth) -> Self {
        Self {
            mono: Arc::new(mono),
            stereo: StereoDepth::default(),
        }
    }
}

impl FrameDepth for MonoDepth {
    fn name(&self) -> String {
        format!(
            "onnx-mono ({}) aligned per cube face by {}",
            self.mono.model_path().display(),
            self.stereo.name()
        )
    }
    fn depth(&self, f: usize, inputs: &DepthInputs) -> Result<Vec<DepthMap>, MethodError> {
        let reference = self.stereo.depth(f, inputs)?;
        let (maps, fits) = self.mono.estimate_aligned(inputs, &reference)?;
        let faces = fits.iter().map(Vec::len).sum::<usize>();
        let fell_back = fits
            .iter()
            .flatten()
            .filter(|x| x.degenerate.is_some())
            .count();
        if fell_back > 0 {
            tracing::debug!("frame {f}: {fell_back} of {faces} cube faces use the reference depth");
        }
        Ok(maps)
    }
}

/// One perspective training view cut from a panorama (real) or a bridge panorama
/// (synthesized), before a method turns it into a `recon::Observation`.
#[derive(Clone, Debug)]
pub struct TrainView {
    pub camera: PinholeCamera,
    /// Model time of its frame.
    pub time: f32,
    /// Target RGB in [0, 1], the camera's size (shared with the engine's observations,
    /// so every method's engine holds no copy).
    pub image: Arc<ImageF32>,
    /// Optional per-pixel confidence (1 channel or 3), e.g. for synthesized views.
    pub weight_map: Option<Arc<ImageF32>>,
    /// Scalar loss weight (1 here; methods with β set it from δ).
    pub view_weight: f32,
    /// Whether the view is synthesized (bridge view) rather than captured.
    pub synthetic: bool,
}

/// One training view with the bookkeeping the sampler and the reports need.
#[derive(Clone, Debug)]
pub struct SampleView {
    pub view: TrainView,
    /// Real camera index, or for bridges `num_cameras + bridge index`.
    pub location: usize,
    /// Index into `TrainingSet::frames`.
    pub frame_slot: usize,
    /// δ of the camera from the nearest boundary (metres).
    pub delta: f64,
}

/// Seconds spent per build stage.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct BuildTimings {
    pub read_s: f64,
    pub masks_s: f64,
    pub depth_s: f64,
    pub bridges_s: f64,
    pub views_s: f64,
}

/// What the builder produced for one scene and setting.
#[derive(Clone, Debug)]
pub struct TrainingSet {
    /// Bag frame indices used for training, ascending.
    pub frames: Vec<usize>,
    /// Model time of each bag frame index (`frame / (frames − 1)`), for all bag frames.
    pub frame_times: Vec<f32>,
    pub num_cameras: usize,
    pub spacing_m: f64,
    /// Training (possibly noised) camera positions, index order = trajectory order.
    pub locations: Vec<DVec3>,
    /// Training camera poses (noised when `pose_noise > 0`).
    pub camera_poses: Vec<Pose>,
    pub bounds: Vec<Boundary>,
    pub bridges: Vec<BridgePose>,
    /// Real views, then bridge views.
    pub real: Vec<SampleView>,
    pub bridge_views: Vec<SampleView>,
    /// Depth-unprojected initial points per real location, frame-major in ascending frame
    /// (and so time) order.
    pub init_points: Vec<Vec<TimedPoint>>,
    /// Estimated ERP range maps `[slot][camera]` (for the evaluation's depth error).
    pub depth: Vec<Vec<ImageF32>>,
    /// Estimated dynamic masks `[slot][camera]` (for the evaluation's mask IoU).
    pub masks: Vec<Vec<ImageF32>>,
    pub depth_provider: String,
    pub timings: BuildTimings,
}

/// Camera poses with the seeded position noise of `MethodConfig::pose_noise`.
pub fn noised_poses(poses: &[Pose], spacing: f64, noise: f64, seed: u64) -> Vec<Pose> {
    if noise <= 0.0 {
        return poses.to_vec();
    }
    let rng = Rng::new(seed ^ 0x5EED_0015E);
    poses
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let mut r = rng.fork(i as u64);
            let d = loop {
                let v = DVec3::new(r.normal(), r.normal(), r.normal());
                if v.length() > 1e-6 {
                    break v.normalize();
                }
            };
            Pose::new(p.rotation, p.translation + d * noise * spacing)
        })
        .collect()
}

fn views_of(
    pano: &ImageF32,
    conf: Option<&ImageF32>,
    pose: &Pose,
    specs: &[crate::geometry::ViewSpec],
) -> Vec<(PinholeCamera, ImageF32, Option<ImageF32>)> {
    specs
        .par_iter()
        .map(|v| {
            (
                v.camera(pose),
                erp_to_pinhole(pano, v.rotation, &v.intrinsics, false),
                conf.map(|c| erp_to_pinhole(c, v.rotation, &v.intrinsics, false)),
            )
        })
        .collect()
}

/// ERP range → coloured timed world points (every `stride`-th pixel, finite range ≤
/// `max_depth`, depth confidence ≥ 0.05).
fn unproject_erp(
    rgb: &ImageF32,
    d: &DepthMap,
    pose: &Pose,
    time: f32,
    stride: usize,
    max_depth: f32,
) -> Vec<TimedPoint> {
    let erp = Erp::new(rgb.width, rgb.height);
    let mut out = Vec::new();
    for v in (stride / 2..rgb.height).step_by(stride) {
        for u in (stride / 2..rgb.width).step_by(stride) {
            let i = v * rgb.width + u;
            let r = d.range.data[i];
            if !(r.is_finite() && r > 0.0 && r <= max_depth) || d.confidence.data[i] < 0.05 {
                continue;
            }
            let dir = pose.rotation * erp.pixel_dir(u, v);
            out.push(TimedPoint {
                pos: pose.translation + dir * r as f64,
                rgb: [rgb.data[i * 3], rgb.data[i * 3 + 1], rgb.data[i * 3 + 2]],
                time,
            });
        }
    }
    out
}

/// Builds the training set of `scene` from the frames in `frames` (bag frame indices).
/// Bridges are synthesized only when `with_bridges`.
pub fn build_training_set(
    scene: &SceneFrames,
    frames: &[usize],
    cfg: &MethodConfig,
    depth: &dyn FrameDepth,
    with_bridges: bool,
) -> Result<TrainingSet, MethodError> {
    cfg.validate()?;
    let n_frames = scene.frames.len();
    let ncam = scene.info.num_cameras as usize;
    if frames.len() < 3 {
        return Err(MethodError::BadInput(format!(
            "{} training frames: dynamic masks need ≥ 3",
            frames.len()
        )));
    }
    if let Some(&f) = frames.iter().find(|&&f| f >= n_frames) {
        return Err(MethodError::BadInput(format!(
            "training frame {f} not in the bag ({n_frames} frames)"
        )));
    }
    if ncam < 1 {
        return Err(MethodError::BadInput("scene has no cameras".into()));
    }
    for fs in &scene.frames {
        if fs.cameras.len() != ncam {
            return Err(MethodError::BadInput(format!(
                "frame {} has {} cameras, scene info says {ncam}",
                fs.frame_index,
                fs.cameras.len()
            )));
        }
    }
    let frame_times: Vec<f32> = (0..n_frames)
        .map(|f| f as f32 / (n_frames.max(2) - 1) as f32)
        .collect();
    let mut timings = BuildTimings::default();
    let true_poses: Vec<Pose> = scene.frames[frames[0]]
        .cameras
        .iter()
        .map(|c| c.pose)
        .collect();
    let spacing = if scene.info.spacing_m > 0.0 {
        scene.info.spacing_m
    } else if ncam > 1 {
        true_poses[0]
            .translation
            .distance(true_poses[1].translation)
    } else {
        1.0
    };
    let poses = noised_poses(&true_poses, spacing, cfg.pose_noise, cfg.seed);
    let locations: Vec<DVec3> = poses.iter().map(|p| p.translation).collect();
    let bounds = boundaries(&locations);

    // dynamic masks per camera over the training frames only
    let t0 = Instant::now();
    let first = &scene.frames[frames[0]].cameras[0].rgb;
    let mask_params = DynamicMaskParams::for_width(first.width);
    let mut masks_by_cam = Vec::with_capacity(ncam);
    for c in 0..ncam {
        let video: Vec<ImageF32> = frames
            .iter()
            .map(|&f| scene.frames[f].cameras[c].rgb.clone())
            .collect();
        masks_by_cam.push(dynamic_masks(&video, &mask_params)?);
    }
    let masks: Vec<Vec<ImageF32>> = (0..frames.len())
        .map(|s| (0..ncam).map(|c| masks_by_cam[c][s].clone()).collect())
        .collect();
    timings.masks_s = t0.elapsed().as_secs_f64();

    // depth per training frame set
    let t0 = Instant::now();
    let mut depth_maps: Vec<Vec<DepthMap>> = Vec::with_capacity(frames.len());
    for (s, &f) in frames.iter().enumerate() {
        let inputs = DepthInputs {
            cameras: (0..ncam)
                .map(|c| DepthCamera {
                    pose: poses[c],
                    image: scene.frames[f].cameras[c].rgb.clone(),
                    dynamic_mask: Some(masks[s][c].clone()),
                    height_above_ground: (scene.info.camera_height_m > 0.0)
                        .then_some(scene.info.camera_height_m),
                })
                .collect(),
        };
        let d = depth.depth(f, &inputs)?;
        if d.len() != ncam {
            return Err(MethodError::BadInput(format!(
                "depth provider returned {} maps for {ncam} cameras",
                d.len()
            )));
        }
        depth_maps.push(d);
    }
    timings.depth_s = t0.elapsed().as_secs_f64();

    // bridges (MVBM)
    let t0 = Instant::now();
    let bridges = if with_bridges && ncam >= 2 && cfg.bridges_per_segment > 0 {
        plan_bridges(
            &poses,
            &BridgePlanParams {
                per_segment: cfg.bridges_per_segment,
                offset_m: cfg.bridge_offset_m,
            },
        )?
    } else {
        Vec::new()
    };
    let synth = DepthWarpSynthesizer::default();
    let erp = Erp::new(first.width, first.height);
    let mut bridge_panos = Vec::new(); // (bridge index, slot, view)
    for (s, &f) in frames.iter().enumerate() {
        let src = |c: usize| BridgeSource {
            pose: poses[c],
            image: scene.frames[f].cameras[c].rgb.clone(),
            range: depth_maps[s][c].range.clone(),
            dynamic_mask: Some(masks[s][c].clone()),
            depth_confidence: Some(depth_maps[s][c].confidence.clone()),
        };
        let made: Result<Vec<_>, MethodError> = bridges
            .par_iter()
            .enumerate()
            .map(|(bi, b)| {
                let req = BridgeRequest {
                    target: b.pose,
                    time: frame_times[f] as f64,
                    erp,
                    sources: vec![src(b.endpoints[0]), src(b.endpoints[1])],
                };
                Ok((bi, s, synth.synthesize(&req)?))
            })
            .collect();
        bridge_panos.extend(made?);
    }
    timings.bridges_s = t0.elapsed().as_secs_f64();

    // perspective views
    let t0 = Instant::now();
    let specs: Vec<_> = view_set(&ViewSetParams {
        size: cfg.view_size,
        fov_deg: cfg.view_fov_deg,
        ..ViewSetParams::default()
    })
    .into_iter()
    .filter(|v| cfg.views.keeps(v.kind))
    .collect();
    let mut real = Vec::new();
    for (s, &f) in frames.iter().enumerate() {
        for (c, pose) in poses.iter().enumerate() {
            let cam = &scene.frames[f].cameras[c];
            for (camera, image, _) in views_of(&cam.rgb, None, pose, &specs) {
                let delta = boundary_distance(camera.centre(), &bounds);
                real.push(SampleView {
                    view: TrainView {
                        camera,
                        time: frame_times[f],
                        image: Arc::new(image),
                        weight_map: None,
                        view_weight: 1.0,
                        synthetic: false,
                    },
                    location: c,
                    frame_slot: s,
                    delta,
                });
            }
        }
    }
    let mut bridge_views = Vec::new();
    for (bi, s, bv) in &bridge_panos {
        let f = frames[*s];
        for (camera, image, conf) in
            views_of(&bv.image, Some(&bv.confidence), &bridges[*bi].pose, &specs)
        {
            let delta = boundary_distance(camera.centre(), &bounds);
            bridge_views.push(SampleView {
                view: TrainView {
                    camera,
                    time: frame_times[f],
                    image: Arc::new(image),
                    weight_map: conf.map(Arc::new),
                    view_weight: 1.0,
                    synthetic: true,
                },
                location: ncam + bi,
                frame_slot: *s,
                delta,
            });
        }
    }
    // β(δ) is a property of the method (seam-aware ones only): `method::mvjom` sets it from
    // δ, so view_weight stays 1 here.
    timings.views_s = t0.elapsed().as_secs_f64();

    let init_points: Vec<Vec<TimedPoint>> = (0..ncam)
        .map(|c| {
            frames
                .iter()
                .enumerate()
                .flat_map(|(s, &f)| {
                    unproject_erp(
                        &scene.frames[f].cameras[c].rgb,
                        &depth_maps[s][c],
                        &poses[c],
                        frame_times[f],
                        cfg.init_stride,
                        cfg.init_max_depth,
                    )
                })
                .collect()
        })
        .collect();

    Ok(TrainingSet {
        frames: frames.to_vec(),
        frame_times,
        num_cameras: ncam,
        spacing_m: spacing,
        locations,
        camera_poses: poses,
        bounds,
        bridges,
        real,
        bridge_views,
        init_points,
        depth: depth_maps
            .into_iter()
            .map(|v| v.into_iter().map(|d| d.range).collect())
            .collect(),
        masks,
        depth_provider: depth.name(),
        timings,
    })
}

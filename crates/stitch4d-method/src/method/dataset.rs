//! Owns the training-set builder: scene bag (training topics only) → frames kept by the
//! setting → dynamic masks (`ingest`) → per-frame depth (`depth::DepthProvider`, default
//! cross-location stereo) → bridge panoramas (`bridge`, MVBM) → perspective training views
//! with seam weights β(δ) and bridge confidences, plus the depth-unprojected initial points.
//!
//! The reader is `training_reader::TrainingReader`, whose topic filter admits only
//! `/scene/info`, `/cam*` and `/tf_static`: `/gt/*` and `/eval/*` are never opened here.
//!
//! Size profile: the paper cuts 120 views of 512 px per panorama; on CPU a profile picks a
//! subset ([`ViewSelection`]) and a size (`MethodConfig::view_size`).

use super::{MethodConfig, MethodError};
use crate::bridge::{
    plan_bridges, BridgePlanParams, BridgePose, BridgeRequest, BridgeSource, BridgeView,
    ViewSynthesizer,
};
use crate::depth::stereo::is_propagated_fill;
use crate::depth::{DepthCamera, DepthInputs, DepthMap, DepthProvider, EarlierFrame};
use crate::geometry::{
    erp_to_pinhole, view_set, Erp, PinholeCamera, PinholeSampling, Pose, ViewKind, ViewSetParams,
    ViewSpec,
};
use crate::img::ImageF32;
use crate::ingest::{dynamic_masks, DynamicMaskParams};
use crate::msgs::stitch4d::SceneInfo;
use crate::train::init::TimedPoint;
use crate::train::seam::{boundaries, boundary_distance, Boundary};
use crate::training_reader::{FrameSet, TrainingReader};
use crate::util::Rng;
use glam::DVec3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

/// Which of the 120 views of each panorama become training views.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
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
    /// What the reader could not use or found damaged (truncation, messages not used by
    /// reason); reports carry it, so nothing is lost silently.
    pub warnings: Vec<String>,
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
    let warnings = reader.warnings();
    for w in &warnings {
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
    Ok(SceneFrames {
        name,
        info,
        frames,
        warnings,
    })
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
    /// Estimated ERP range maps with their confidence `[slot][camera]` (the bridges'
    /// depth; the evaluation scores its error).
    pub depth: Vec<Vec<DepthMap>>,
    /// The training panoramas `[slot][camera]` (bridges are re-synthesized from them when
    /// the depth is refined, `method::refine`).
    pub panoramas: Vec<Vec<ImageF32>>,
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

/// The plan's perspective views of one panorama (and of its confidence map), through the
/// plan's precomputed samplings (panoramas of another size fall back to the direct cut).
fn views_of(
    pano: &ImageF32,
    conf: Option<&ImageF32>,
    pose: &Pose,
    (specs, samplings): (&[ViewSpec], &[PinholeSampling]),
) -> Vec<(PinholeCamera, ImageF32, Option<ImageF32>)> {
    specs
        .par_iter()
        .zip(samplings)
        .map(|(v, s)| {
            let cut = |img: &ImageF32| {
                s.sample(img, false)
                    .unwrap_or_else(|| erp_to_pinhole(img, v.rotation, &v.intrinsics, false))
            };
            (v.camera(pose), cut(pano), conf.map(cut))
        })
        .collect()
}

/// Horizontal radius (metres) around the camera path in which a guessed range seeds no
/// point ([`unproject_erp`]). Measured with 2 and 3 m (see there); 3 m is about a lane.
pub const SEED_CORRIDOR_M: f64 = 3.0;

/// Distance in the ground plane (x, y) from `p` to the segment `a`–`b`.
fn horizontal_distance_to_segment(p: DVec3, a: DVec3, b: DVec3) -> f64 {
    let ab = glam::DVec2::new(b.x - a.x, b.y - a.y);
    let ap = glam::DVec2::new(p.x - a.x, p.y - a.y);
    let t = (ap.dot(ab) / ab.length_squared().max(1e-12)).clamp(0.0, 1.0);
    (ap - ab * t).length()
}

/// ERP range → coloured timed world points (every `stride`-th pixel, finite range ≤
/// `max_depth`, depth confidence ≥ 0.05), except where the stereo's column-propagation
/// fill (`stereo::is_propagated_fill`, a guessed range) would put a point within
/// [`SEED_CORRIDOR_M`] of the camera path (`path`: the segments between neighbouring
/// cameras, where the bridge views and the trajectory between the cameras are). Along
/// the street the baseline's epipoles make range unobservable, and guesses seeded there
/// stood in mid-air between the cameras: a view on the path looked into near blobs (a
/// 1024×512 panorama midway on a 20-m street, `stitch4d synth --spacing 20 --seed 7`,
/// scored 0.7 dB above a flat image of its mean colour). Measured side by side on that
/// street and intersection_s1 (`mini`, 600 steps, trajectory / seen PSNR): all guesses
/// seeded 17.56 / 23.78 and 20.45 / 26.64 dB; none seeded 19.03 / 23.19 and 22.02 / 25.83
/// (the façades they fill go missing from the seen views); none within 2 m 18.27 / 24.34
/// and 22.26 / 27.21; within 3 m 18.80 / 24.42 and 22.31 / 26.86 (the first two with the
/// old column fill, the last two with the fill from non-ground pixels only; docs/RESULTS.md,
/// "Between the cameras", has every variant). Guesses elsewhere (façades beside the street)
/// are seeded: they are where the camera saw them, only their range is uncertain.
fn unproject_erp(
    rgb: &ImageF32,
    d: &DepthMap,
    pose: &Pose,
    path: &[(DVec3, DVec3)],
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
            if !(r.is_finite() && r > 0.0 && r <= max_depth) {
                continue;
            }
            let c = d.confidence.data[i];
            if c < 0.05 {
                continue;
            }
            let dir = pose.rotation * erp.pixel_dir(u, v);
            let pos = pose.translation + dir * r as f64;
            if is_propagated_fill(c)
                && path
                    .iter()
                    .any(|&(a, b)| horizontal_distance_to_segment(pos, a, b) < SEED_CORRIDOR_M)
            {
                continue;
            }
            out.push(TimedPoint {
                pos,
                rgb: [rgb.data[i * 3], rgb.data[i * 3 + 1], rgb.data[i * 3 + 2]],
                time,
            });
        }
    }
    out
}

/// The part of a rig plan that the stage which synthesises bridges fixes, and sends to
/// whoever trains on its sets (latched: `/stitch4d/rig_plan` between the nodes, an `Arc`
/// in one process): camera poses, panorama size, camera height and the bridge poses. A
/// trainer cuts its views from this instead of planning the rig again, so bridge indices
/// agree whatever the two sides' settings ([`RigPlan::with_geometry`]).
#[derive(Clone, Debug, PartialEq)]
pub struct RigGeometry {
    /// Training camera poses, trajectory order.
    pub poses: Vec<Pose>,
    /// Size of every panorama of the rig.
    pub erp: Erp,
    /// Camera height above the ground (metres), for the depth's ground prior.
    pub camera_height_m: Option<f64>,
    /// The bridge poses (MVBM plan); empty for methods without bridges.
    pub bridges: Vec<BridgePose>,
}

impl RigGeometry {
    /// Plans the bridges of `poses` (only when `with_bridges`, there are ≥ 2 cameras and
    /// `bridges_per_segment > 0`).
    pub fn plan(
        poses: Vec<Pose>,
        erp: Erp,
        camera_height_m: Option<f64>,
        cfg: &MethodConfig,
        with_bridges: bool,
    ) -> Result<Self, MethodError> {
        check_poses(&poses)?;
        let bridges = if with_bridges && poses.len() >= 2 && cfg.bridges_per_segment > 0 {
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
        let g = Self {
            poses,
            erp,
            camera_height_m: camera_height_m.filter(|h| h.is_finite() && *h > 0.0),
            bridges,
        };
        g.validate()?;
        Ok(g)
    }

    /// Checks a geometry that came from elsewhere (a message): finite poses, a panorama
    /// size, bridges between cameras of the rig at a fraction in (0, 1) with finite poses.
    pub fn validate(&self) -> Result<(), MethodError> {
        check_poses(&self.poses)?;
        if self.erp.width == 0 || self.erp.height == 0 {
            return Err(MethodError::BadInput(format!(
                "rig panoramas of {}x{} px",
                self.erp.width, self.erp.height
            )));
        }
        if let Some(h) = self
            .camera_height_m
            .filter(|h| !(h.is_finite() && *h > 0.0))
        {
            return Err(MethodError::BadInput(format!(
                "camera height {h} m is not a positive number"
            )));
        }
        let n = self.poses.len();
        for (i, b) in self.bridges.iter().enumerate() {
            if b.endpoints.iter().any(|&c| c >= n) || b.endpoints[0] == b.endpoints[1] {
                return Err(MethodError::BadInput(format!(
                    "bridge {i}: endpoints {:?} are not two cameras of the rig of {n}",
                    b.endpoints
                )));
            }
            if !(b.fraction > 0.0 && b.fraction < 1.0) {
                return Err(MethodError::BadInput(format!(
                    "bridge {i}: fraction {} is not inside (0, 1)",
                    b.fraction
                )));
            }
            if !(b.pose.translation.is_finite() && b.pose.rotation.is_finite()) {
                return Err(MethodError::BadInput(format!(
                    "bridge {i}: pose is not finite"
                )));
            }
        }
        Ok(())
    }
}

fn check_poses(poses: &[Pose]) -> Result<(), MethodError> {
    if poses.is_empty() {
        return Err(MethodError::BadInput("rig has no cameras".into()));
    }
    if let Some(c) = poses
        .iter()
        .position(|p| !(p.translation.is_finite() && p.rotation.is_finite()))
    {
        return Err(MethodError::BadInput(format!(
            "camera {c}: pose is not finite"
        )));
    }
    Ok(())
}

/// What is fixed for a rig once its camera poses are known: the [`RigGeometry`] (seam
/// boundaries follow from its poses), and the perspective views the trainer cuts, which
/// are this side's own settings. The offline builder and the live nodes
/// (`nodes::bridge`, `nodes::recon`) prepare every frame set through it, so both paths
/// cut the same views from the same depth.
#[derive(Clone, Debug)]
pub struct RigPlan {
    /// Training camera poses (noised when `pose_noise > 0`), trajectory order.
    pub poses: Vec<Pose>,
    pub bounds: Vec<Boundary>,
    pub bridges: Vec<BridgePose>,
    pub specs: Vec<ViewSpec>,
    /// Where each spec's pixels fall in the rig's panoramas (`specs` order).
    pub samplings: Vec<PinholeSampling>,
    /// The bridge panoramas' views and samplings when `MethodConfig::bridge_view_size`
    /// differs from the real views' size (the same directions); `None`: `specs` and
    /// `samplings` serve bridges too ([`RigPlan::bridge_cut`]).
    pub bridge_cut_own: Option<(Vec<ViewSpec>, Vec<PinholeSampling>)>,
    /// Size of every panorama of the rig.
    pub erp: Erp,
    /// Camera height above the ground (metres), for the depth's ground prior.
    pub camera_height_m: Option<f64>,
    pub init_stride: usize,
    pub init_max_depth: f32,
}

impl RigPlan {
    /// Plans the rig of `poses` (panoramas of `erp`'s size). Bridges are planned only when
    /// `with_bridges` (and there are ≥ 2 cameras and `bridges_per_segment > 0`).
    pub fn new(
        poses: Vec<Pose>,
        erp: Erp,
        camera_height_m: Option<f64>,
        cfg: &MethodConfig,
        with_bridges: bool,
    ) -> Result<Self, MethodError> {
        Self::with_geometry(
            RigGeometry::plan(poses, erp, camera_height_m, cfg, with_bridges)?,
            cfg,
        )
    }

    /// The plan of a rig whose geometry was fixed elsewhere (the bridge stage's, sent):
    /// `cfg` only chooses the views cut from it.
    pub fn with_geometry(g: RigGeometry, cfg: &MethodConfig) -> Result<Self, MethodError> {
        g.validate()?;
        let RigGeometry {
            poses,
            erp,
            camera_height_m,
            bridges,
        } = g;
        let locations: Vec<DVec3> = poses.iter().map(|p| p.translation).collect();
        let bounds = boundaries(&locations);
        let specs_of = |size: usize| {
            let specs = view_set(&ViewSetParams {
                size,
                fov_deg: cfg.view_fov_deg,
                ..ViewSetParams::default()
            })
            .into_iter()
            .filter(|v| cfg.views.keeps(v.kind))
            .collect::<Vec<ViewSpec>>();
            let samplings = specs
                .par_iter()
                .map(|v| PinholeSampling::new(erp.width, erp.height, v.rotation, &v.intrinsics))
                .collect::<Vec<_>>();
            (specs, samplings)
        };
        let (specs, samplings) = specs_of(cfg.view_size);
        let bridge_cut_own = match cfg.bridge_view_size {
            Some(b) if b != cfg.view_size && !bridges.is_empty() => Some(specs_of(b)),
            _ => None,
        };
        Ok(Self {
            poses,
            bounds,
            bridges,
            specs,
            samplings,
            bridge_cut_own,
            erp,
            camera_height_m,
            init_stride: cfg.init_stride,
            init_max_depth: cfg.init_max_depth,
        })
    }

    /// The part of the plan that is sent to the trainer.
    pub fn geometry(&self) -> RigGeometry {
        RigGeometry {
            poses: self.poses.clone(),
            erp: self.erp,
            camera_height_m: self.camera_height_m,
            bridges: self.bridges.clone(),
        }
    }

    pub fn num_cameras(&self) -> usize {
        self.poses.len()
    }

    /// Keeps only the views at `indices` of the plan's view set (in that order), for real
    /// and bridge panoramas alike.
    pub fn keep_views(&mut self, indices: &[usize]) -> Result<(), MethodError> {
        let n = self.specs.len();
        if let Some(&i) = indices.iter().find(|&&i| i >= n) {
            return Err(MethodError::BadInput(format!(
                "view {i} is not in the plan's view set of {n}"
            )));
        }
        let keep = |(specs, samplings): &mut (Vec<ViewSpec>, Vec<PinholeSampling>)| {
            *specs = indices.iter().map(|&i| specs[i]).collect();
            *samplings = indices.iter().map(|&i| samplings[i].clone()).collect();
        };
        let mut own = (
            std::mem::take(&mut self.specs),
            std::mem::take(&mut self.samplings),
        );
        keep(&mut own);
        (self.specs, self.samplings) = own;
        if let Some(b) = &mut self.bridge_cut_own {
            keep(b);
        }
        Ok(())
    }

    /// The view specs and samplings that cut bridge panoramas.
    pub fn bridge_cut(&self) -> (&[ViewSpec], &[PinholeSampling]) {
        match &self.bridge_cut_own {
            Some((s, p)) => (s, p),
            None => (&self.specs, &self.samplings),
        }
    }
}

/// One synchronized frame set's panoramas and dynamic masks, for the cameras present in
/// it (a silent camera is simply absent: `cameras` holds the rig indices, ascending).
#[derive(Clone, Debug)]
pub struct SetImages {
    pub cameras: Vec<usize>,
    pub rgb: Vec<ImageF32>,
    pub masks: Vec<ImageF32>,
    /// Model time of the set.
    pub time: f32,
}

impl SetImages {
    /// Checks the set against its rig: known, ascending cameras, one mask per panorama,
    /// every image the rig's size.
    pub fn validate(&self, plan: &RigPlan) -> Result<(), MethodError> {
        let bad = |m: String| Err(MethodError::BadInput(m));
        if self.cameras.is_empty() {
            return bad("frame set has no cameras".into());
        }
        if self.rgb.len() != self.cameras.len() || self.masks.len() != self.cameras.len() {
            return bad(format!(
                "frame set lists {} cameras but has {} panoramas and {} masks",
                self.cameras.len(),
                self.rgb.len(),
                self.masks.len()
            ));
        }
        if !self.cameras.windows(2).all(|w| w[0] < w[1]) {
            return bad(format!(
                "frame set cameras {:?} not ascending",
                self.cameras
            ));
        }
        if let Some(&c) = self.cameras.iter().find(|&&c| c >= plan.num_cameras()) {
            return bad(format!(
                "camera {c} not in the rig ({} cameras)",
                plan.num_cameras()
            ));
        }
        if !self.time.is_finite() {
            return bad(format!("frame set time {} is not finite", self.time));
        }
        let (w, h) = (plan.erp.width, plan.erp.height);
        for (i, &c) in self.cameras.iter().enumerate() {
            let (p, m) = (&self.rgb[i], &self.masks[i]);
            if p.width != w || p.height != h || p.channels != 3 {
                return bad(format!(
                    "camera {c}: panorama {}x{}x{}, the rig's are {w}x{h}x3",
                    p.width, p.height, p.channels
                ));
            }
            if m.width != w || m.height != h || m.channels != 1 {
                return bad(format!(
                    "camera {c}: mask {}x{}x{}, expected {w}x{h}x1",
                    m.width, m.height, m.channels
                ));
            }
        }
        Ok(())
    }

    fn slot_of(&self, camera: usize) -> Option<usize> {
        self.cameras.iter().position(|&c| c == camera)
    }
}

/// Depth of one frame set (stage 1 of a set's preparation): one map per present camera.
pub fn set_depth(
    plan: &RigPlan,
    set: &SetImages,
    frame_index: usize,
    depth: &dyn DepthProvider,
) -> Result<Vec<DepthMap>, MethodError> {
    set_depth_with_history(plan, set, &[], frame_index, depth)
}

/// `set_depth` with earlier sets of the same rig (newest first) for providers that
/// aggregate over time (`DepthProvider::history_frames`); sets with another camera list are
/// skipped, and at most `history_frames` are passed.
pub fn set_depth_with_history(
    plan: &RigPlan,
    set: &SetImages,
    earlier: &[&SetImages],
    frame_index: usize,
    depth: &dyn DepthProvider,
) -> Result<Vec<DepthMap>, MethodError> {
    set.validate(plan)?;
    let mut history = Vec::new();
    for e in earlier {
        if history.len() >= depth.history_frames() {
            break;
        }
        if e.cameras != set.cameras {
            continue;
        }
        e.validate(plan)?;
        history.push(EarlierFrame {
            images: e.rgb.clone(),
            dynamic_masks: e.masks.iter().cloned().map(Some).collect(),
        });
    }
    let inputs = DepthInputs {
        frame_index: Some(frame_index),
        earlier: history,
        cameras: set
            .cameras
            .iter()
            .enumerate()
            .map(|(i, &c)| DepthCamera {
                pose: plan.poses[c],
                image: set.rgb[i].clone(),
                dynamic_mask: Some(set.masks[i].clone()),
                height_above_ground: plan.camera_height_m,
            })
            .collect(),
    };
    let d = depth.estimate_with_confidence(&inputs)?;
    if d.len() != set.cameras.len() {
        return Err(MethodError::BadInput(format!(
            "depth provider returned {} maps for {} cameras",
            d.len(),
            set.cameras.len()
        )));
    }
    Ok(d)
}

/// Bridge panoramas of one frame set (stage 2, MVBM): every planned bridge whose two
/// endpoint cameras are present, as (bridge index, view), in bridge order.
pub fn set_bridges(
    plan: &RigPlan,
    set: &SetImages,
    depth: &[DepthMap],
    synth: &dyn ViewSynthesizer,
) -> Result<Vec<(usize, BridgeView)>, MethodError> {
    if depth.len() != set.cameras.len() {
        return Err(MethodError::BadInput(format!(
            "{} depth maps for {} cameras",
            depth.len(),
            set.cameras.len()
        )));
    }
    let src = |i: usize| BridgeSource {
        pose: plan.poses[set.cameras[i]],
        image: set.rgb[i].clone(),
        range: depth[i].range.clone(),
        dynamic_mask: Some(set.masks[i].clone()),
        depth_confidence: Some(depth[i].confidence.clone()),
    };
    plan.bridges
        .par_iter()
        .enumerate()
        .filter_map(|(bi, b)| {
            let a = set.slot_of(b.endpoints[0])?;
            let z = set.slot_of(b.endpoints[1])?;
            Some((bi, b, a, z))
        })
        .map(|(bi, b, a, z)| {
            let req = BridgeRequest {
                target: b.pose,
                time: set.time as f64,
                erp: plan.erp,
                sources: vec![src(a), src(z)],
            };
            Ok((bi, synth.synthesize(&req)?))
        })
        .collect()
}

/// The training views and initial points of one prepared frame set.
#[derive(Clone, Debug, Default)]
pub struct SetViews {
    /// Real views, camera-major in `SetImages::cameras` order.
    pub real: Vec<SampleView>,
    /// Bridge views, in bridge order.
    pub bridge_views: Vec<SampleView>,
    /// (rig camera, its depth-unprojected points at this set's time).
    pub points: Vec<(usize, Vec<TimedPoint>)>,
}

/// Views and points of one frame set (stage 3): perspective views cut from every present
/// camera's panorama and every bridge panorama, with δ from the rig's boundaries, and the
/// cameras' depth unprojected to coloured points. `slot` becomes the views' `frame_slot`.
pub fn set_views(
    plan: &RigPlan,
    set: &SetImages,
    depth: &[DepthMap],
    bridges: &[(usize, BridgeView)],
    slot: usize,
) -> Result<SetViews, MethodError> {
    set.validate(plan)?;
    if depth.len() != set.cameras.len() {
        return Err(MethodError::BadInput(format!(
            "{} depth maps for {} cameras",
            depth.len(),
            set.cameras.len()
        )));
    }
    let mut out = SetViews::default();
    for (i, &c) in set.cameras.iter().enumerate() {
        for (camera, image, _) in views_of(
            &set.rgb[i],
            None,
            &plan.poses[c],
            (&plan.specs, &plan.samplings),
        ) {
            let delta = boundary_distance(camera.centre(), &plan.bounds);
            out.real.push(SampleView {
                view: TrainView {
                    camera,
                    time: set.time,
                    image: Arc::new(image),
                    weight_map: None,
                    view_weight: 1.0,
                    synthetic: false,
                },
                location: c,
                frame_slot: slot,
                delta,
            });
        }
    }
    for (bi, bv) in bridges {
        out.bridge_views
            .extend(bridge_views(plan, *bi, bv, set.time, slot)?);
    }
    // β(δ) is a property of the method (seam-aware ones only): `method::mvjom` sets it from
    // δ, so view_weight stays 1 here.
    let path: Vec<(DVec3, DVec3)> = plan
        .poses
        .windows(2)
        .map(|w| (w[0].translation, w[1].translation))
        .collect();
    for (i, &c) in set.cameras.iter().enumerate() {
        out.points.push((
            c,
            unproject_erp(
                &set.rgb[i],
                &depth[i],
                &plan.poses[c],
                &path,
                set.time,
                plan.init_stride,
                plan.init_max_depth,
            ),
        ));
    }
    Ok(out)
}

/// The training views of bridge `bi`'s panorama `bv` (the rig's bridge view specs, cut
/// through the plan's precomputed samplings), at model time `time` in frame slot `slot`.
pub fn bridge_views(
    plan: &RigPlan,
    bi: usize,
    bv: &BridgeView,
    time: f32,
    slot: usize,
) -> Result<Vec<SampleView>, MethodError> {
    let Some(b) = plan.bridges.get(bi) else {
        return Err(MethodError::BadInput(format!(
            "bridge {bi} not in the plan ({} bridges)",
            plan.bridges.len()
        )));
    };
    check_bridge_size(plan, bi, bv)?;
    Ok(
        views_of(&bv.image, Some(&bv.confidence), &b.pose, plan.bridge_cut())
            .into_iter()
            .map(|(camera, image, conf)| SampleView {
                delta: boundary_distance(camera.centre(), &plan.bounds),
                view: TrainView {
                    camera,
                    time,
                    image: Arc::new(image),
                    weight_map: conf.map(Arc::new),
                    view_weight: 1.0,
                    synthetic: true,
                },
                location: plan.num_cameras() + bi,
                frame_slot: slot,
            })
            .collect(),
    )
}

fn check_bridge_size(plan: &RigPlan, bi: usize, bv: &BridgeView) -> Result<(), MethodError> {
    let (w, h) = (plan.erp.width, plan.erp.height);
    let (i, c) = (&bv.image, &bv.confidence);
    if i.width != w || i.height != h || i.channels != 3 || c.width != w || c.height != h {
        return Err(MethodError::BadInput(format!(
            "bridge {bi}: panorama {}x{}x{} with confidence {}x{}, the rig's are {w}x{h}",
            i.width, i.height, i.channels, c.width, c.height
        )));
    }
    Ok(())
}

/// Builds the training set of `scene` from the frames in `frames` (bag frame indices).
/// Bridges are synthesized only when `with_bridges`. Every frame set goes through the
/// same three stages as on the live graph ([`set_depth`], [`set_bridges`],
/// [`set_views`]); only the dynamic masks differ: here each camera's background is the
/// mode over all training frames, live it is causal (`ingest::CausalMasks`).
pub fn build_training_set(
    scene: &SceneFrames,
    frames: &[usize],
    cfg: &MethodConfig,
    depth: &dyn DepthProvider,
    with_bridges: bool,
) -> Result<TrainingSet, MethodError> {
    build_training_set_with(scene, frames, cfg, depth, with_bridges, |_| Ok(()))
}

/// [`build_training_set`] with a change to the rig plan before any view is cut: the
/// fitting benchmark (`eval::fit`) keeps a subset of the view set ([`RigPlan::keep_views`]).
pub fn build_training_set_with(
    scene: &SceneFrames,
    frames: &[usize],
    cfg: &MethodConfig,
    depth: &dyn DepthProvider,
    with_bridges: bool,
    adjust_plan: impl FnOnce(&mut RigPlan) -> Result<(), MethodError>,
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
    if with_bridges && ncam < 2 {
        return Err(MethodError::BadInput(format!(
            "the scene has {ncam} camera: bridge views (stitch4d, no-inter) need ≥ 2 cameras; \
             evaluate without them (`--method per-location --method no-bridge`) or add a camera"
        )));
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
    let first = &scene.frames[frames[0]].cameras[0].rgb;
    let mut plan = RigPlan::new(
        poses,
        Erp::new(first.width, first.height),
        Some(scene.info.camera_height_m),
        cfg,
        with_bridges,
    )?;
    adjust_plan(&mut plan)?;

    // dynamic masks per camera over the training frames only
    let t0 = Instant::now();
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

    let synth = cfg.synthesizer();
    let mut depth_maps: Vec<Vec<DepthMap>> = Vec::with_capacity(frames.len());
    let mut real = Vec::new();
    let mut bridge_views = Vec::new();
    let mut init_points: Vec<Vec<TimedPoint>> = vec![Vec::new(); ncam];
    // the preceding sets, newest first, as the live bridge node keeps them
    let mut history: std::collections::VecDeque<SetImages> = std::collections::VecDeque::new();
    let mut panoramas = Vec::with_capacity(frames.len());
    for (s, &f) in frames.iter().enumerate() {
        let images = SetImages {
            cameras: (0..ncam).collect(),
            rgb: scene.frames[f]
                .cameras
                .iter()
                .map(|c| c.rgb.clone())
                .collect(),
            masks: masks[s].clone(),
            time: frame_times[f],
        };
        let t0 = Instant::now();
        let earlier: Vec<&SetImages> = history.iter().collect();
        let d = set_depth_with_history(&plan, &images, &earlier, f, depth)?;
        timings.depth_s += t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        let b = set_bridges(&plan, &images, &d, &synth)?;
        timings.bridges_s += t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        let v = set_views(&plan, &images, &d, &b, s)?;
        timings.views_s += t0.elapsed().as_secs_f64();
        real.extend(v.real);
        bridge_views.extend(v.bridge_views);
        for (c, pts) in v.points {
            init_points[c].extend(pts);
        }
        depth_maps.push(d);
        panoramas.push(images.rgb.clone());
        if depth.history_frames() > 0 {
            history.push_front(images);
            history.truncate(depth.history_frames());
        }
    }
    let RigPlan {
        poses,
        bounds,
        bridges,
        ..
    } = plan;
    let locations: Vec<DVec3> = poses.iter().map(|p| p.translation).collect();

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
        depth: depth_maps,
        panoramas,
        masks,
        depth_provider: depth.name(),
        timings,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{DQuat, DVec3};

    /// Every `stride`-th pixel from the centre of the first cell, placed at its range along
    /// its own ray with its own colour; unconfident and non-finite pixels are left out.
    #[test]
    fn unproject_erp_places_cell_centres_at_their_range_with_their_colour() {
        let (w, h, stride) = (16, 8, 4);
        let mut rgb = ImageF32::new(w, h, 3);
        let mut range = ImageF32::new(w, h, 1);
        let mut confidence = ImageF32::new(w, h, 1);
        for v in 0..h {
            for u in 0..w {
                rgb.set(u, v, 0, u as f32 / 100.0);
                rgb.set(u, v, 1, v as f32 / 100.0);
                rgb.set(u, v, 2, 0.5);
                range.set(u, v, 0, 1.0 + (u + w * v) as f32);
                confidence.set(u, v, 0, 1.0);
            }
        }
        confidence.set(6, 2, 0, 0.04);
        range.set(10, 6, 0, f32::NAN);
        let pose = Pose::new(DQuat::from_rotation_z(0.3), DVec3::new(1.0, 2.0, 3.0));
        let d = DepthMap { range, confidence };
        let pts = unproject_erp(&rgb, &d, &pose, &[], 0.25, stride, 1e9);
        let want: Vec<(usize, usize)> = [2usize, 6]
            .iter()
            .flat_map(|&v| [2usize, 6, 10, 14].map(|u| (u, v)))
            .filter(|&p| p != (6, 2) && p != (10, 6))
            .collect();
        assert_eq!(pts.len(), want.len());
        let erp = Erp::new(w, h);
        for (p, &(u, v)) in pts.iter().zip(&want) {
            assert_eq!(
                p.rgb,
                [u as f32 / 100.0, v as f32 / 100.0, 0.5],
                "pixel ({u}, {v})"
            );
            let r = 1.0 + (u + w * v) as f64;
            let expect = pose.translation + pose.rotation * erp.pixel_dir(u, v) * r;
            assert!(
                (p.pos - expect).length() < 1e-4,
                "pixel ({u}, {v}): {:?}",
                p.pos
            );
            assert_eq!(p.time, 0.25);
        }
        // a range cap drops what is farther
        let near = unproject_erp(&rgb, &d, &pose, &[], 0.25, stride, 50.0);
        assert_eq!(near.len(), 3, "ranges 35, 43, 47 of row 2 are ≤ 50");
        // the bounds themselves: a range of 0 is no surface, a range at the cap and a
        // confidence of exactly 0.05 are kept
        let mut edge = d.clone();
        edge.range.set(2, 2, 0, 0.0);
        edge.confidence.set(14, 2, 0, 0.05);
        let at_cap = unproject_erp(&rgb, &edge, &pose, &[], 0.25, stride, 47.0);
        let cells: Vec<[f32; 3]> = at_cap.iter().map(|p| p.rgb).collect();
        assert_eq!(
            cells,
            [[0.10, 0.02, 0.5], [0.14, 0.02, 0.5]],
            "(2, 2) dropped for range 0; (10, 2) at range 43 and (14, 2) at the cap 47 with confidence 0.05 kept"
        );
    }

    /// A guessed range (the column propagation's fill, also after bilinear upsampling)
    /// seeds no point within `SEED_CORRIDOR_M` of the camera path; everywhere else, and
    /// measured ranges (here the ground prior's) anywhere, seed as before.
    #[test]
    fn guessed_ranges_seed_no_points_on_the_camera_path() {
        use crate::depth::stereo::{FILL_CONFIDENCE_GROUND, FILL_CONFIDENCE_PROPAGATED};
        let (w, h, r) = (32, 16, 5.0f32);
        let rgb = ImageF32::new(w, h, 3);
        let mut range = ImageF32::new(w, h, 1);
        range.data.fill(r);
        let with = |c: f32| DepthMap {
            range: range.clone(),
            confidence: ImageF32::from_vec(w, h, 1, vec![c; w * h]).unwrap(),
        };
        // the path: from the camera (origin) 10 m along +x
        let path = [(DVec3::ZERO, DVec3::new(10.0, 0.0, 0.0))];
        let erp = Erp::new(w, h);
        // horizontal distance to that segment, from the geometry of this case alone
        let off_path = |d: DVec3| {
            let p = d * r as f64;
            let dist = if p.x >= 0.0 {
                p.y.abs()
            } else {
                p.x.hypot(p.y)
            };
            dist >= SEED_CORRIDOR_M
        };
        let want: Vec<DVec3> = (0..h)
            .flat_map(|v| (0..w).map(move |u| (u, v)))
            .map(|(u, v)| erp.pixel_dir(u, v))
            .filter(|d| off_path(*d))
            .collect();
        assert!(
            !want.is_empty() && want.len() < w * h,
            "the case has both kinds"
        );
        let upsampled = 0.3 * FILL_CONFIDENCE_PROPAGATED + 0.7 * FILL_CONFIDENCE_PROPAGATED;
        for c in [FILL_CONFIDENCE_PROPAGATED, upsampled] {
            let pts = unproject_erp(&rgb, &with(c), &Pose::IDENTITY, &path, 0.0, 1, 1e9);
            assert_eq!(pts.len(), want.len(), "confidence {c}");
            for (p, d) in pts.iter().zip(&want) {
                assert!((p.pos - *d * r as f64).length() < 1e-5);
            }
        }
        // a confidence just off the marker is a measurement: seeded on the path too
        let near = FILL_CONFIDENCE_PROPAGATED + 2e-3;
        for c in [FILL_CONFIDENCE_GROUND, near, 1.0] {
            let pts = unproject_erp(&rgb, &with(c), &Pose::IDENTITY, &path, 0.0, 1, 1e9);
            assert_eq!(pts.len(), w * h, "confidence {c}");
        }
        // no path (one camera): every guess is seeded
        let pts = unproject_erp(
            &rgb,
            &with(FILL_CONFIDENCE_PROPAGATED),
            &Pose::IDENTITY,
            &[],
            0.0,
            1,
            1e9,
        );
        assert_eq!(pts.len(), w * h);
    }

    /// Pose noise: none at 0; otherwise each camera moves exactly noise × spacing in a
    /// seeded direction (the same seed, the same offsets; any other seed bit, others),
    /// its rotation kept.
    #[test]
    fn pose_noise_moves_each_camera_by_noise_times_spacing() {
        let poses = vec![
            Pose::new(DQuat::from_rotation_z(0.2), DVec3::ZERO),
            Pose::new(DQuat::IDENTITY, DVec3::new(10.0, 0.0, 0.0)),
            Pose::new(DQuat::IDENTITY, DVec3::new(20.0, 1.0, 0.0)),
        ];
        assert_eq!(noised_poses(&poses, 10.0, 0.0, 7), poses);
        assert_eq!(noised_poses(&poses, 10.0, -0.1, 7), poses);
        let a = noised_poses(&poses, 10.0, 0.05, 7);
        assert_eq!(a, noised_poses(&poses, 10.0, 0.05, 7));
        for (p, q) in poses.iter().zip(&a) {
            let d = (q.translation - p.translation).length();
            assert!((d - 0.5).abs() < 1e-9, "offset {d}, want 0.05 × 10");
            assert_eq!(q.rotation, p.rotation);
        }
        let dirs = |v: &[Pose]| -> Vec<DVec3> {
            v.iter()
                .zip(&poses)
                .map(|(q, p)| (q.translation - p.translation).normalize())
                .collect()
        };
        assert_ne!(dirs(&a)[0], dirs(&a)[1], "cameras get their own directions");
        for bit in 0..64 {
            let b = noised_poses(&poses, 10.0, 0.05, 7 ^ (1 << bit));
            assert_ne!(dirs(&a), dirs(&b), "seed bit {bit}");
        }
        let twice = noised_poses(&poses, 20.0, 0.05, 7);
        assert!(((twice[1].translation - poses[1].translation).length() - 1.0).abs() < 1e-9);
    }

    fn plan(with_bridges: bool) -> RigPlan {
        let mut cfg = MethodConfig::profile(crate::method::Profile::Ci);
        cfg.view_size = 8;
        let poses = vec![
            Pose::new(DQuat::IDENTITY, DVec3::ZERO),
            Pose::new(DQuat::IDENTITY, DVec3::new(10.0, 0.0, 0.0)),
        ];
        RigPlan::new(poses, Erp::new(16, 8), Some(2.5), &cfg, with_bridges).unwrap()
    }

    fn images(cameras: &[usize]) -> SetImages {
        SetImages {
            cameras: cameras.to_vec(),
            rgb: cameras.iter().map(|_| ImageF32::new(16, 8, 3)).collect(),
            masks: cameras.iter().map(|_| ImageF32::new(16, 8, 1)).collect(),
            time: 0.5,
        }
    }

    fn refused(r: Result<(), MethodError>, want: &str) {
        match r {
            Err(MethodError::BadInput(m)) => assert!(m.contains(want), "{m} (wanted {want})"),
            other => panic!("wanted BadInput({want}), got {other:?}"),
        }
    }

    /// Each rule of a frame set, broken alone, is named; a partial set is fine.
    #[test]
    fn a_frame_set_is_checked_against_its_rig_rule_by_rule() {
        let p = plan(true);
        images(&[0, 1]).validate(&p).unwrap();
        images(&[1]).validate(&p).unwrap();
        refused(images(&[]).validate(&p), "no cameras");
        let mut s = images(&[0, 1]);
        s.rgb.pop();
        refused(s.validate(&p), "2 cameras but has 1 panoramas and 2 masks");
        let mut s = images(&[0, 1]);
        s.masks.pop();
        refused(s.validate(&p), "2 cameras but has 2 panoramas and 1 masks");
        refused(images(&[1, 1]).validate(&p), "not ascending");
        refused(images(&[1, 0]).validate(&p), "not ascending");
        refused(
            images(&[0, 2]).validate(&p),
            "camera 2 not in the rig (2 cameras)",
        );
        let mut s = images(&[0]);
        s.time = f32::NAN;
        refused(s.validate(&p), "not finite");
        for (w, h, c, want) in [
            (15, 8, 3, "panorama 15x8x3"),
            (16, 9, 3, "panorama 16x9x3"),
            (16, 8, 1, "panorama 16x8x1"),
        ] {
            let mut s = images(&[0, 1]);
            s.rgb[1] = ImageF32::new(w, h, c);
            refused(s.validate(&p), &format!("camera 1: {want}"));
        }
        for (w, h, c, want) in [
            (15, 8, 1, "mask 15x8x1"),
            (16, 9, 1, "mask 16x9x1"),
            (16, 8, 3, "mask 16x8x3"),
        ] {
            let mut s = images(&[0, 1]);
            s.masks[0] = ImageF32::new(w, h, c);
            refused(s.validate(&p), &format!("camera 0: {want}"));
        }
        // a camera's slot is its place among the present cameras
        assert_eq!(images(&[1]).slot_of(1), Some(0));
        assert_eq!(images(&[1]).slot_of(0), None);
        assert_eq!(images(&[0, 1]).slot_of(1), Some(1));
    }

    #[test]
    fn bridge_panoramas_are_checked_and_located_after_the_cameras() {
        let p = plan(true);
        let nb = p.bridges.len();
        assert!(nb >= 2, "{nb} bridges");
        let bv = |w, h, c, cw, ch| BridgeView {
            image: ImageF32::new(w, h, c),
            confidence: ImageF32::new(cw, ch, 1),
        };
        check_bridge_size(&p, 0, &bv(16, 8, 3, 16, 8)).unwrap();
        for (v, want) in [
            (bv(15, 8, 3, 16, 8), "panorama 15x8x3 with confidence 16x8"),
            (bv(16, 9, 3, 16, 8), "panorama 16x9x3"),
            (bv(16, 8, 1, 16, 8), "panorama 16x8x1"),
            (bv(16, 8, 3, 15, 8), "panorama 16x8x3 with confidence 15x8"),
            (bv(16, 8, 3, 16, 9), "panorama 16x8x3 with confidence 16x9"),
        ] {
            refused(check_bridge_size(&p, 3, &v), &format!("bridge 3: {want}"));
        }
        let set = images(&[0, 1]);
        let depth: Vec<DepthMap> = (0..2)
            .map(|_| {
                let mut range = ImageF32::new(16, 8, 1);
                range.data.fill(5.0);
                DepthMap {
                    range,
                    confidence: ImageF32::new(16, 8, 1),
                }
            })
            .collect();
        let bridges: Vec<(usize, BridgeView)> =
            (0..nb).map(|bi| (bi, bv(16, 8, 3, 16, 8))).collect();
        let out = set_views(&p, &set, &depth, &bridges, 7).unwrap();
        let per = p.specs.len();
        assert_eq!(out.real.len(), 2 * per);
        assert_eq!(out.bridge_views.len(), nb * per);
        for (k, v) in out.real.iter().enumerate() {
            assert_eq!((v.location, v.frame_slot), (k / per, 7));
            assert!(!v.view.synthetic);
        }
        for (k, v) in out.bridge_views.iter().enumerate() {
            assert_eq!(
                v.location,
                2 + k / per,
                "bridge {} after the 2 cameras",
                k / per
            );
            assert!(v.view.synthetic && v.view.weight_map.is_some());
        }
        refused(
            set_views(&p, &set, &depth[..1], &bridges, 7).map(|_| ()),
            "1 depth maps for 2 cameras",
        );
        let mut bad = bridges.clone();
        bad[0].0 = nb;
        refused(
            set_views(&p, &set, &depth, &bad, 7).map(|_| ()),
            &format!("bridge {nb} not in the plan ({nb} bridges)"),
        );
    }

    /// The bounds of a training set's inputs, each at its edge.
    #[test]
    fn a_training_set_needs_three_frames_of_the_bag_and_enough_cameras() {
        let dir = tempfile::tempdir().unwrap();
        let (_, scene) = crate::method::test_scene::tiny_scene(dir.path(), 4);
        let n = scene.frames.len();
        let mut cfg = MethodConfig::profile(crate::method::Profile::Ci);
        cfg.view_size = 8;
        let depth = crate::depth::SphericalSweepStereo::default();
        let build = |s: &SceneFrames, f: &[usize], bridges: bool| {
            build_training_set(s, f, &cfg, &depth, bridges).map(|_| ())
        };
        refused(
            build(&scene, &[0, 1], true),
            "2 training frames: dynamic masks need ≥ 3",
        );
        let ts = build_training_set(&scene, &[0, 1, 3], &cfg, &depth, true).unwrap();
        // model time of a frame: its index over the clip; each stage's time is counted
        assert_eq!(ts.frame_times, [0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0]);
        let times: Vec<f32> = ts.real.iter().map(|v| v.view.time).collect();
        assert!(times.contains(&0.0) && times.contains(&(1.0 / 3.0)) && times.contains(&1.0));
        assert!(!times.contains(&(2.0 / 3.0)), "frame 2 is not trained on");
        let t = &ts.timings;
        assert!(
            t.depth_s > 0.0 && t.bridges_s > 0.0 && t.views_s > 0.0,
            "{t:?}"
        );
        // the spacing scales the pose noise: the scene's, else the first two cameras'
        // distance, else 1 m
        let dist = ts.locations[0].distance(ts.locations[1]);
        assert_eq!(ts.spacing_m, scene.info.spacing_m);
        let mut unspaced = scene.clone();
        unspaced.info.spacing_m = 0.0;
        let ts0 = build_training_set(&unspaced, &[0, 1, 2], &cfg, &depth, false).unwrap();
        assert!(
            (ts0.spacing_m - dist).abs() < 1e-9 && dist > 1.0,
            "{} vs {dist}",
            ts0.spacing_m
        );
        let mut wide = scene.clone();
        wide.info.spacing_m = 3.0 * dist;
        let ts3 = build_training_set(&wide, &[0, 1, 2], &cfg, &depth, false).unwrap();
        assert_eq!(ts3.spacing_m, 3.0 * dist);
        let mut short = scene.clone();
        short.frames[1].cameras.pop();
        refused(
            build(&short, &[0, 1, 2], false),
            "frame 1 has 1 cameras, scene info says 2",
        );
        build(&scene, &[0, 1, n - 1], false).unwrap();
        refused(
            build(&scene, &[0, 1, n], true),
            &format!("training frame {n} not in the bag ({n} frames)"),
        );
        // one camera: fine alone, not with bridges
        let mut one = scene.clone();
        one.info.num_cameras = 1;
        for fs in &mut one.frames {
            fs.cameras.truncate(1);
        }
        one.info.spacing_m = 0.0;
        let ts1 = build_training_set(&one, &[0, 1, 2], &cfg, &depth, false).unwrap();
        assert_eq!(ts1.spacing_m, 1.0, "one camera, no spacing given: 1 m");
        refused(build(&one, &[0, 1, 2], true), "the scene has 1 camera");
        let mut none = scene.clone();
        none.info.num_cameras = 0;
        refused(build(&none, &[0, 1, 2], false), "scene has no cameras");
    }
}

//! Owns turning a generated `scene::Scene` into a scene bag — the offline stand-in for a
//! recorded camera network — and the presets of the bundled bags in `bags/`.
//! Does not own rendering (`scene`) or the bag layout (`bag::scene_bag`).
//!
//! Per frame (stamp = frame time in ns): every camera's ERP and pose on the training
//! topics, its range and dynamic mask on `/gt/...`, then every evaluation view of that
//! frame on `/eval/views`, each followed by its dynamic mask on `/gt/eval/dynamic_mask`
//! (with the ground truth). Deterministic: the same options write byte-identical bags.

use crate::bag::scene_bag::SceneBagWriter;
use crate::bag::BagError;
use crate::geometry::Pose;
use crate::img::ImageF32;
use crate::msgs::convert::rgb8_image;
use crate::msgs::geometry_msgs;
use crate::msgs::sensor_msgs::CameraInfo;
use crate::msgs::std_msgs::Header;
use crate::msgs::stitch4d::{EvalView, SceneInfo, CONDITION_SEEN, CONDITION_TRAJECTORY};
use crate::scene::{
    Area, EvalCondition, EvalParams, EvalViewpoint, Scene, SceneError, SceneParams,
};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Errors from writing a synthetic scene bag.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// Occurs when scene parameters are out of range.
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// Occurs when the bag cannot be written.
    #[error(transparent)]
    Bag(#[from] BagError),
    /// Occurs when a rendered image cannot be converted to a message.
    #[error("cannot encode {what}: {msg}")]
    Encode { what: String, msg: String },
}

/// What to generate: the scene, its capture and the evaluation views.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SceneOptions {
    pub scene: SceneParams,
    pub eval: EvalParams,
    /// Write `/gt/*` depth and masks (default true).
    pub ground_truth: bool,
    /// Write `/eval/views` (default true).
    pub eval_views: bool,
    /// Supersampling of the evaluation views (default: the scene's).
    pub eval_supersample: Option<usize>,
    /// Evaluation views only on every n-th frame (default 1: all; a long stream for
    /// online evaluation stays small with e.g. 10).
    pub eval_every: usize,
}

impl Default for SceneOptions {
    fn default() -> Self {
        Self {
            scene: SceneParams::default(),
            eval: EvalParams::default(),
            ground_truth: true,
            eval_views: true,
            eval_supersample: None,
            eval_every: 1,
        }
    }
}

/// The bundled mini suite (`bags/`): one scene per U-S4D area, 2 cameras 10 m apart,
/// 10 frames at 10 fps, 256×128 panoramas, 96 px evaluation views with 4 headings.
/// Regenerate with `stitch4d synth --preset mini --out-dir bags`.
pub fn mini_preset() -> Vec<(String, SceneOptions)> {
    mini_scenes(1)
}

/// The mini suite's capture of every area with scene seed `seed`, named
/// `<area>_s<seed>.mcap`: seed 1 is the bundled set ([`mini_preset`]), seed 2 the
/// untuned twins `stitch4d eval --suite mini` generates (U-S4D's second scene per area).
pub fn mini_scenes(seed: u64) -> Vec<(String, SceneOptions)> {
    [Area::Intersection, Area::Residential, Area::Arterial]
        .into_iter()
        .map(|area| {
            let opts = SceneOptions {
                scene: SceneParams {
                    area,
                    seed,
                    erp_width: 256,
                    erp_height: 128,
                    ..SceneParams::default()
                },
                eval: EvalParams {
                    size: 96,
                    ..EvalParams::default()
                },
                ..SceneOptions::default()
            };
            (format!("{}_s{seed}.mcap", area.name()), opts)
        })
        .collect()
}

/// The `SceneInfo` message describing a generated scene.
pub fn scene_info(scene: &Scene) -> SceneInfo {
    let p = scene.params();
    let poses = scene.camera_poses();
    SceneInfo {
        area: p.area.name().to_string(),
        seed: p.seed,
        num_cameras: poses.len() as u32,
        camera_names: (0..poses.len())
            .map(crate::bag::scene_bag::camera_name)
            .collect(),
        spacing_m: p.spacing_m,
        camera_height_m: p.camera_height_m,
        fps: p.fps,
        frames: p.frames as u32,
        erp_width: p.erp_width as u32,
        erp_height: p.erp_height as u32,
        camera_poses: poses.iter().map(geometry_msgs::Pose::from).collect(),
    }
}

/// Frame time in nanoseconds (exact for the usual fps).
pub fn frame_stamp_ns(scene: &Scene, frame: usize) -> u64 {
    (scene.frame_time(frame) * 1e9).round() as u64
}

/// Renders one evaluation view and wraps it as an `EvalView` message; also returns the
/// view's ground-truth dynamic mask (for `/gt/eval/dynamic_mask`).
pub fn eval_view_message(
    scene: &Scene,
    vp: &EvalViewpoint,
    viewpoint_index: usize,
    frame: usize,
    supersample: usize,
) -> Result<(EvalView, ImageF32), SynthError> {
    let t = scene.frame_time(frame);
    let stamp = frame_stamp_ns(scene, frame);
    let render = scene.render_pinhole(&vp.camera, t, supersample);
    let header = Header::new(stamp, crate::bag::scene_bag::WORLD_FRAME);
    let image = rgb8_image(header.clone(), &render.rgb).map_err(|e| SynthError::Encode {
        what: "evaluation view".into(),
        msg: e.to_string(),
    })?;
    let view = EvalView {
        header: header.clone(),
        condition: match vp.condition {
            EvalCondition::Trajectory => CONDITION_TRAJECTORY,
            EvalCondition::Seen => CONDITION_SEEN,
        }
        .to_string(),
        frame: frame as u32,
        viewpoint: viewpoint_index as u32,
        segment: vp.segment as u32,
        offset_m: vp.offset_m,
        heading: vp.heading as u32,
        camera_info: CameraInfo::from_pinhole(header, &vp.camera.intrinsics),
        pose: geometry_msgs::Pose::from(&vp.camera.pose),
        image,
    };
    Ok((view, render.dynamic_mask))
}

/// Numbers each distinct (condition, segment, offset) position once, in order.
fn viewpoint_indices(vps: &[EvalViewpoint]) -> Vec<usize> {
    let mut keys: Vec<(EvalCondition, usize, i64)> = Vec::new();
    vps.iter()
        .map(|v| {
            let k = (v.condition, v.segment, (v.offset_m * 1000.0).round() as i64);
            let same_cond = keys.iter().filter(|x| x.0 == k.0);
            match same_cond.clone().position(|x| *x == k) {
                Some(i) => i,
                None => {
                    let i = same_cond.count();
                    keys.push(k);
                    i
                }
            }
        })
        .collect()
}

/// Summary of a written bag.
#[derive(Clone, Debug, Serialize)]
pub struct SynthReport {
    pub path: PathBuf,
    pub frames: usize,
    pub cameras: usize,
    pub eval_views: usize,
    pub bytes: u64,
    pub seconds: f64,
}

/// Generates the scene of `opts` and writes its bag to `path` (atomically). `progress`
/// is told after each rendered image (camera panoramas and evaluation views).
pub fn write_scene_bag(
    opts: &SceneOptions,
    path: &Path,
    progress: &dyn Fn(u64),
) -> Result<SynthReport, SynthError> {
    let start = std::time::Instant::now();
    let scene = Scene::try_new(&opts.scene)?;
    let p = scene.params().clone();
    let poses: Vec<Pose> = scene.camera_poses();
    let vps = if opts.eval_views {
        scene.eval_viewpoints(&opts.eval)
    } else {
        Vec::new()
    };
    let vp_index = viewpoint_indices(&vps);
    let eval_ss = opts.eval_supersample.unwrap_or(p.supersample);
    let mut writer = SceneBagWriter::create(path, &scene_info(&scene))?;
    let mut eval_count = 0;
    for f in 0..p.frames {
        let t = scene.frame_time(f);
        let stamp = frame_stamp_ns(&scene, f);
        for (cam, pose) in poses.iter().enumerate() {
            let r = scene.render_erp(pose, t, p.erp(), p.supersample);
            writer.write_camera(cam, stamp, &r.rgb, pose)?;
            if opts.ground_truth {
                writer.write_ground_truth(cam, stamp, &r.depth, &r.dynamic_mask)?;
            }
            progress(1);
        }
        if f % opts.eval_every.max(1) != 0 {
            continue;
        }
        for (vp, &vi) in vps.iter().zip(&vp_index) {
            let (msg, mask) = eval_view_message(&scene, vp, vi, f, eval_ss)?;
            writer.write_eval_view(&msg)?;
            if opts.ground_truth {
                writer.write_eval_mask(eval_count, stamp, &mask)?;
            }
            eval_count += 1;
            progress(1);
        }
    }
    let out = writer.finish()?;
    let bytes = std::fs::metadata(&out).map(|m| m.len()).unwrap_or(0);
    Ok(SynthReport {
        path: out,
        frames: p.frames,
        cameras: poses.len(),
        eval_views: eval_count,
        bytes,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// Number of images `write_scene_bag` renders (for progress bars).
pub fn image_count(opts: &SceneOptions) -> Result<u64, SynthError> {
    let scene = Scene::try_new(&opts.scene)?;
    let vps = if opts.eval_views {
        scene.eval_viewpoints(&opts.eval).len()
    } else {
        0
    };
    let eval_frames = opts.scene.frames.div_ceil(opts.eval_every.max(1));
    Ok((opts.scene.frames * scene.camera_poses().len() + eval_frames * vps) as u64)
}

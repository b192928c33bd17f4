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
pub struct SynthOptions {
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

impl Default for SynthOptions {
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
pub fn mini_preset() -> Vec<(String, SynthOptions)> {
    mini_scenes(1)
}

/// The mini suite's capture of every area with scene seed `seed`, named
/// `<area>_s<seed>.mcap`: seed 1 is the bundled set ([`mini_preset`]), seed 2 the
/// untuned twins `stitch4d eval --suite mini` generates (U-S4D's second scene per area).
pub fn mini_scenes(seed: u64) -> Vec<(String, SynthOptions)> {
    [Area::Intersection, Area::Residential, Area::Arterial]
        .into_iter()
        .map(|area| {
            let opts = SynthOptions {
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
                ..SynthOptions::default()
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
    opts: &SynthOptions,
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
pub fn image_count(opts: &SynthOptions) -> Result<u64, SynthError> {
    let scene = Scene::try_new(&opts.scene)?;
    let vps = if opts.eval_views {
        scene.eval_viewpoints(&opts.eval).len()
    } else {
        0
    };
    let eval_frames = opts.scene.frames.div_ceil(opts.eval_every.max(1));
    Ok((opts.scene.frames * scene.camera_poses().len() + eval_frames * vps) as u64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bag::ground_truth::EvalViewReader;
    use crate::training_reader::TrainingReader;

    fn tiny() -> SynthOptions {
        SynthOptions {
            scene: SceneParams {
                erp_width: 32,
                erp_height: 16,
                frames: 2,
                supersample: 1,
                spacing_m: 3.0,
                ..SceneParams::default()
            },
            eval: EvalParams {
                size: 8,
                headings: 2,
                ..EvalParams::default()
            },
            ..SynthOptions::default()
        }
    }

    #[test]
    fn writes_a_readable_deterministic_bag() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a.mcap");
        let b = dir.path().join("b.mcap");
        let opts = tiny();
        let ra = write_scene_bag(&opts, &a, &|_| {}).unwrap();
        write_scene_bag(&opts, &b, &|_| {}).unwrap();
        assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
        // 2 positions strictly between cameras 3 m apart, 2 headings; 2 cameras × 2 headings seen
        assert_eq!(ra.eval_views, 2 * (2 * 2 + 2 * 2));
        assert_eq!(image_count(&opts).unwrap(), 2 * (2 + 8));
        // evaluation views on every 2nd frame: frame 0 only
        let sparse = SynthOptions {
            eval_every: 2,
            ..tiny()
        };
        let c = dir.path().join("c.mcap");
        let rc = write_scene_bag(&sparse, &c, &|_| {}).unwrap();
        assert_eq!(rc.eval_views, 2 * 2 + 2 * 2);
        assert_eq!(image_count(&sparse).unwrap(), 2 * 2 + 8);
        let frames: Vec<u32> = EvalViewReader::open(&c)
            .unwrap()
            .map(|v| v.unwrap().frame)
            .collect();
        assert!(
            !frames.is_empty() && frames.iter().all(|&f| f == 0),
            "{frames:?}"
        );
        let reader = TrainingReader::open(&a).unwrap();
        assert_eq!(reader.info().num_cameras, 2);
        let sets: Vec<_> = reader.collect::<Result<Vec<_>, _>>().unwrap();
        assert_eq!(sets.len(), 2);
        assert_eq!(sets[1].stamp_ns, 100_000_000);
        let views: Vec<_> = EvalViewReader::open(&a)
            .unwrap()
            .collect::<Result<Vec<_>, _>>()
            .unwrap();
        assert_eq!(views.len(), ra.eval_views);
        let traj: Vec<_> = views
            .iter()
            .filter(|v| v.condition == "trajectory")
            .collect();
        let max_vp = traj.iter().map(|v| v.viewpoint).max().unwrap();
        assert_eq!(max_vp, 1);
        assert!(traj.iter().all(|v| v.offset_m > 0.0 && v.offset_m < 3.0));
    }

    /// Each evaluation view's dynamic mask is written after it, names its view and is the
    /// generator's own mask of that view; the protocol's reader attaches it; without
    /// ground truth none is written.
    #[test]
    fn evaluation_views_carry_their_dynamic_masks() {
        let dir = tempfile::tempdir().unwrap();
        let opts = SynthOptions {
            eval: EvalParams {
                size: 24,
                headings: 4,
                ..EvalParams::default()
            },
            ..tiny()
        };
        let a = dir.path().join("a.mcap");
        write_scene_bag(&opts, &a, &|_| {}).unwrap();
        let views = crate::eval::protocol::read_eval_views(&a).unwrap();
        let scene = Scene::try_new(&opts.scene).unwrap();
        let vps = scene.eval_viewpoints(&opts.eval);
        let mut set = 0;
        for (i, v) in views.iter().enumerate() {
            let vp = &vps[i % vps.len()];
            let r = scene.render_pinhole(&vp.camera, scene.frame_time(v.frame), 1);
            let m = v.dynamic_mask.as_ref().expect("every view has its mask");
            assert_eq!(m.data, r.dynamic_mask.data, "view {i}");
            set += m.data.iter().filter(|&&x| x == 1.0).count();
        }
        assert!(set > 0, "some agent is in view");
        let b = dir.path().join("b.mcap");
        let no_gt = SynthOptions {
            ground_truth: false,
            ..opts
        };
        write_scene_bag(&no_gt, &b, &|_| {}).unwrap();
        let views = crate::eval::protocol::read_eval_views(&b).unwrap();
        assert!(!views.is_empty() && views.iter().all(|v| v.dynamic_mask.is_none()));
    }

    /// A mask naming no view, of the wrong size, or a second one for a view: the reader
    /// refuses the bag naming the view and the fault.
    #[test]
    fn bad_evaluation_masks_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let opts = tiny();
        let scene = Scene::try_new(&opts.scene).unwrap();
        let vp = scene.eval_viewpoints(&opts.eval).remove(0);
        let (view, mask) = eval_view_message(&scene, &vp, 0, 0, 1).unwrap();
        let cases: [(&str, usize, ImageF32); 3] = [
            ("a dynamic mask for view 7 of 1", 7, mask.clone()),
            (
                "dynamic mask 5x5 but the view is 8x8",
                0,
                ImageF32::new(5, 5, 1),
            ),
            ("a second dynamic mask", 0, mask.clone()),
        ];
        for (k, (want, index, m)) in cases.into_iter().enumerate() {
            let path = dir.path().join(format!("bad{k}.mcap"));
            let mut w = SceneBagWriter::create(&path, &scene_info(&scene)).unwrap();
            for (cam, pose) in scene.camera_poses().iter().enumerate() {
                let r = scene.render_erp(pose, 0.0, scene.params().erp(), 1);
                w.write_camera(cam, 0, &r.rgb, pose).unwrap();
            }
            w.write_eval_view(&view).unwrap();
            if k == 2 {
                w.write_eval_mask(0, 0, &mask).unwrap();
            }
            w.write_eval_mask(index, 0, &m).unwrap();
            w.finish().unwrap();
            let err = crate::eval::protocol::read_eval_views(&path).unwrap_err();
            let text = err.to_string();
            assert!(
                text.contains(want) && text.contains("evaluation view"),
                "{text}"
            );
        }
    }
}

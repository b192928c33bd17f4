//! Owns live evaluation: scoring a *running* reconstruction node from outside, over its
//! render requests, the way [`super::online`] scores the engine inside one process. It is
//! the logic of the demo's render client (`stitch4d live-eval`); the transport is the
//! caller's (DDS in the CLI, plain calls in the tests): this module says which views to
//! ask for at a checkpoint, turns each into a `RenderRequest`, and scores the answers
//! against the bag's evaluation views.
//!
//! The evaluation views are ground truth (`/gt`): they are read here, by the observer,
//! and never reach the nodes, which see only the camera topics the replay publishes.
//!
//! **Which frames.** At a checkpoint the node's status (`/stitch4d/status`) gives the
//! scene-time bounds of the frames in its window; every bag frame stamped inside them
//! (± [`STAMP_TOLERANCE_NS`], the sync's largest spread) is asked for, with every
//! evaluation view of it (`window` scope); `now` is the newest such frame with views of a
//! condition, as in `eval --online`. Answers arrive as rgb8, so a render is scored after
//! 8-bit quantisation (its noise, (1/255)²/12, costs ≈ 0.002 dB at 25 dB).

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;

use super::lpips::Lpips;
use super::online::{AnytimePoint, ConditionCells};
use super::protocol::{
    read_eval_views, view_and_region_metrics, CellMetrics, Condition, EvalSample, ProtocolError,
    ViewMetrics,
};
use crate::img::ImageF32;
use crate::method::read_scene;
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::geometry_msgs::Pose as PoseMsg;
use crate::msgs::stitch4d::RenderRequest;

/// Bag frames stamped this close outside the node's window bounds still count as in it
/// (the bridge node's default ApproximateTime max interval).
pub const STAMP_TOLERANCE_NS: u64 = 50_000_000;

/// A bag's evaluation views and frame stamps: what the client asks for.
#[derive(Clone, Debug)]
pub struct LiveViews {
    /// The bag's file stem.
    pub scene: String,
    pub evals: Vec<EvalSample>,
    /// Stamp of each bag frame (index = `EvalSample::frame`).
    pub stamps_ns: Vec<u64>,
}

impl LiveViews {
    /// Reads the frames' stamps and the evaluation views of `bag`; a bag without
    /// evaluation views (a real recording) is refused: live scoring needs ground truth.
    pub fn read(bag: &Path) -> Result<Self, ProtocolError> {
        let scene = read_scene(bag)?;
        let evals = read_eval_views(bag)?;
        let stamps_ns: Vec<u64> = scene.frames.iter().map(|f| f.stamp_ns).collect();
        Self::new(scene.name, evals, stamps_ns).map_err(|detail| ProtocolError::Missing {
            path: bag.display().to_string(),
            detail,
        })
    }

    /// Checks that every view names a frame of the bag.
    pub fn new(scene: String, evals: Vec<EvalSample>, stamps_ns: Vec<u64>) -> Result<Self, String> {
        if evals.is_empty() {
            return Err(
                "no evaluation views (/gt): live scoring needs ground truth; \
                 score a recording with `stitch4d eval --rig …` (temporal split) instead"
                    .into(),
            );
        }
        if let Some(e) = evals.iter().find(|e| e.frame >= stamps_ns.len()) {
            return Err(format!(
                "an evaluation view of frame {} but the bag has {} frames",
                e.frame,
                stamps_ns.len()
            ));
        }
        Ok(Self {
            scene,
            evals,
            stamps_ns,
        })
    }

    /// Bag frames stamped within [start, end] (± [`STAMP_TOLERANCE_NS`]), ascending.
    pub fn frames_within(&self, start_ns: u64, end_ns: u64) -> Vec<usize> {
        let lo = start_ns.saturating_sub(STAMP_TOLERANCE_NS);
        let hi = end_ns.saturating_add(STAMP_TOLERANCE_NS);
        (0..self.stamps_ns.len())
            .filter(|&f| (lo..=hi).contains(&self.stamps_ns[f]))
            .collect()
    }

    /// Indices (into `evals`) of every evaluation view of `frames`.
    pub fn views_of(&self, frames: &[usize]) -> Vec<usize> {
        (0..self.evals.len())
            .filter(|&i| frames.contains(&self.evals[i].frame))
            .collect()
    }

    /// The render request of view `view`: its pinhole camera (ROS principal point: pixel
    /// centres at integers, ours at +0.5) at its frame's stamp.
    pub fn request(&self, view: usize, id: u64) -> RenderRequest {
        let e = &self.evals[view];
        let k = &e.camera.intrinsics;
        RenderRequest {
            id,
            scene_time: Time::from_nanos(self.stamps_ns[e.frame]),
            pose: PoseMsg::from(&e.camera.pose),
            projection: RenderRequest::PROJECTION_PINHOLE,
            width: k.width as u32,
            height: k.height as u32,
            fx: k.fx,
            fy: k.fy,
            cx: k.cx - 0.5,
            cy: k.cy - 0.5,
            want_depth: false,
            deadline_ms: 0,
            image_format: String::new(),
            jpeg_quality: 0,
        }
    }
}

/// The cells of one checkpoint: `[window, now]`, each `[trajectory, seen]` (a cell is
/// absent when no answered view of the scope has the condition; its dynamic part when
/// none of them has enough moving pixels).
pub type ScopeCells = [[ConditionCells; 2]; 2];

/// Scores the answered renders (`renders`: view index → image) of the frames `frames`
/// (see the module docs for the scopes): each view once, whole and — with a ground-truth
/// mask of enough moving pixels — its dynamic region (`regions::dynamic_region_metrics`).
pub fn score_checkpoint(
    views: &LiveViews,
    frames: &[usize],
    renders: &BTreeMap<usize, ImageF32>,
    lpips: Option<&Lpips>,
) -> Result<ScopeCells, ProtocolError> {
    let mut scored: BTreeMap<usize, (ViewMetrics, Option<ViewMetrics>)> = BTreeMap::new();
    for (&v, img) in renders {
        let e = &views.evals[v];
        if frames.contains(&e.frame) {
            let m = view_and_region_metrics(img, &e.image, e.dynamic_mask.as_ref(), lpips)?;
            scored.insert(v, m);
        }
    }
    let mut out: ScopeCells = Default::default();
    for (k, cond) in Condition::ALL.into_iter().enumerate() {
        let of = |fs: &[usize]| -> ConditionCells {
            let of_scope: Vec<&(ViewMetrics, Option<ViewMetrics>)> = scored
                .iter()
                .filter(|(&v, _)| {
                    views.evals[v].condition == cond && fs.contains(&views.evals[v].frame)
                })
                .map(|(_, m)| m)
                .collect();
            let whole: Vec<ViewMetrics> = of_scope.iter().map(|m| m.0).collect();
            let dynamic: Vec<ViewMetrics> = of_scope.iter().filter_map(|m| m.1).collect();
            ConditionCells {
                whole: CellMetrics::mean_of(&whole),
                dynamic: CellMetrics::mean_of(&dynamic),
            }
        };
        out[0][k] = of(frames);
        let newest = frames.iter().rev().find(|&&f| {
            views
                .evals
                .iter()
                .any(|e| e.condition == cond && e.frame == f)
        });
        if let Some(&f) = newest {
            out[1][k] = of(&[f]);
        }
    }
    Ok(out)
}

/// What the node reported last before a checkpoint (`stitch4d/msg/ReconStatus`).
#[derive(Clone, Copy, Debug, Default, Serialize, PartialEq)]
pub struct NodeState {
    pub step: u64,
    pub gaussians: u32,
    pub frames_received: u64,
    /// Sets at least one step trained ("in the model").
    pub frames_trained: u64,
    pub frames_dropped: u64,
    pub frames_in_window: u32,
    pub window_start_ns: u64,
    pub window_end_ns: u64,
    pub latency_ms: f64,
    pub step_ms: f64,
    /// The node's latency from ingest's receipt of a set to its first training step and
    /// to its first render, p50 / p99 (ms; `nodes::latency`).
    pub model_latency_ms: [f64; 2],
    pub render_latency_ms: [f64; 2],
}

/// The requests of one checkpoint and what came of them.
#[derive(Clone, Debug, Default, Serialize)]
pub struct CheckpointRequests {
    /// Client clock (s since it started).
    pub seconds: f64,
    /// The node's last status before the checkpoint (`None`: none heard yet).
    pub node: Option<NodeState>,
    pub frames: Vec<usize>,
    pub asked: usize,
    pub answered_ok: usize,
    /// Refusals (status code and message), at most 5 kept.
    pub refused: Vec<(u8, String)>,
    pub refused_count: usize,
    /// No answer within the request timeout.
    pub lost: usize,
    /// Wall time to ask for and receive the checkpoint's views (s).
    pub duration_s: f64,
    /// Optimisation steps of the snapshots that answered (min, max).
    pub model_steps: (u64, u64),
}

impl CheckpointRequests {
    /// Counts a refused (or unusable) answer, keeping the first 5 reasons.
    pub fn refuse(&mut self, status: u8, message: String) {
        self.refused_count += 1;
        if self.refused.len() < 5 {
            self.refused.push((status, message));
        }
    }
}

/// The two anytime points (`window`, `now`) of a checkpoint.
pub fn anytime_points(
    views: &LiveViews,
    method: &str,
    req: &CheckpointRequests,
    cells: &ScopeCells,
) -> Vec<AnytimePoint> {
    let node = req.node.unwrap_or_default();
    ["window", "now"]
        .into_iter()
        .zip(cells)
        .map(|(scope, [trajectory, seen])| AnytimePoint {
            scene: views.scene.clone(),
            method: method.into(),
            setting: "full".into(),
            scope: scope.into(),
            seconds: req.seconds,
            steps: req.model_steps.1,
            frames_seen: node.frames_trained as usize,
            frames_in_pool: node.frames_in_window as usize,
            gaussians: node.gaussians as usize,
            engine_mib: None,
            rss_mib: None,
            trajectory: trajectory.whole,
            seen: seen.whole,
            trajectory_dynamic: trajectory.dynamic,
            seen_dynamic: seen.dynamic,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Pinhole, PinholeCamera, Pose};

    fn sample(cond: Condition, frame: usize, value: f32) -> EvalSample {
        EvalSample {
            condition: cond,
            frame,
            viewpoint: 0,
            segment: 0,
            heading: 0,
            offset_m: 0.0,
            camera: PinholeCamera {
                intrinsics: Pinhole {
                    width: 8,
                    height: 4,
                    fx: 4.0,
                    fy: 4.5,
                    cx: 4.0,
                    cy: 2.0,
                },
                pose: Pose::new(glam::DQuat::IDENTITY, glam::DVec3::new(1.0, 2.0, 3.0)),
            },
            image: ImageF32::from_vec(8, 4, 3, vec![value; 96]).unwrap(),
            dynamic_mask: None,
        }
    }

    fn views() -> LiveViews {
        // frames 0..4 at 100 ms; trajectory views of frames 1, 3; seen views of 0..3
        let evals = vec![
            sample(Condition::Trajectory, 1, 0.5),
            sample(Condition::Trajectory, 3, 0.5),
            sample(Condition::Seen, 0, 0.5),
            sample(Condition::Seen, 1, 0.5),
            sample(Condition::Seen, 2, 0.5),
            sample(Condition::Seen, 3, 0.5),
        ];
        let stamps = (0..4).map(|f| 1_000_000_000 + f * 100_000_000).collect();
        LiveViews::new("toy".into(), evals, stamps).unwrap()
    }

    #[test]
    fn a_bag_without_ground_truth_or_with_foreign_frames_is_refused() {
        let e = LiveViews::new("x".into(), vec![], vec![0]).unwrap_err();
        assert!(e.contains("no evaluation views"), "{e}");
        let e = LiveViews::new(
            "x".into(),
            vec![sample(Condition::Seen, 2, 0.0)],
            vec![0, 1],
        )
        .unwrap_err();
        assert!(e.contains("frame 2 but the bag has 2 frames"), "{e}");
    }

    #[test]
    fn the_window_selects_frames_by_stamp_with_the_sync_tolerance() {
        let v = views();
        let s = |f: u64| 1_000_000_000 + f * 100_000_000;
        assert_eq!(v.frames_within(s(0), s(3)), [0, 1, 2, 3]);
        assert_eq!(v.frames_within(s(1), s(2)), [1, 2]);
        // 50 ms either side still counts, 51 ms does not
        assert_eq!(
            v.frames_within(s(1) + 50_000_000, s(2) - 50_000_000),
            [1, 2]
        );
        assert_eq!(
            v.frames_within(s(1) + 51_000_000, s(2) - 51_000_000),
            [] as [usize; 0]
        );
        assert_eq!(v.views_of(&[1, 2]), [0, 3, 4]);
    }

    #[test]
    fn a_request_carries_the_view_camera_in_ros_conventions() {
        let v = views();
        let r = v.request(1, 77);
        assert_eq!(r.id, 77);
        assert_eq!(r.scene_time, Time::from_nanos(1_300_000_000));
        assert_eq!((r.width, r.height), (8, 4));
        assert_eq!((r.fx, r.fy, r.cx, r.cy), (4.0, 4.5, 3.5, 1.5));
        assert_eq!(r.projection, RenderRequest::PROJECTION_PINHOLE);
        assert_eq!(
            (r.pose.position.x, r.pose.position.y, r.pose.position.z),
            (1.0, 2.0, 3.0)
        );
        assert_eq!(r.pose.orientation.w, 1.0);
    }

    #[test]
    fn scopes_average_the_answered_views_of_the_window_and_of_the_newest_frame() {
        let v = views();
        // renders off by 0.1 (20 dB) on frames 0–1 and by 0.01 (40 dB) on frame 2;
        // frame 3's seen view and trajectory view 0 are not answered
        let img = |d: f32| ImageF32::from_vec(8, 4, 3, vec![0.5 + d; 96]).unwrap();
        let renders: BTreeMap<usize, ImageF32> = [
            (0, img(0.1)),  // trajectory, frame 1
            (2, img(0.1)),  // seen, frame 0
            (3, img(0.1)),  // seen, frame 1
            (4, img(0.01)), // seen, frame 2
        ]
        .into_iter()
        .collect();
        let cells = score_checkpoint(&v, &[0, 1, 2], &renders, None).unwrap();
        let [[wt, ws], [nt, ns]] = cells;
        assert!(
            wt.dynamic.is_none() && ws.dynamic.is_none(),
            "no masks, no regions"
        );
        let (wt, ws) = (wt.whole.unwrap(), ws.whole.unwrap());
        assert_eq!((wt.views, ws.views), (1, 3));
        assert!((wt.psnr - 20.0).abs() < 1e-4, "{}", wt.psnr);
        assert!((ws.psnr - 80.0 / 3.0).abs() < 1e-3, "{}", ws.psnr);
        // now: the newest frame with trajectory views is 1, with seen views 2
        assert_eq!(nt.whole.unwrap().views, 1);
        let ns = ns.whole.unwrap();
        assert_eq!(ns.views, 1);
        assert!((ns.psnr - 40.0).abs() < 1e-3, "{}", ns.psnr);
        // a frame outside the window is not scored even when answered
        let cells = score_checkpoint(&v, &[2], &renders, None).unwrap();
        assert!(cells[0][0].whole.is_none() && cells[1][0].whole.is_none());
        assert_eq!(cells[0][1].whole.unwrap().views, 1);
        // the newest frame's views all unanswered: `now` is absent, not another frame's
        let cells = score_checkpoint(&v, &[0, 1, 2, 3], &renders, None).unwrap();
        assert!(cells[1][1].whole.is_none() && cells[1][0].whole.is_none());
        assert_eq!(cells[0][1].whole.unwrap().views, 3);
    }

    /// A view with a ground-truth mask adds its dynamic region to the cell: render off by
    /// 0.1 on the 16 masked pixels only → region 20 dB, whole view 10·log10(2/0.01) dB.
    #[test]
    fn a_masked_view_adds_its_dynamic_region() {
        let mut evals = vec![sample(Condition::Seen, 0, 0.5)];
        let mut mask = ImageF32::new(8, 4, 1);
        for y in 0..4 {
            for x in 0..4 {
                mask.set(x, y, 0, 1.0);
            }
        }
        evals[0].dynamic_mask = Some(mask);
        let v = LiveViews::new("toy".into(), evals, vec![0]).unwrap();
        let mut render = ImageF32::from_vec(8, 4, 3, vec![0.5; 96]).unwrap();
        for y in 0..4 {
            for x in 0..4 {
                for c in 0..3 {
                    render.set(x, y, c, 0.6);
                }
            }
        }
        let renders: BTreeMap<usize, ImageF32> = [(0, render)].into_iter().collect();
        let cells = score_checkpoint(&v, &[0], &renders, None).unwrap();
        let seen = cells[0][1];
        let (whole, dynamic) = (seen.whole.unwrap(), seen.dynamic.unwrap());
        assert!((dynamic.psnr - 20.0).abs() < 1e-3, "{}", dynamic.psnr);
        assert!(
            (whole.psnr - 10.0 * 200f64.log10()).abs() < 1e-3,
            "{}",
            whole.psnr
        );
        assert_eq!((whole.views, dynamic.views), (1, 1));
        assert!(cells[0][0].whole.is_none() && cells[0][0].dynamic.is_none());
        let p = anytime_points(&v, "m", &CheckpointRequests::default(), &cells);
        assert_eq!(p[0].seen_dynamic, Some(dynamic));
        assert_eq!(p[0].seen, Some(whole));
    }
}

//! MVBM benchmark behind `stitch4d bench-bridge`: times the stages that build bridge views
//! from one frame of a generated scene — spherical stereo over both cameras, one bridge
//! synthesis (softmax-splat warp + fill) from the stereo depth, its 120 perspective views,
//! and the dynamic masks of one camera over all frames. Scene construction and the input
//! renders are outside the timed regions. Budget (former timed unit test): one bridge at
//! 256×128 in ≤ 1 s on these 2 cores.

use crate::bridge::{
    plan_bridges, BridgePlanParams, BridgeRequest, BridgeSource, DepthWarpSynthesizer,
    ViewSynthesizer,
};
use crate::depth::{DepthCamera, DepthInputs, DepthProvider, SphericalSweepStereo};
use crate::geometry::{view_set, PinholeSampling, ViewSetParams};
use crate::ingest::{dynamic_masks, DynamicMaskParams};
use crate::scene::{Scene, SceneParams};
use rayon::prelude::*;
use serde::Serialize;
use std::time::Instant;

/// Median and fastest wall time of one stage over the runs.
#[derive(Clone, Debug, Serialize)]
pub struct StageTiming {
    pub stage: String,
    pub median_s: f64,
    pub min_s: f64,
}

/// Result of [`run_bridge_bench`].
#[derive(Clone, Debug, Serialize)]
pub struct BridgeBench {
    pub area: String,
    pub width: usize,
    pub height: usize,
    pub threads: usize,
    pub runs: usize,
    pub stages: Vec<StageTiming>,
    /// Budget of one bridge synthesis at this size (seconds; `None`: no budget stated).
    pub bridge_budget_s: Option<f64>,
}

fn timing(stage: &str, mut times: Vec<f64>) -> StageTiming {
    times.sort_by(f64::total_cmp);
    StageTiming {
        stage: stage.into(),
        median_s: times[times.len() / 2],
        min_s: times[0],
    }
}

/// Runs every stage `runs` (≥ 1) times on frame 0 of the scene of `params`.
pub fn run_bridge_bench(
    params: &SceneParams,
    runs: usize,
) -> Result<BridgeBench, Box<dyn std::error::Error + Send + Sync>> {
    let runs = runs.max(1);
    let scene = Scene::new(params);
    let p = scene.params().clone();
    let poses = scene.camera_poses();
    let t = scene.frame_time(0);
    let renders: Vec<_> = poses
        .iter()
        .map(|pose| scene.render_erp(pose, t, p.erp(), 1))
        .collect();
    let inputs = DepthInputs {
        frame_index: None,
        earlier: Vec::new(),
        cameras: poses
            .iter()
            .zip(&renders)
            .map(|(pose, r)| DepthCamera {
                pose: *pose,
                image: r.rgb.clone(),
                dynamic_mask: None,
                height_above_ground: Some(p.camera_height_m),
            })
            .collect(),
    };
    let plan = plan_bridges(&poses, &BridgePlanParams::default())?;
    let target = plan[plan.len() / 2];
    let synth = DepthWarpSynthesizer::default();
    let frames: Vec<_> = (0..p.frames)
        .map(|f| {
            scene
                .render_erp(&poses[0], scene.frame_time(f), p.erp(), 1)
                .rgb
        })
        .collect();
    // The 120 views are cut as the training path cuts them (`method::dataset::RigPlan`):
    // each view's source coordinates are computed once per rig, outside the timed region.
    let specs = view_set(&ViewSetParams::default());
    let samplings: Vec<PinholeSampling> = specs
        .iter()
        .map(|v| PinholeSampling::new(p.erp_width, p.erp_height, v.rotation, &v.intrinsics))
        .collect();
    let (mut ts, mut tb, mut tv, mut tm) = (vec![], vec![], vec![], vec![]);
    for _ in 0..runs {
        let t0 = Instant::now();
        let est = SphericalSweepStereo::default().estimate_with_confidence(&inputs)?;
        ts.push(t0.elapsed().as_secs_f64());
        let sources: Vec<BridgeSource> = (0..poses.len())
            .map(|i| BridgeSource {
                pose: poses[i],
                image: renders[i].rgb.clone(),
                range: est[i].range.clone(),
                dynamic_mask: None,
                depth_confidence: Some(est[i].confidence.clone()),
            })
            .collect();
        let req = BridgeRequest {
            target: target.pose,
            time: t,
            erp: p.erp(),
            sources,
        };
        let t0 = Instant::now();
        let view = synth.synthesize(&req)?;
        tb.push(t0.elapsed().as_secs_f64());
        let t0 = Instant::now();
        let views: Vec<_> = samplings
            .par_iter()
            .map(|s| {
                (
                    s.sample(&view.image, false),
                    s.sample(&view.confidence, false),
                )
            })
            .collect();
        if views.iter().any(|(i, c)| i.is_none() || c.is_none()) {
            return Err("a view sampling does not fit the bridge panorama".into());
        }
        std::hint::black_box(&views);
        tv.push(t0.elapsed().as_secs_f64());
        let t0 = Instant::now();
        let masks = dynamic_masks(&frames, &DynamicMaskParams::for_width(p.erp_width))?;
        std::hint::black_box(&masks);
        tm.push(t0.elapsed().as_secs_f64());
    }
    Ok(BridgeBench {
        area: p.area.name().to_string(),
        width: p.erp_width,
        height: p.erp_height,
        threads: rayon::current_num_threads(),
        runs,
        stages: vec![
            timing("stereo (all cameras)", ts),
            timing("one bridge synthesis", tb),
            timing("120 bridge views (precomputed samplings)", tv),
            timing(&format!("dynamic masks ({} frames)", p.frames), tm),
        ],
        bridge_budget_s: (p.erp_width <= 256).then_some(1.0),
    })
}

//! End-to-end checks of `ingest`, `depth` and `bridge` on generated scenes (`scene`): tiny
//! ERPs (256×128) so they run in seconds. Ground truth from the generator is used only to
//! score.
#![allow(clippy::needless_range_loop)] // pixel-index loops over parallel buffers

use super::*;
use crate::depth::{
    depth_errors, ground_prior_map, DepthCamera, DepthInputs, DepthProvider, GroundTruthDepth,
    SphericalSweepStereo,
};
use crate::ingest::{dynamic_masks, mask_iou, DynamicMaskParams};
use crate::scene::{Area, Render, Scene, SceneParams, SKY_DEPTH};
use std::sync::OnceLock;

const W: usize = 256;
const H: usize = 128;

struct Capture {
    scene: Scene,
    poses: Vec<Pose>,
    times: Vec<f64>,
    /// frames[camera][frame]
    frames: Vec<Vec<Render>>,
}

fn capture(area: Area) -> Capture {
    let params = SceneParams {
        area,
        erp_width: W,
        erp_height: H,
        supersample: 1,
        ..Default::default()
    };
    let scene = Scene::new(&params);
    let poses = scene.camera_poses();
    let times: Vec<f64> = (0..params.frames).map(|f| scene.frame_time(f)).collect();
    let frames = poses
        .iter()
        .map(|p| {
            times
                .iter()
                .map(|&t| scene.render_erp(p, t, params.erp(), 1))
                .collect()
        })
        .collect();
    Capture {
        scene,
        poses,
        times,
        frames,
    }
}

fn intersection() -> &'static Capture {
    static C: OnceLock<Capture> = OnceLock::new();
    C.get_or_init(|| capture(Area::Intersection))
}

fn psnr(a: &ImageF32, b: &ImageF32) -> f64 {
    let mse: f64 = a
        .data
        .iter()
        .zip(&b.data)
        .map(|(x, y)| ((x - y) as f64).powi(2))
        .sum::<f64>()
        / a.data.len() as f64;
    -10.0 * mse.max(1e-12).log10()
}

fn dump(name: &str, rows: &[Vec<&ImageF32>]) {
    if std::env::var_os("STITCH4D_DUMP").is_some() {
        let _ = crate::img::contact_sheet(rows, 2)
            .save_png(std::path::Path::new(&format!("/tmp/{name}.png")));
    }
}

#[test]
fn intersection_masks_iou() {
    let c = intersection();
    let mut ious = Vec::new();
    for (cam, frames) in c.frames.iter().enumerate() {
        let rgb: Vec<ImageF32> = frames.iter().map(|r| r.rgb.clone()).collect();
        let masks = dynamic_masks(&rgb, &DynamicMaskParams::for_width(W)).unwrap();
        for (m, r) in masks.iter().zip(frames) {
            ious.push(mask_iou(m, &r.dynamic_mask).unwrap());
        }
        if cam == 0 {
            dump(
                "scene_masks",
                &[
                    vec![&frames[0].rgb, &frames[9].rgb],
                    vec![&masks[0], &frames[0].dynamic_mask],
                    vec![&masks[9], &frames[9].dynamic_mask],
                ],
            );
        }
    }
    let mean = ious.iter().sum::<f64>() / ious.len() as f64;
    eprintln!(
        "intersection 256x128 mask IoU mean {mean:.3} over {} frames",
        ious.len()
    );
    // Measured 0.533 (scene 3a5e001; Mode background, τ 0.06, for_width(256)). Cars queued
    // at the signal are agents in the ground truth but never move, so no appearance-based
    // mask finds them.
    assert!(mean > 0.48, "{mean}");
}

fn depth_inputs(c: &Capture, f: usize, masks: Option<&[ImageF32]>) -> DepthInputs {
    DepthInputs {
        frame_index: None,
        earlier: Vec::new(),
        cameras: c
            .poses
            .iter()
            .enumerate()
            .map(|(i, p)| DepthCamera {
                pose: *p,
                image: c.frames[i][f].rgb.clone(),
                dynamic_mask: masks.map(|m| m[i].clone()),
                height_above_ground: Some(c.scene.params().camera_height_m),
            })
            .collect(),
    }
}

#[test]
fn intersection_stereo_depth() {
    let c = intersection();
    let f = 0;
    let t0 = std::time::Instant::now();
    let est = SphericalSweepStereo::default()
        .estimate_with_confidence(&depth_inputs(c, f, None))
        .unwrap();
    let secs = t0.elapsed().as_secs_f64();
    let max_r = (SKY_DEPTH * 0.9) as f32;
    let mut lines = Vec::new();
    for (i, d) in est.iter().enumerate() {
        let gt = &c.frames[i][f].depth;
        let hg = c.scene.params().camera_height_m;
        let prior = ground_prior_map(&c.poses[i], Erp::new(W, H), hg);
        // Ground region: GT agrees with the flat-ground range within 2 %.
        let ground = ImageF32 {
            width: W,
            height: H,
            channels: 1,
            data: gt
                .data
                .iter()
                .zip(&prior.data)
                .map(|(g, p)| f32::from(p.is_finite() && (g - p).abs() < 0.02 * p))
                .collect(),
        };
        let all = depth_errors(&d.range, gt, None, max_r).unwrap();
        let mut base = prior.clone();
        for v in &mut base.data {
            if !v.is_finite() {
                *v = 200.0;
            }
        }
        let eb = depth_errors(&base, gt, None, max_r).unwrap();
        let gr = depth_errors(&d.range, gt, Some(&ground), max_r).unwrap();
        let confident = ImageF32 {
            width: W,
            height: H,
            channels: 1,
            data: d
                .confidence
                .data
                .iter()
                .map(|c| f32::from(*c >= 0.3))
                .collect(),
        };
        let cf = depth_errors(&d.range, gt, Some(&confident), max_r).unwrap();
        // Measured (scene 3a5e001): overall AbsRel 0.664 / 0.677, δ1 0.728 / 0.733; ground
        // 0.029 / 0.022. Since `1fa0a9e` a column with no matched façade is filled with the
        // far range instead of a wall at the road's distance (better renders between the
        // cameras, docs/RESULTS.md "Between the cameras"), and AbsRel, which weighs those
        // overestimates heavily, rose (cam 1: 0.885) while δ1 held (0.732): the AbsRel
        // bound is 0.95, the δ1 and ground bounds are unchanged.
        assert!(all.abs_rel < 0.95 && all.delta1 > 0.65, "cam {i}: {all:?}");
        assert!(gr.abs_rel < 0.04 && gr.delta1 > 0.97, "cam {i}: {gr:?}");
        assert!(
            all.abs_rel < 0.5 * eb.abs_rel,
            "cam {i}: stereo {all:?} vs ground+far {eb:?}"
        );
        lines.push(format!(
            "cam {i}: ground+far baseline AbsRel {:.3}; overall AbsRel {:.3} δ1 {:.3}; ground AbsRel {:.3} δ1 {:.3} ({} px); confident AbsRel {:.3} δ1 {:.3} ({} px)",
            eb.abs_rel, all.abs_rel, all.delta1, gr.abs_rel, gr.delta1, gr.count, cf.abs_rel, cf.delta1, cf.count
        ));
        if i == 0 {
            let mut err = ImageF32::new(W, H, 3);
            for j in 0..W * H {
                let g = gt.data[j];
                if confident.data[j] > 0.5 && g < max_r {
                    let ok = (d.range.data[j] / g).max(g / d.range.data[j]) < 1.25;
                    err.data[3 * j + usize::from(ok)] = 1.0;
                }
            }
            dump("scene_depth_err", &[vec![&err, &c.frames[i][f].rgb]]);
            dump(
                "scene_depth",
                &[
                    vec![&c.frames[i][f].rgb.normalized_for_view(1.0)],
                    vec![
                        &gt.normalized_for_view(60.0),
                        &d.range.normalized_for_view(60.0),
                    ],
                    vec![&d.confidence, &ground],
                ],
            );
        }
    }
    eprintln!(
        "intersection stereo ({secs:.2}s for {} cams): {lines:#?}",
        est.len()
    );
}

#[test]
fn intersection_bridges() {
    let c = intersection();
    let erp = Erp::new(W, H);
    let plan = plan_bridges(&c.poses, &BridgePlanParams::default()).unwrap();
    let eval: Vec<DVec3> = c
        .scene
        .eval_viewpoints(&Default::default())
        .iter()
        .map(|v| v.camera.centre())
        .collect();
    check_disjoint(&plan, &eval, DEFAULT_EVAL_EPS).unwrap();
    let f = 4;
    let t = c.times[f];
    // Estimated masks and stereo depth: the training path.
    let masks: Vec<ImageF32> = c
        .frames
        .iter()
        .map(|fr| {
            let rgb: Vec<ImageF32> = fr.iter().map(|r| r.rgb.clone()).collect();
            dynamic_masks(&rgb, &DynamicMaskParams::for_width(W))
                .unwrap()
                .swap_remove(f)
        })
        .collect();
    let inputs = depth_inputs(c, f, Some(&masks));
    let est = SphericalSweepStereo::default()
        .estimate_with_confidence(&inputs)
        .unwrap();
    // Upper bound: ground-truth depth and masks.
    let gt = GroundTruthDepth::new(
        c.frames.iter().map(|fr| fr[f].depth.clone()).collect(),
        1000.0,
    )
    .estimate(&inputs)
    .unwrap();
    let synth = DepthWarpSynthesizer::default();
    let sources =
        |ranges: &[ImageF32], conf: Option<&[ImageF32]>, m: &[ImageF32]| -> Vec<BridgeSource> {
            (0..2)
                .map(|i| BridgeSource {
                    pose: c.poses[i],
                    image: c.frames[i][f].rgb.clone(),
                    range: ranges[i].clone(),
                    dynamic_mask: Some(m[i].clone()),
                    depth_confidence: conf.map(|cf| cf[i].clone()),
                })
                .collect()
        };
    let gt_masks: Vec<ImageF32> = c
        .frames
        .iter()
        .map(|fr| fr[f].dynamic_mask.clone())
        .collect();
    let est_ranges: Vec<ImageF32> = est.iter().map(|d| d.range.clone()).collect();
    let est_conf: Vec<ImageF32> = est.iter().map(|d| d.confidence.clone()).collect();
    let gt_src = sources(&gt, None, &gt_masks);
    let est_src = sources(&est_ranges, Some(&est_conf), &masks);
    let (mut sg, mut se, mut sn) = (0.0, 0.0, 0.0);
    let mut rows = Vec::new();
    for b in &plan {
        let truth = c.scene.render_erp(&b.pose, t, erp, 1).rgb;
        let req = |s: &Vec<BridgeSource>| BridgeRequest {
            target: b.pose,
            time: t,
            erp,
            sources: s.clone(),
        };
        let vg = synth.synthesize(&req(&gt_src)).unwrap();
        let ve = synth.synthesize(&req(&est_src)).unwrap();
        let near = if b.fraction < 0.5 {
            &gt_src[0].image
        } else {
            &gt_src[1].image
        };
        let (pg, pe, pn) = (
            psnr(&vg.image, &truth),
            psnr(&ve.image, &truth),
            psnr(near, &truth),
        );
        rows.push(format!(
            "t={:.2}: GT depth {pg:.2} dB, stereo {pe:.2} dB, nearest endpoint {pn:.2} dB",
            b.fraction
        ));
        sg += pg;
        se += pe;
        sn += pn;
        if b.index == 1 {
            dump(
                "scene_bridge",
                &[vec![&vg.image, &truth], vec![&ve.image, near]],
            );
        }
    }
    let k = plan.len() as f64;
    let (mg, me, mn) = (sg / k, se / k, sn / k);
    eprintln!(
        "intersection bridges 256x128 frame {f}: {rows:#?}\nmean GT-depth {mg:.2} dB, stereo-depth {me:.2} dB, nearest endpoint {mn:.2} dB"
    );
    // Measured (scene 3a5e001): GT depth 26.10, stereo 22.58, nearest endpoint 20.51 dB.
    assert!(
        mg > 25.0 && mg > mn + 4.0,
        "GT-depth bridges {mg} vs nearest {mn}"
    );
    assert!(
        me > 21.8 && me > mn + 1.5,
        "stereo-depth bridges {me} vs nearest {mn}"
    );
}

//! The scoring path of the U-S4D protocol with exact expected values derived by hand:
//! per-view metrics → per-condition cell means (`score_cells`) → per-scene tables →
//! suite means over scenes (`mean_over_scenes`), on two scenes with unequal view counts.
//!
//! The model is an empty Gaussian set, which renders the black background; every ground
//! truth view is a constant grey c = 2^−k. Then, by hand:
//! - MSE = c², so PSNR = −10·log10(c²) = 20·k·log10(2) dB;
//! - SSIM (3DGS: 11×11 Gaussian window σ 1.5, zero padding, C1 = 0.01², C2 = 0.03²) with
//!   x ≡ 0: μx = σx² = σxy = 0, μy = c·S and σy² = c²·S·(1 − S), where S(i, j) = sx(i)·sy(j)
//!   is the window mass inside the image (1 in the interior). Per pixel
//!   SSIM = C1·C2 / ((c²S² + C1)·(c²S(1 − S) + C2)); the view's SSIM is its mean.
//!   `closed_form_ssim` below evaluates that formula from its own taps, so a wrong
//!   constant, window or padding in `stitch4d::metrics` fails here.
#![allow(clippy::unwrap_used)]

use glam::DVec3;
use std::collections::BTreeMap;
use stitch4d::eval::protocol::{
    cell_samples, mean_over_scenes, score_cells, CellMetrics, Condition, EvalSample, SceneReport,
    ViewMetrics,
};
use stitch4d::geometry::{Pinhole, PinholeCamera, Pose};
use stitch4d::img::ImageF32;
use stitch4d::method::{PerLocationRender, TrainedModel};
use stitch4d::splat::{Appearance, Gaussians};

const W: usize = 16;
const H: usize = 12;
/// 20·log10(2): the PSNR of one halving of the grey level against black.
fn db_per_halving() -> f64 {
    20.0 * 2f64.log10()
}

/// The 1-D SSIM taps, written out again from the definition (not `metrics::ssim_taps`).
fn taps() -> [f64; 11] {
    let mut g = [0.0; 11];
    for (k, v) in g.iter_mut().enumerate() {
        let d = k as f64 - 5.0;
        *v = (-d * d / (2.0 * 1.5 * 1.5)).exp();
    }
    let s: f64 = g.iter().sum();
    g.map(|v| v / s)
}

/// Window mass inside [0, n) for a window centred on pixel i.
fn inside(i: usize, n: usize, g: &[f64; 11]) -> f64 {
    (0..11)
        .filter(|&k| {
            let j = i as i64 + k as i64 - 5;
            (0..n as i64).contains(&j)
        })
        .map(|k| g[k])
        .sum()
}

/// SSIM of a black render against a constant image c (see the module docs).
fn closed_form_ssim(w: usize, h: usize, c: f64) -> f64 {
    let (c1, c2) = (1e-4, 9e-4);
    let g = taps();
    let mut sum = 0.0;
    for y in 0..h {
        for x in 0..w {
            let s = inside(x, w, &g) * inside(y, h, &g);
            sum += c1 * c2 / ((c * c * s * s + c1) * (c * c * s * (1.0 - s) + c2));
        }
    }
    sum / (w * h) as f64
}

fn grey(k: i32) -> ImageF32 {
    let c = 2f32.powi(-k);
    ImageF32::from_vec(W, H, 3, vec![c; W * H * 3]).unwrap()
}

fn sample(condition: Condition, frame: usize, k: i32) -> EvalSample {
    EvalSample {
        condition,
        frame,
        viewpoint: 0,
        segment: 0,
        heading: 0,
        offset_m: 0.0,
        camera: PinholeCamera {
            intrinsics: Pinhole::from_fov(W, H, 90.0),
            pose: Pose::look_along(DVec3::new(1.0, 2.0, 2.5), DVec3::X),
        },
        image: grey(k),
        dynamic_mask: None,
    }
}

fn black_model() -> TrainedModel {
    TrainedModel::Joint(Gaussians::new(Appearance::Lite, false))
}

fn close(a: f64, b: f64, tol: f64, what: &str) {
    assert!((a - b).abs() <= tol, "{what}: got {a}, expected {b}");
}

#[test]
fn the_empty_model_renders_black() {
    let s = sample(Condition::Seen, 0, 1);
    let img = black_model()
        .render(
            &mut stitch4d::splat::CpuBackend::<f32>::new(),
            &s.camera,
            0.0,
        )
        .unwrap();
    assert_eq!((img.width, img.height, img.channels), (W, H, 3));
    assert!(img.data.iter().all(|&v| v == 0.0));
}

#[test]
fn closed_form_ssim_agrees_with_the_metric_on_one_view() {
    let black = ImageF32::new(W, H, 3);
    for k in 1..5 {
        let ours = stitch4d::metrics::ssim(&black, &grey(k)).unwrap();
        close(
            ours,
            closed_form_ssim(W, H, 2f64.powi(-k)),
            1e-12,
            "SSIM black vs grey",
        );
    }
    // interior value C1/(c²+C1): for c = 1/2 that is 1e-4/0.2501
    close(
        closed_form_ssim(400, 400, 0.5),
        1e-4 / 0.2501,
        2e-5,
        "interior SSIM",
    );
}

/// Scene A: trajectory views of k = 1, 2 (frame 1) and 3 (frame 3), plus a frame-2 view
/// that the evaluation frames {1, 3} exclude; seen views k = 2 (frame 3) and 4 (frame 1).
fn scene_a() -> Vec<EvalSample> {
    vec![
        sample(Condition::Trajectory, 1, 1),
        sample(Condition::Trajectory, 1, 2),
        sample(Condition::Trajectory, 2, 9),
        sample(Condition::Seen, 3, 2),
        sample(Condition::Trajectory, 3, 3),
        sample(Condition::Seen, 1, 4),
    ]
}

/// Scene B: one trajectory view k = 5 and three seen views k = 1, 1, 4 (all frame 0).
fn scene_b() -> Vec<EvalSample> {
    vec![
        sample(Condition::Trajectory, 0, 5),
        sample(Condition::Seen, 0, 1),
        sample(Condition::Seen, 0, 1),
        sample(Condition::Seen, 0, 4),
    ]
}

fn ssim_of(k: i32) -> f64 {
    closed_form_ssim(W, H, 2f64.powi(-k))
}

#[test]
fn cells_are_exact_means_over_their_views() {
    let times = [0.0, 0.25, 0.5, 0.75];
    let evals = scene_a();
    assert_eq!(
        cell_samples(&evals, Condition::Trajectory, &[1, 3]).len(),
        3
    );
    assert_eq!(cell_samples(&evals, Condition::Seen, &[1, 3]).len(), 2);
    let (cells, rows) = score_cells(
        &black_model(),
        PerLocationRender::Union,
        &evals,
        &[1, 3],
        &times,
        None,
        1,
        &stitch4d::gpu::BackendFactory::cpu(),
    )
    .unwrap();
    // one sheet row per condition (sheet_views = 1)
    assert_eq!(rows.len(), 2);
    let d = db_per_halving();
    let traj = cells["trajectory"];
    assert_eq!(traj.views, 3);
    close(
        traj.psnr,
        d * (1.0 + 2.0 + 3.0) / 3.0,
        1e-5,
        "trajectory PSNR",
    );
    close(
        traj.ssim,
        (ssim_of(1) + ssim_of(2) + ssim_of(3)) / 3.0,
        1e-9,
        "trajectory SSIM",
    );
    assert_eq!(traj.lpips, None, "no LPIPS model: null, never 0");
    let seen = cells["seen"];
    assert_eq!(seen.views, 2);
    close(seen.psnr, d * (2.0 + 4.0) / 2.0, 1e-5, "seen PSNR");
    close(
        seen.ssim,
        (ssim_of(2) + ssim_of(4)) / 2.0,
        1e-9,
        "seen SSIM",
    );

    // frames without views leave the cell out instead of scoring 0
    let (cells, rows) = score_cells(
        &black_model(),
        PerLocationRender::Union,
        &evals,
        &[0],
        &times,
        None,
        2,
        &stitch4d::gpu::BackendFactory::cpu(),
    )
    .unwrap();
    assert!(cells.is_empty() && rows.is_empty());

    // a view of a frame the model has no time for is an error, not time 0
    let err = score_cells(
        &black_model(),
        PerLocationRender::Union,
        &evals,
        &[3],
        &times[..2],
        None,
        0,
        &stitch4d::gpu::BackendFactory::cpu(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("frame 3"), "{err}");
}

/// A view of `condition` at frame 1: grey 2^−k_bg, with an n-pixel dynamic region of
/// grey 2^−k_dyn marked in its mask.
fn with_region(condition: Condition, k_bg: i32, k_dyn: i32, n: usize) -> EvalSample {
    let mut s = sample(condition, 1, k_bg);
    let mut mask = ImageF32::new(W, H, 1);
    for p in 0..n {
        let (x, y) = (3 + p % 5, 2 + p / 5);
        mask.data[y * W + x] = 1.0;
        for ch in 0..3 {
            s.image.set(x, y, ch, 2f32.powi(-k_dyn));
        }
    }
    s.dynamic_mask = Some(mask);
    s
}

/// The dynamic-region cells score only the masked pixels (PSNR = the region's grey level
/// against black, whatever the rest of the view), only views with ≥ 16 of them, and are
/// absent where no view has a region; the whole-view cells still count every view.
#[test]
fn dynamic_cells_score_only_the_masked_pixels_of_views_with_a_region() {
    let d = db_per_halving();
    let evals = vec![
        with_region(Condition::Trajectory, 1, 3, 20),
        with_region(Condition::Trajectory, 1, 5, 16),
        with_region(Condition::Trajectory, 1, 7, 15),
        sample(Condition::Trajectory, 1, 2),
        sample(Condition::Seen, 1, 2),
    ];
    let (cells, _) = score_cells(
        &black_model(),
        PerLocationRender::Union,
        &evals,
        &[1],
        &[0.0, 0.25],
        None,
        0,
        &stitch4d::gpu::BackendFactory::cpu(),
    )
    .unwrap();
    assert_eq!(cells["trajectory"].views, 4);
    let dynamic = cells["trajectory-dynamic"];
    assert_eq!(
        dynamic.views, 2,
        "the 15-pixel region and the maskless view are not scored"
    );
    close(dynamic.psnr, d * (3.0 + 5.0) / 2.0, 1e-5, "dynamic PSNR");
    assert!(dynamic.ssim > 0.0 && dynamic.ssim < 1.0, "{}", dynamic.ssim);
    assert_eq!(dynamic.lpips, None);
    assert!(!cells.contains_key("seen-dynamic"), "{:?}", cells.keys());
    // whole-view PSNR of the first view mixes both levels; the region's does not
    let whole = stitch4d::metrics::psnr(&ImageF32::new(W, H, 3), &evals[0].image).unwrap();
    assert!(whole < d * 1.1, "{whole}");
}

#[test]
fn mean_of_views_weighs_views_equally_and_keeps_lpips_null_unless_all_have_it() {
    let v = |psnr, ssim, lpips| ViewMetrics { psnr, ssim, lpips };
    let m = CellMetrics::mean_of(&[
        v(10.0, 0.5, Some(0.1)),
        v(20.0, 0.7, Some(0.2)),
        v(33.0, 0.9, Some(0.6)),
    ])
    .unwrap();
    assert_eq!(m.views, 3);
    close(m.psnr, 21.0, 1e-12, "psnr");
    close(m.ssim, 0.7, 1e-12, "ssim");
    close(m.lpips.unwrap(), 0.3, 1e-12, "lpips");
    let m = CellMetrics::mean_of(&[v(10.0, 0.5, Some(0.1)), v(20.0, 0.7, None)]).unwrap();
    assert_eq!(m.lpips, None);
    assert_eq!(CellMetrics::mean_of(&[]), None);
}

fn report(
    name: &str,
    cells: BTreeMap<String, CellMetrics>,
    extra_method: Option<&str>,
) -> SceneReport {
    let mut metrics = BTreeMap::new();
    metrics
        .entry("stitch4d".to_string())
        .or_insert_with(BTreeMap::new)
        .insert("full".to_string(), cells.clone());
    if let Some(m) = extra_method {
        metrics
            .entry(m.to_string())
            .or_insert_with(BTreeMap::new)
            .insert("full".to_string(), cells);
    }
    SceneReport {
        name: name.into(),
        metrics,
        ..SceneReport::default()
    }
}

#[test]
fn suite_means_weigh_scenes_equally_over_unequal_view_counts() {
    let times = [0.0, 0.25, 0.5, 0.75];
    let score = |evals: &[EvalSample], frames: &[usize]| {
        score_cells(
            &black_model(),
            PerLocationRender::Union,
            evals,
            frames,
            &times,
            None,
            0,
            &stitch4d::gpu::BackendFactory::cpu(),
        )
        .unwrap()
        .0
    };
    let a = report("a", score(&scene_a(), &[1, 3]), Some("no-bridge"));
    let b = report("b", score(&scene_b(), &[0]), None);
    let b_cells = &b.metrics["stitch4d"]["full"];
    close(
        b_cells["trajectory"].psnr,
        5.0 * db_per_halving(),
        1e-5,
        "b",
    );
    close(
        b_cells["seen"].psnr,
        (1.0 + 1.0 + 4.0) / 3.0 * db_per_halving(),
        1e-5,
        "b seen",
    );
    let mean = mean_over_scenes(&[a, b]);
    let d = db_per_halving();
    let t = mean["stitch4d"]["full"]["trajectory"];
    // scene means 2·d (3 views) and 5·d (1 view): mean over scenes 3.5·d, not the
    // view-weighted (1+2+3+5)/4·d = 2.75·d
    close(t.psnr, 3.5 * d, 1e-5, "suite trajectory PSNR");
    assert_eq!(t.views, 4);
    close(
        t.ssim,
        ((ssim_of(1) + ssim_of(2) + ssim_of(3)) / 3.0 + ssim_of(5)) / 2.0,
        1e-9,
        "suite trajectory SSIM",
    );
    let s = mean["stitch4d"]["full"]["seen"];
    // scene means 3·d (2 views) and 2·d (3 views)
    close(s.psnr, 2.5 * d, 1e-5, "suite seen PSNR");
    assert_eq!(s.views, 5);
    assert_eq!(s.lpips, None);
    // a method scored in only one of the two scenes is not a mean over scenes
    assert!(!mean.contains_key("no-bridge"), "{mean:?}");
}

#[test]
fn suite_lpips_is_the_mean_over_scenes_or_null() {
    let cell = |psnr: f64, lpips: Option<f64>, views| CellMetrics {
        psnr,
        ssim: 0.5,
        lpips,
        views,
    };
    let one = |c: CellMetrics| {
        let mut m = BTreeMap::new();
        m.insert("seen".to_string(), c);
        m
    };
    let a = report("a", one(cell(20.0, Some(0.2), 10)), None);
    let b = report("b", one(cell(26.0, Some(0.5), 30)), None);
    let c = report("c", one(cell(23.0, None, 30)), None);
    let m = mean_over_scenes(&[a.clone(), b.clone()]);
    let s = m["stitch4d"]["full"]["seen"];
    close(s.psnr, 23.0, 1e-12, "psnr");
    close(s.lpips.unwrap(), 0.35, 1e-12, "lpips");
    assert_eq!(s.views, 40);
    let m = mean_over_scenes(&[a, b, c]);
    assert_eq!(m["stitch4d"]["full"]["seen"].lpips, None);
    assert!(mean_over_scenes(&[]).is_empty());
}

/// The suite reports each scene group (`<area>_s<k>` → `s<k>`) on its own and all scenes
/// together; a suite of one group has no group sections.
#[test]
fn scene_groups_are_reported_apart_and_together() {
    use stitch4d::eval::protocol::{scene_group, SuiteReport};
    assert_eq!(scene_group("intersection_s1"), "s1");
    assert_eq!(scene_group("arterial_s12"), "s12");
    assert_eq!(scene_group("my_street"), "other");
    assert_eq!(scene_group("street_s"), "other");
    let cell = |psnr: f64| CellMetrics {
        psnr,
        ssim: 0.5,
        lpips: None,
        views: 2,
    };
    let one = |c: CellMetrics| BTreeMap::from([("seen".to_string(), c)]);
    let scenes = vec![
        report("intersection_s1", one(cell(20.0)), None),
        report("arterial_s1", one(cell(22.0)), None),
        report("intersection_s2", one(cell(17.0)), None),
    ];
    let suite = SuiteReport::new(scenes.clone());
    close(
        suite.mean["stitch4d"]["full"]["seen"].psnr,
        59.0 / 3.0,
        1e-12,
        "all",
    );
    assert_eq!(suite.groups.len(), 2);
    let s1 = &suite.groups["s1"];
    assert_eq!(s1.scenes, ["intersection_s1", "arterial_s1"]);
    close(s1.mean["stitch4d"]["full"]["seen"].psnr, 21.0, 1e-12, "s1");
    close(
        suite.groups["s2"].mean["stitch4d"]["full"]["seen"].psnr,
        17.0,
        1e-12,
        "s2",
    );
    let md = stitch4d::eval::report::markdown_report(&suite, None);
    assert!(md.contains("## Mean over the s1 scenes (intersection_s1, arterial_s1)"));
    assert!(md.contains("## Mean over the s2 scenes (intersection_s2)"));
    let json = stitch4d::eval::report::json_report(&suite);
    assert_eq!(json["groups"]["s2"]["scenes"][0], "intersection_s2");
    let single = SuiteReport::new(scenes[..2].to_vec());
    assert!(single.groups.is_empty());
    assert!(stitch4d::eval::report::json_report(&single)
        .get("groups")
        .is_none());
}

/// Trajectory views on two segments (three cameras) get a cell per segment besides the
/// whole trajectory cell; one segment gets none.
#[test]
fn trajectories_of_several_segments_are_scored_per_segment() {
    let d = db_per_halving();
    let on = |segment: usize, k: i32| EvalSample {
        segment,
        ..sample(Condition::Trajectory, 1, k)
    };
    let evals = vec![on(0, 1), on(0, 3), on(1, 5)];
    let score = |evals: &[EvalSample]| {
        score_cells(
            &black_model(),
            PerLocationRender::Union,
            evals,
            &[1],
            &[0.0, 0.25],
            None,
            0,
            &stitch4d::gpu::BackendFactory::cpu(),
        )
        .unwrap()
        .0
    };
    let cells = score(&evals);
    close(cells["trajectory"].psnr, d * 3.0, 1e-5, "all segments");
    close(
        cells["trajectory-segment0"].psnr,
        d * 2.0,
        1e-5,
        "segment 0",
    );
    assert_eq!(cells["trajectory-segment0"].views, 2);
    close(
        cells["trajectory-segment1"].psnr,
        d * 5.0,
        1e-5,
        "segment 1",
    );
    let one = score(&evals[..2]);
    assert!(
        !one.keys().any(|k| k.contains("segment")),
        "{:?}",
        one.keys()
    );
    let rep = report("three", cells, None);
    let md = stitch4d::eval::report::markdown_report(
        &stitch4d::eval::protocol::SuiteReport::new(vec![rep]),
        None,
    );
    assert!(md.contains("full / segment 1 PSNR"), "{md}");
}

/// The flat reference: every view replaced by its own mean colour. A view half black, half
/// colour c = (0.8, 0.4, 0.2) has mean c/2 and error ±c_k/2 at every pixel: PSNR
/// −10·log10(mean_k (c_k/2)²) (a constant view would be its own mean, with no error).
#[test]
fn the_flat_reference_scores_each_view_against_its_own_mean_colour() {
    use stitch4d::eval::protocol::{flat_mean_colour, score_cells_with};
    let mut evals = scene_a();
    let c = [0.8f32, 0.4, 0.2];
    for e in &mut evals {
        let img = &mut e.image;
        for y in 0..H {
            for x in 0..W {
                for (k, ck) in c.iter().enumerate() {
                    img.set(x, y, k, if x < W / 2 { 0.0 } else { *ck });
                }
            }
        }
    }
    let flat = flat_mean_colour(&evals[0].image);
    for (k, ck) in c.iter().enumerate() {
        close(
            flat.get(3, 5, k) as f64,
            *ck as f64 / 2.0,
            1e-7,
            "mean colour",
        );
    }
    let mse: f64 = c.iter().map(|v| (*v as f64 / 2.0).powi(2)).sum::<f64>() / 3.0;
    let want = -10.0 * mse.log10();
    let (cells, rows) = score_cells_with(
        &mut |ev, _| Ok(flat_mean_colour(&ev.image)),
        &evals,
        &[1, 3],
        &[0.0, 0.25, 0.5, 0.75],
        None,
        0,
    )
    .unwrap();
    assert!(rows.is_empty(), "no sheet rows at sheet_views 0");
    let ssim = stitch4d::metrics::ssim(&flat, &evals[0].image).unwrap();
    for cond in ["trajectory", "seen"] {
        close(cells[cond].psnr, want, 1e-4, cond);
        close(cells[cond].ssim, ssim, 1e-12, cond);
    }
    assert_eq!(cells["trajectory"].views, 3);
}

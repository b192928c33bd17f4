//! "It learns" (SpacetimeGS backbone issue, item 7): fitting one camera location of a
//! bundled scene bag from its real views raises the PSNR of the bag's held-out "seen"
//! evaluation views (other headings at the camera position) well above the
//! initialisation, with the training-path ground-sphere depth prior (no ground truth).
//!
//! Setting: `bags/intersection_s1.mcap`, location 0, 20 of the 120 views (the centre
//! views) at 48 px over all 10 frames (200 views), 300 steps of batch 4, Lite appearance.
//! Densification is capped at 12 000 Gaussians to keep the test at ~15 s.
//! Measured (dev profile, 2 shared cores, 8.5 s wall, 2026-12-24, the fit on the method's
//! training-data pipeline): seen-view PSNR 13.74 dB at the initialisation → 30.72 dB after
//! 300 steps (SSIM 0.903), held-out training-style views 30.69 dB (before the merge, with
//! the benchmark's own per-view unprojection: 12.73 → 31.19 dB, held-out 31.25 dB). The
//! bounds below are about 3 dB either side of the measurement.

use std::path::Path;
use stitch4d::eval::fit::{fit, load_views, scale_schedule, DepthChoice, FitConfig, FitError};
use stitch4d::method::MethodError;

/// Measured seen-view PSNR after 300 steps: 30.72 dB; bounds about 3 dB either side
/// (above: a result too good to be true, e.g. scoring the training views themselves).
const SEEN_PSNR_MIN: f64 = 27.7;
const SEEN_PSNR_MAX: f64 = 33.7;
/// Minimum gain over the initialisation (measured 17.0 dB).
const SEEN_GAIN_MIN: f64 = 15.0;

#[test]
fn fitting_one_location_raises_seen_view_psnr() {
    let bag = Path::new(env!("CARGO_MANIFEST_DIR")).join("bags/intersection_s1.mcap");
    let mut cfg = FitConfig {
        locations: vec![0],
        view_size: 48,
        views: 20,
        held_out: 8,
        depth: DepthChoice::GroundSphere,
        eval_every: 100,
        curve_train_views: 8,
        ..Default::default()
    };
    scale_schedule(&mut cfg, 300);
    cfg.engine.densify.max_gaussians = 12_000;
    let t0 = std::time::Instant::now();
    let rep = fit(&bag, &cfg, false).expect("fit");
    eprintln!("{}", rep.to_table());
    eprintln!("wall {:.1} s", t0.elapsed().as_secs_f64());
    assert_eq!(rep.depth_source, "ground-sphere");
    assert_eq!(rep.train_views, 200);
    assert!(rep.seen.views > 0, "no seen views in the bag");
    assert!(
        (SEEN_PSNR_MIN..=SEEN_PSNR_MAX).contains(&rep.seen.psnr),
        "seen PSNR {:.2} outside [{SEEN_PSNR_MIN}, {SEEN_PSNR_MAX}]",
        rep.seen.psnr
    );
    assert!(
        rep.seen.psnr - rep.seen_initial.psnr >= SEEN_GAIN_MIN,
        "seen PSNR {:.2} -> {:.2}",
        rep.seen_initial.psnr,
        rep.seen.psnr
    );
    let first = rep.curve.first().map(|c| c.train_psnr).unwrap_or(0.0);
    let last = rep.curve.last().map(|c| c.train_psnr).unwrap_or(0.0);
    assert!(last > first + 10.0, "train PSNR {first:.2} -> {last:.2}");
    assert!(
        (SEEN_PSNR_MIN..=SEEN_PSNR_MAX).contains(&rep.held_out.psnr),
        "held-out PSNR {:.2}",
        rep.held_out.psnr
    );
}

/// Bad input is a typed error naming what was wrong, not a panic.
#[test]
fn bad_locations_and_sizes_are_rejected() {
    let bag = Path::new(env!("CARGO_MANIFEST_DIR")).join("bags/intersection_s1.mcap");
    let cfg = FitConfig {
        locations: vec![5],
        ..Default::default()
    };
    assert!(matches!(
        load_views(&bag, &cfg),
        Err(FitError::Location {
            location: 5,
            cameras: 2
        })
    ));
    let cfg = FitConfig {
        view_size: 2,
        ..Default::default()
    };
    assert!(matches!(load_views(&bag, &cfg), Err(FitError::Config(_))));
    let missing = FitConfig::default();
    assert!(matches!(
        load_views(Path::new("/nonexistent/x.mcap"), &missing),
        Err(FitError::Method(MethodError::Bag { .. }))
    ));
}

/// `stitch4d train` end to end at a tiny size: checkpoint, both PLYs, contact sheet and
/// report are written; `--resume` continues the step count from the checkpoint.
#[test]
fn train_cli_writes_outputs_and_resumes() {
    let bag = Path::new(env!("CARGO_MANIFEST_DIR")).join("bags/intersection_s1.mcap");
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("run");
    let run = |extra: &[&str]| {
        let st = std::process::Command::new(env!("CARGO_BIN_EXE_stitch4d"))
            .arg("train")
            .arg(&bag)
            .arg("--out")
            .arg(&out)
            .args(["--size", "16", "--views", "6"])
            .args(extra)
            .output()
            .expect("run stitch4d");
        assert!(
            st.status.success(),
            "{}",
            String::from_utf8_lossy(&st.stderr)
        );
    };
    let report = || -> serde_json::Value {
        let text = std::fs::read_to_string(out.join("report.json")).expect("report.json");
        serde_json::from_str(&text).expect("report json")
    };
    run(&["--iterations", "20"]);
    let r = report();
    assert_eq!(r["iterations"], 20);
    assert_eq!(r["depth_source"], "stereo");
    assert_eq!(r["train_views"], 60);
    for f in [
        "checkpoint.safetensors",
        "model_spacetime.ply",
        "model_baked_t0.50.ply",
        "contact_sheet.png",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let ply = stitch4d::train::ply::read(&out.join("model_spacetime.ply")).expect("ply");
    assert_eq!(Some(ply.rows), r["gaussians"].as_u64().map(|n| n as usize));
    run(&["--iterations", "30", "--resume"]);
    assert_eq!(report()["iterations"], 30);
}

/// The loop the evaluation runs (`method::train_method`, MVJOM) learns: on the bundled
/// intersection bag in the temporal setting, stitch4d's step loss falls and the PSNR of the
/// held-out frames' seen views (frames 3 and 7, never trained on) rises over its own
/// initialisation (the same config with 0 steps). Config: mini profile at 32 px views and
/// 150 steps (schedules scaled). Measured values and the two-sided bounds are in the
/// constants; an optimiser that does nothing, or a result too good to be true (e.g.
/// trained on the held-out frames), fails.
#[test]
fn mvjom_loop_raises_held_out_psnr() {
    use stitch4d::depth::SphericalSweepStereo;
    use stitch4d::eval::protocol::{
        cell_samples, read_eval_views, score_cells, split, Condition, Setting,
    };
    use stitch4d::method::{
        build_training_set, read_scene, train_method, MethodConfig, MethodKind, PerLocationRender,
        Profile,
    };
    let bag = Path::new(env!("CARGO_MANIFEST_DIR")).join("bags/intersection_s1.mcap");
    let scene = read_scene(&bag).expect("scene");
    let (train, test) = split(scene.frames.len(), Setting::Temporal, 1);
    assert_eq!(test, vec![3, 7]);
    let mut cfg = MethodConfig::profile(Profile::Mini).with_steps(MVJOM_STEPS);
    cfg.view_size = 32;
    let set = build_training_set(&scene, &train, &cfg, &SphericalSweepStereo::default(), true)
        .expect("training set");
    let evals = read_eval_views(&bag).expect("eval views");
    assert_eq!(cell_samples(&evals, Condition::Seen, &test).len(), 16);
    let seen_psnr = |model| {
        let (cells, _) = score_cells(
            &model,
            PerLocationRender::Union,
            &evals,
            &test,
            &set.frame_times,
            None,
            0,
            &stitch4d::gpu::BackendFactory::cpu(),
        )
        .expect("score");
        cells["seen"].psnr
    };
    let mut init_cfg = cfg.clone();
    init_cfg.iterations = 0;
    let (init, _) = train_method(
        MethodKind::Stitch4d,
        &set,
        &init_cfg,
        &stitch4d::gpu::BackendFactory::cpu(),
    )
    .expect("init");
    let (model, stats) = train_method(
        MethodKind::Stitch4d,
        &set,
        &cfg,
        &stitch4d::gpu::BackendFactory::cpu(),
    )
    .expect("train");
    let (p0, p1) = (seen_psnr(init), seen_psnr(model));
    let s = &stats.sets[0];
    eprintln!(
        "stitch4d {MVJOM_STEPS} steps: held-out seen PSNR {p0:.2} -> {p1:.2} dB, \
         loss {:.4} -> {:.4}, {} Gaussians, {:.1} s",
        s.loss_start, s.loss_end, stats.gaussians, stats.seconds
    );
    assert_eq!(s.steps, MVJOM_STEPS);
    let ratio = s.loss_end / s.loss_start;
    assert!(
        (MVJOM_LOSS_RATIO.0..=MVJOM_LOSS_RATIO.1).contains(&ratio),
        "loss end/start {ratio:.3} outside {MVJOM_LOSS_RATIO:?}"
    );
    assert!(
        (MVJOM_PSNR.0..=MVJOM_PSNR.1).contains(&p1),
        "held-out seen PSNR {p1:.2} outside {MVJOM_PSNR:?}"
    );
    assert!(
        p1 - p0 >= MVJOM_GAIN_MIN,
        "held-out seen PSNR {p0:.2} -> {p1:.2}: gain below {MVJOM_GAIN_MIN} dB"
    );
}

const MVJOM_STEPS: u64 = 150;
/// Measured (dev profile, 2 cores, 51 s wall of which 21 s training): mean step loss over
/// the first / last 15 steps 0.1570 → 0.0544, ratio 0.346.
const MVJOM_LOSS_RATIO: (f64, f64) = (0.25, 0.5);
/// Measured held-out seen PSNR 23.55 dB (23.51 before `1fa0a9e`); bounds ±1.5 dB.
const MVJOM_PSNR: (f64, f64) = (22.0, 25.0);
/// Measured gain over the initialisation 2.72 dB: since `1fa0a9e` the initialisation
/// seeds no guessed surfaces on the camera path and starts at 20.83 dB (18.10 before, a
/// gain of 5.41); training still adds more than 2.
const MVJOM_GAIN_MIN: f64 = 2.0;

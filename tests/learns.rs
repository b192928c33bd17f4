//! "It learns" (SpacetimeGS backbone issue, item 7): fitting one camera location of a
//! bundled scene bag from its real views raises the PSNR of the bag's held-out "seen"
//! evaluation views (other headings at the camera position) well above the
//! initialisation, with the training-path ground-sphere depth prior (no ground truth).
//!
//! Setting: `bags/intersection_s1.mcap`, location 0, 20 of the 120 views (the centre
//! views) at 48 px over all 10 frames (200 views), 300 steps of batch 4, Lite appearance.
//! Densification is capped at 12 000 Gaussians to keep the test at ~15 s.
//! Measured (dev profile, 2 shared cores, 14 s wall): seen-view PSNR 12.73 dB at the
//! initialisation → 31.19 dB after 300 steps (SSIM 0.915), held-out training-style views
//! 31.25 dB. The bounds below are 3 dB under the measurement.

use std::path::Path;
use stitch4d::train::fit_scene::{
    fit, load_views, scale_schedule, DepthSource, FitConfig, FitError,
};

/// Measured seen-view PSNR after 300 steps: 31.19 dB; bound 3 dB below.
const SEEN_PSNR_MIN: f64 = 28.0;
/// Minimum gain over the initialisation (measured 18.5 dB).
const SEEN_GAIN_MIN: f64 = 15.0;

#[test]
fn fitting_one_location_raises_seen_view_psnr() {
    let bag = Path::new(env!("CARGO_MANIFEST_DIR")).join("bags/intersection_s1.mcap");
    let mut cfg = FitConfig {
        locations: vec![0],
        view_size: 48,
        views: 20,
        held_out: 8,
        depth: DepthSource::GroundSphere,
        eval_every: 100,
        curve_train_views: 8,
        ..Default::default()
    };
    scale_schedule(&mut cfg.train, 300);
    cfg.train.densify.max_gaussians = 12_000;
    let t0 = std::time::Instant::now();
    let rep = fit(&bag, &cfg, false).expect("fit");
    eprintln!("{}", rep.to_table());
    eprintln!("wall {:.1} s", t0.elapsed().as_secs_f64());
    assert_eq!(rep.depth_source, "ground-sphere");
    assert_eq!(rep.train_views, 200);
    assert!(rep.seen.views > 0, "no seen views in the bag");
    assert!(
        rep.seen.psnr >= SEEN_PSNR_MIN,
        "seen PSNR {:.2} < {SEEN_PSNR_MIN}",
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
        rep.held_out.psnr >= SEEN_PSNR_MIN,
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
        Err(FitError::Bag(_))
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

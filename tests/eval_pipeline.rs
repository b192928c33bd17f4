//! End-to-end: the `ci` profile on a tiny generated scene bag produces the JSON report
//! with every key and metrics inside measured two-sided bands; the same seed gives a
//! byte-identical report; the training-set builder gives identical input on a
//! copy of the bag without `/gt` and `/eval` (so it never reads them).
#![allow(clippy::unwrap_used)]

mod eval_common;
use eval_common::{ci_config, tiny_bag};
use stitch4d::depth::SphericalSweepStereo;
use stitch4d::eval::protocol::{evaluate_scene, SuiteReport};
use stitch4d::eval::report::write_reports;
use stitch4d::method::{build_training_set, read_scene};

/// Bands of every cell of the `ci` profile on the tiny bag (see the test).
const CI_PSNR: (f64, f64) = (10.0, 15.0);
const CI_SSIM: (f64, f64) = (0.25, 0.5);

#[test]
fn ci_profile_end_to_end_json_has_all_keys_and_bounded_metrics() {
    let dir = tempfile::tempdir().unwrap();
    let bag = tiny_bag(dir.path(), "tiny.mcap", true);
    let out = dir.path().join("out");
    let cfg = ci_config();
    let scene = evaluate_scene(&bag, &cfg, None, &out).unwrap();
    let suite = SuiteReport::new(vec![scene]);
    let json = write_reports(&out, &suite, None).unwrap();
    eprintln!("{}", stitch4d::eval::report::markdown_table(&suite.mean));
    let obj = json.as_object().unwrap();
    let mut keys: Vec<&String> = obj.keys().collect();
    keys.sort();
    assert_eq!(keys, ["mean", "scenes"]);
    let sc = &json["scenes"][0];
    assert_eq!(sc["name"], "tiny");
    assert!(sc["depth_provider"]
        .as_str()
        .unwrap()
        .contains("spherical-sweep-stereo"));
    assert_eq!(sc["depth_upper_bound"], false);
    // wall clock lives in timings.json, never in report.json (which must be reproducible)
    assert!(sc.get("timings").is_none() && sc.get("total_s").is_none());
    assert!(sc["train"]["stitch4d"]["full"].get("seconds").is_none());
    let timings: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("timings.json")).unwrap()).unwrap();
    let ts = &timings["scenes"][0];
    assert_eq!(ts["name"], "tiny");
    assert!(ts["settings"]["full"]["build_s"].as_f64().unwrap() > 0.0);
    assert!(ts["settings"]["full"]["build"]["depth_s"].as_f64().unwrap() > 0.0);
    assert!(
        ts["settings"]["full"]["train_s"]["stitch4d"]
            .as_f64()
            .unwrap()
            > 0.0
    );
    assert!(ts["total_s"].as_f64().unwrap() > 0.0);
    let d = &sc["diagnostics"]["full"];
    for k in ["depth_abs_rel", "depth_delta1", "mask_iou"] {
        assert!(
            d[k].as_f64().unwrap().is_finite(),
            "diagnostic {k}: {}",
            d[k]
        );
    }
    assert_eq!(d["bridges_disjoint_from_eval"], true);
    assert_eq!(sc["per_location_render"], "union");
    // per-location-nearest: the reference rendering of the per-location sets
    for m in [
        "stitch4d",
        "per-location",
        "no-bridge",
        "no-inter",
        "per-location-nearest",
    ] {
        for s in ["full", "temporal"] {
            for c in ["trajectory", "seen"] {
                for (root, label) in [(&json["mean"], "mean"), (&sc["metrics"], "scene")] {
                    let cell = &root[m][s][c];
                    let psnr = cell["psnr"].as_f64().unwrap_or(f64::NAN);
                    let ssim = cell["ssim"].as_f64().unwrap_or(f64::NAN);
                    // Two-sided: the ci profile's 12 steps barely move the
                    // initialisation; measured 11.8–12.9 dB and SSIM 0.34–0.40 in every
                    // cell. A summed instead of averaged PSNR, or a wrong SSIM constant,
                    // leaves these bands.
                    assert!(
                        (CI_PSNR.0..=CI_PSNR.1).contains(&psnr),
                        "{label} {m}/{s}/{c} psnr {psnr} outside {CI_PSNR:?}"
                    );
                    assert!(
                        (CI_SSIM.0..=CI_SSIM.1).contains(&ssim),
                        "{label} {m}/{s}/{c} ssim {ssim} outside {CI_SSIM:?}"
                    );
                    // no weights given: LPIPS is null, never a silent 0
                    assert!(cell["lpips"].is_null(), "{label} {m}/{s}/{c} lpips");
                    assert!(cell["views"].as_u64().unwrap() > 0);
                }
            }
        }
        // temporal scores only the held-out frames 3 and 7: 2 frames × 2 cameras × 2 headings
        assert_eq!(sc["metrics"][m]["temporal"]["seen"]["views"], 8);
    }
    // the inter term ran for stitch4d only
    assert!(
        sc["train"]["stitch4d"]["full"]["inter_pairs"]
            .as_u64()
            .unwrap()
            > 0
    );
    assert_eq!(sc["train"]["no-inter"]["full"]["inter_pairs"], 0);
    assert_eq!(sc["train"]["no-bridge"]["full"]["bridge_views"], 0);
    // fair budget: every method spends the same total steps per scene
    let steps = cfg.method.iterations;
    assert_eq!(sc["steps_per_scene"], steps);
    for m in ["stitch4d", "per-location", "no-bridge", "no-inter"] {
        for s in ["full", "temporal"] {
            assert_eq!(sc["train"][m][s]["iterations"], steps, "{m}/{s} steps");
        }
    }
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("Fair budget"));
    assert!(md.contains("| stitch4d |") && md.contains("Depth provider"));
    assert!(md.contains("| per-location |") && md.contains("per-location-nearest (reference)"));
    assert!(md.contains("LPIPS: n/a"));
    assert!(out.join("tiny.md").exists());
    assert!(out.join("sheets/tiny_stitch4d_full.png").exists());
}

#[test]
fn training_set_is_identical_without_gt_and_eval_topics() {
    let dir = tempfile::tempdir().unwrap();
    let with = tiny_bag(dir.path(), "with.mcap", true);
    let without = tiny_bag(dir.path(), "without.mcap", false);
    let cfg = ci_config().method;
    let frames: Vec<usize> = (0..10).filter(|f| f % 4 != 3).collect();
    let a = build_training_set(
        &read_scene(&with).unwrap(),
        &frames,
        &cfg,
        &SphericalSweepStereo::default(),
        true,
    )
    .unwrap();
    let b = build_training_set(
        &read_scene(&without).unwrap(),
        &frames,
        &cfg,
        &SphericalSweepStereo::default(),
        true,
    )
    .unwrap();
    assert!(!a.real.is_empty() && !a.bridge_views.is_empty());
    assert_eq!(a.real.len(), b.real.len());
    assert_eq!(a.bridge_views.len(), b.bridge_views.len());
    for (x, y) in a
        .real
        .iter()
        .chain(&a.bridge_views)
        .zip(b.real.iter().chain(&b.bridge_views))
    {
        assert_eq!(x.view.image.data, y.view.image.data);
        assert_eq!(x.view.camera, y.view.camera);
        assert_eq!(x.view.time, y.view.time);
        assert_eq!(
            x.view.weight_map.as_ref().map(|w| &w.data),
            y.view.weight_map.as_ref().map(|w| &w.data)
        );
    }
    assert_eq!(a.init_points, b.init_points);
    assert_eq!(a.frames, vec![0, 1, 2, 4, 5, 6, 8, 9]);
}

#[test]
fn eval_depth_scores_the_stereo_against_ground_truth_and_draws_a_sheet() {
    let dir = tempfile::tempdir().unwrap();
    let bag = tiny_bag(dir.path(), "depth", true);
    let out = dir.path().join("ed");
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_stitch4d"))
        .args(["eval-depth", bag.to_str().unwrap(), "--frame", "1", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("depth_depth.json")).unwrap())
            .unwrap();
    for cam in ["1/0", "1/1"] {
        let all = &j["scores"][cam]["all"];
        let ar = all["abs_rel"].as_f64().unwrap();
        let d1 = all["delta1"].as_f64().unwrap();
        // AbsRel weighs overestimates heavily: since `1fa0a9e` the stereo fills columns
        // with no matched façade with its far range (200 m) instead of a wall at the
        // road's distance, and this small scene's AbsRel rose to ~4 (from < 2) while its
        // δ < 1.25 (below) held; the bound says "sane", δ1 says "good".
        assert!(ar.is_finite() && ar > 0.0 && ar < 6.0, "{cam}: AbsRel {ar}");
        assert!((0.3..=1.0).contains(&d1), "{cam}: δ1 {d1}");
        assert!(all["pixels"].as_u64().unwrap() > 100);
    }
    assert!(j["provider"].as_str().unwrap().contains("sweep"));
    assert!(out.join("depth_depth.png").exists());
    // a frame the bag does not have is an error naming it
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_stitch4d"))
        .args([
            "eval-depth",
            bag.to_str().unwrap(),
            "--frame",
            "99",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(!st.status.success());
    assert!(String::from_utf8_lossy(&st.stderr).contains("frame 99"));
}

/// Same bag, seed and profile → byte-identical `report.json`, whatever the thread count
/// (the rasterizer sums per-tile and per-row partials in a fixed order); another seed
/// changes it. Wall clock goes to `timings.json`, which is not compared.
#[test]
fn same_seed_and_profile_give_a_byte_identical_report() {
    let dir = tempfile::tempdir().unwrap();
    let bag = tiny_bag(dir.path(), "tiny.mcap", true);
    let run = |out: &str, seed: &str, threads: &str| -> Vec<u8> {
        let out = dir.path().join(out);
        let st = std::process::Command::new(env!("CARGO_BIN_EXE_stitch4d"))
            .arg("eval")
            .arg(&bag)
            .args(["--profile", "ci", "--view-size", "16", "--seed", seed])
            .arg("--out")
            .arg(&out)
            .env("RAYON_NUM_THREADS", threads)
            // 16-px views are below LPIPS-Alex's 31 px
            .arg("--no-lpips")
            .output()
            .unwrap();
        assert!(
            st.status.success(),
            "{}",
            String::from_utf8_lossy(&st.stderr)
        );
        assert!(out.join("timings.json").is_file());
        std::fs::read(out.join("report.json")).unwrap()
    };
    let a = run("a", "7", "1");
    let b = run("b", "7", "2");
    assert!(a == b, "report.json differs between two runs of seed 7");
    let c = run("c", "8", "2");
    assert!(a != c, "seed 8 gave the same report as seed 7");
}

/// A street of three cameras runs through the whole protocol: bridges on both segments,
/// L_inter on its boundaries, a trajectory cell per segment, metrics in the ci bands.
#[test]
fn a_three_camera_street_runs_end_to_end_with_cells_on_every_segment() {
    use stitch4d::eval::protocol::Setting;
    use stitch4d::method::MethodKind;
    let dir = tempfile::tempdir().unwrap();
    let mut opts = eval_common::tiny_opts(true);
    opts.scene.locations = 3;
    let bag = dir.path().join("three.mcap");
    stitch4d::generate::write_scene_bag(&opts, &bag, &|_| {}).unwrap();
    let out = dir.path().join("out");
    let mut cfg = ci_config();
    cfg.methods = vec![MethodKind::Stitch4d, MethodKind::PerLocation];
    cfg.settings = vec![Setting::Full];
    let scene = evaluate_scene(&bag, &cfg, None, &out).unwrap();
    let json = write_reports(&out, &SuiteReport::new(vec![scene]), None).unwrap();
    let sc = &json["scenes"][0];
    for m in ["stitch4d", "per-location"] {
        let cells = &sc["metrics"][m]["full"];
        for c in [
            "trajectory",
            "trajectory-segment0",
            "trajectory-segment1",
            "seen",
        ] {
            let psnr = cells[c]["psnr"].as_f64().unwrap_or(f64::NAN);
            assert!(
                (CI_PSNR.0..=CI_PSNR.1).contains(&psnr),
                "{m}/{c} psnr {psnr} outside {CI_PSNR:?}"
            );
            assert!(cells[c]["views"].as_u64().unwrap() > 0, "{m}/{c}");
        }
        assert!(cells.get("trajectory-segment2").is_none());
    }
    // bridges on both segments: per frame, k bridges per segment × the views of a
    // panorama, as many views per panorama as each camera gives; some were drawn
    let k = cfg.method.bridges_per_segment as u64;
    let train = &sc["train"]["stitch4d"]["full"];
    let (real, bridge) = (
        train["real_views"].as_u64().unwrap(),
        train["bridge_views"].as_u64().unwrap(),
    );
    assert!(real > 0 && k > 0);
    assert_eq!(bridge, real / 3 * 2 * k, "{real} real views of 3 cameras");
    let drawn = train["sets"][0]["drawn"].as_array().unwrap();
    assert!(drawn.iter().any(|d| d["bridge"] == true));
    assert!(train["inter_pairs"].as_u64().unwrap() > 0);
    // per-location trained one set per camera
    assert_eq!(
        sc["train"]["per-location"]["full"]["sets"]
            .as_array()
            .unwrap()
            .len(),
        3
    );
}

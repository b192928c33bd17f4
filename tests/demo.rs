//! The README's main job, `stitch4d launch launch_configs/demo.yaml`, with two early
//! checkpoints: the bundled bag is replayed into the launched suite (two ingest nodes,
//! bridge, recon), `stitch4d live-eval` scores the node over DDS against the bag's ground
//! truth and writes the anytime report, and the launch ends by itself with exit 0. In a
//! network namespace of its own with only loopback (DESIGN.md's network rule); needs root
//! for `unshare -n`.
#![allow(clippy::unwrap_used)]

use std::process::Command;

use stitch4d::eval::protocol::{flat_mean_colour, read_eval_views, Condition};
use stitch4d::metrics::psnr;

mod ros_common;
use ros_common::{mean_black_psnr, repo, LIVE_SEEN_PSNR_MIN_DB};

#[test]
fn the_demo_replays_scores_reports_and_ends_by_itself() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let bag = repo().join("bags/intersection_s1.mcap");
    let text = std::fs::read_to_string(repo().join("launch_configs/demo.yaml")).unwrap();
    let mut cfg = String::new();
    for line in text.lines() {
        let t = line.trim_start();
        let line = if t.starts_with("checkpoints_s:") {
            "  checkpoints_s: [12, 50]".to_string()
        } else if t.starts_with("out:") {
            format!("  out: {}", out.display())
        } else if t.starts_with("bag:") {
            format!("  bag: {}", bag.display())
        } else if let Some(w) = t.strip_prefix("lpips_weights:") {
            // the config's own weights (shipped in weights/), made absolute: the main job
            // reports LPIPS from a clean clone with nothing beside it
            let w = w.split('#').next().unwrap_or("").trim();
            format!("  lpips_weights: {}", repo().join(w).display())
        } else {
            line.to_string()
        };
        cfg.push_str(&line);
        cfg.push('\n');
    }
    assert!(cfg.contains("[12, 50]") && cfg.contains(&*out.to_string_lossy()));
    let cfg_path = dir.path().join("demo.yaml");
    std::fs::write(&cfg_path, &cfg).unwrap();
    let log = dir.path().join("launch.log");
    let exe = env!("CARGO_BIN_EXE_stitch4d");
    let script = format!(
        "ip link set lo up; timeout -s INT 400 '{exe}' launch '{cfg}' > '{log}' 2>&1",
        cfg = cfg_path.display(),
        log = log.display()
    );
    let st = Command::new("unshare")
        .args(["-n", "sh", "-c", &script])
        .status()
        .expect("unshare (util-linux) must exist");
    let logs = std::fs::read_to_string(&log).unwrap_or_default();
    let tail: Vec<&str> = logs.lines().rev().take(40).collect();
    let tail = tail.into_iter().rev().collect::<Vec<_>>().join("\n");
    assert!(st.success(), "the demo launch failed ({st}):\n{tail}");
    for needle in [
        "replay done: 40 messages published",
        "replay finished",
        "live-eval finished",
        "live.md",
    ] {
        assert!(logs.contains(needle), "{needle:?} missing:\n{tail}");
    }
    // no node was killed or failed on the way out, and a clean run prints no ERROR line
    // (issue 32: RustDDS's benign shutdown errors are filtered, `cli::init_logging`)
    assert!(!logs.contains("did not stop"), "{tail}");
    // every node's output was heard: no "no subscriber of … matched" warning (ingest and
    // bridge nodes check theirs after a 10 s grace, the replay before it plays)
    let unheard: Vec<&str> = logs
        .lines()
        .filter(|l| l.contains("no subscriber"))
        .collect();
    assert!(
        unheard.is_empty(),
        "in a full suite:\n{}",
        unheard.join("\n")
    );
    let errors: Vec<&str> = logs.lines().filter(|l| l.contains(" ERROR ")).collect();
    assert!(
        errors.is_empty(),
        "{} ERROR lines in a clean demo run:\n{}",
        errors.len(),
        errors.join("\n")
    );

    let j: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("live.json")).unwrap()).unwrap();
    let reqs = j["requests"].as_array().unwrap();
    assert_eq!(reqs.len(), 2, "{j:#}");
    let mut frames_before = 0;
    for r in reqs {
        let asked = r["asked"].as_u64().unwrap();
        assert_eq!(r["answered_ok"], asked, "every view answered: {r:#}");
        assert_eq!(
            (r["lost"].as_u64(), r["refused_count"].as_u64()),
            (Some(0), Some(0))
        );
        let frames = r["frames"].as_array().unwrap().len();
        assert!(
            frames >= frames_before,
            "the window only grows (no window set)"
        );
        frames_before = frames;
    }
    // by the last checkpoint the model holds frames and was scored on all their views
    let last = &reqs[1];
    assert!(frames_before >= 1, "{last:#}");
    let evals = read_eval_views(&bag).unwrap();
    let frames: Vec<usize> = last["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f.as_u64().unwrap() as usize)
        .collect();
    let views_of = |c: Condition| {
        evals
            .iter()
            .filter(|e| e.condition == c && frames.contains(&e.frame))
            .count()
    };
    assert_eq!(
        last["asked"].as_u64().unwrap() as usize,
        views_of(Condition::Trajectory) + views_of(Condition::Seen)
    );
    let all = j["anytime"].as_array().unwrap();
    let (points, flat): (Vec<&serde_json::Value>, Vec<&serde_json::Value>) =
        all.iter().partition(|p| p["method"] == "stitch4d");
    assert_eq!(points.len(), 4, "window and now per checkpoint");
    assert_eq!(flat.len(), 4, "the flat reference beside each point");
    assert!(
        flat.iter().all(|p| p["method"] == "flat-mean-colour"),
        "{all:?}"
    );
    let window_last = points.iter().rfind(|p| p["scope"] == "window").unwrap();
    // the flat reference of the same seen views, recomputed here
    let flat_last = flat.iter().rfind(|p| p["scope"] == "window").unwrap();
    let floor: Vec<f64> = evals
        .iter()
        .filter(|e| e.condition == Condition::Seen && frames.contains(&e.frame))
        .map(|e| psnr(&flat_mean_colour(&e.image), &e.image).unwrap())
        .collect();
    let floor = floor.iter().sum::<f64>() / floor.len() as f64;
    let got = flat_last["seen"]["psnr"].as_f64().unwrap();
    assert!(
        (got - floor).abs() < 1e-9,
        "flat reference {got} vs {floor}"
    );
    assert_eq!(window_last["seconds"], 50.0);
    // a black image over the same seen views, for the bound
    let black = mean_black_psnr(
        evals
            .iter()
            .filter(|e| e.condition == Condition::Seen && frames.contains(&e.frame))
            .map(|e| &e.image),
    );
    let seen = &window_last["seen"];
    assert_eq!(
        seen["views"].as_u64().unwrap() as usize,
        views_of(Condition::Seen)
    );
    let psnr = seen["psnr"].as_f64().unwrap();
    eprintln!(
        "demo: {} frames in the model at 50 s, seen PSNR {psnr:.2} dB (black {black:.2}, flat mean colour {floor:.2}), trajectory {:.2} dB",
        frames.len(),
        window_last["trajectory"]["psnr"].as_f64().unwrap_or(f64::NAN)
    );
    assert!(
        psnr > LIVE_SEEN_PSNR_MIN_DB,
        "renders must show the scene: {psnr:.2} dB (black {black:.2} dB)"
    );
    // measured 23.28 dB against a 16.46 dB floor (the ci profile, 50 s)
    assert!(
        psnr > floor + 4.0,
        "seen views {psnr:.2} dB must clear each view's flat mean colour ({floor:.2} dB) by 4 dB"
    );
    let ssim = seen["ssim"].as_f64().unwrap();
    assert!(ssim > 0.3 && ssim <= 1.0, "{ssim}");
    let l = seen["lpips"].as_f64().unwrap_or(f64::NAN);
    assert!(
        l > 0.0 && l < 0.7,
        "seen LPIPS {l} (null: the weights were not found)"
    );
    // the report a user opens
    let md = std::fs::read_to_string(out.join("live.md")).unwrap();
    assert!(md.contains("anytime.png") && md.contains("| 50 |"), "{md}");
    for png in [
        "anytime.png",
        "sheets/live_seen.png",
        "sheets/live_trajectory.png",
    ] {
        let img = image::open(out.join(png)).unwrap_or_else(|e| panic!("{png}: {e}"));
        assert!(img.width() > 64 && img.height() > 64, "{png}");
    }
}

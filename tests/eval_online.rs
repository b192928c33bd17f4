//! `stitch4d eval --online` on a tiny bag with the `ci` profile: the JSON has the
//! documented shape, the curve is ordered in time, steps grow with the clock, the newest
//! frame's views ("now") are a subset of the window's, and the table, online.json and the
//! PNG plot are written.
#![allow(clippy::unwrap_used)]

mod eval_common;

use eval_common::tiny_bag;

#[test]
fn online_replay_writes_an_anytime_curve() {
    let dir = tempfile::tempdir().unwrap();
    let bag = tiny_bag(dir.path(), "tiny.mcap", true);
    let out = dir.path().join("online");
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_stitch4d"))
        .arg("eval")
        .arg(&bag)
        .args([
            "--online",
            "--profile",
            "ci",
            "--view-size",
            "16",
            "--method",
            "stitch4d",
            "--method",
            "per-location",
            "--checkpoints",
            "0.6,1.5,3",
            "--json",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let stdout = String::from_utf8_lossy(&st.stdout);
    let start = stdout.find('{').expect("JSON on stdout");
    let j: serde_json::Value = serde_json::from_str(&stdout[start..]).expect("JSON");
    let pts = j["anytime"].as_array().expect("anytime");
    // 2 methods × 3 checkpoints × 2 scopes
    assert_eq!(pts.len(), 12, "{j}");
    for m in ["stitch4d", "per-location"] {
        let window: Vec<&serde_json::Value> = pts
            .iter()
            .filter(|p| p["method"] == m && p["scope"] == "window")
            .collect();
        assert_eq!(window.len(), 3);
        let secs: Vec<f64> = window
            .iter()
            .map(|p| p["seconds"].as_f64().unwrap())
            .collect();
        assert_eq!(secs, vec![0.6, 1.5, 3.0]);
        let steps: Vec<u64> = window
            .iter()
            .map(|p| p["steps"].as_u64().unwrap())
            .collect();
        assert!(
            steps[0] >= 1 && steps[0] < steps[1] && steps[1] < steps[2],
            "{steps:?}"
        );
        let frames: Vec<u64> = window
            .iter()
            .map(|p| p["frames_seen"].as_u64().unwrap())
            .collect();
        // 10 fps: by 0.6 s at least frames 0..=6 have arrived (more if a step overran
        // the checkpoint), by 1.5 s all 10
        assert!(
            frames[0] >= 7 && frames[1] == 10 && frames[2] == 10,
            "{m}: {frames:?}"
        );
        for p in &window {
            assert_eq!(p["setting"], "full");
            for cond in ["trajectory", "seen"] {
                let c = &p[cond];
                let psnr = c["psnr"].as_f64().unwrap();
                let ssim = c["ssim"].as_f64().unwrap();
                assert!((5.0..40.0).contains(&psnr), "{cond} PSNR {psnr}");
                assert!((0.0..=1.0).contains(&ssim), "{cond} SSIM {ssim}");
                assert!(c.get("lpips").is_some(), "lpips key (null without weights)");
            }
            assert!(p["engine_mib"].as_f64().unwrap() > 0.0);
        }
        // "now" scores only the newest frame: fewer views than the window
        for p in pts
            .iter()
            .filter(|p| p["method"] == m && p["scope"] == "now")
        {
            let w = window
                .iter()
                .find(|q| q["seconds"] == p["seconds"])
                .unwrap();
            for cond in ["trajectory", "seen"] {
                let (nv, wv) = (
                    p[cond]["views"].as_u64().unwrap(),
                    w[cond]["views"].as_u64().unwrap(),
                );
                assert!(nv > 0 && nv < wv, "{cond}: now {nv} vs window {wv}");
            }
        }
    }
    assert!(out.join("online.json").is_file());
    let png = std::fs::read(out.join("anytime.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    assert!(stdout.contains("traj PSNR"), "table on stdout");
}

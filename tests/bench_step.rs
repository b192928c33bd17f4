//! `stitch4d bench-step`: the phase table of one engine step is complete (its phases sum
//! to the step), the rasterizer phases come from the backend's stage clock, the L_inter
//! pair renders each of its two views once (as many forwards as backwards per step), and
//! `--baseline` runs another binary side by side.

#![allow(clippy::unwrap_used)]

use serde_json::Value;
use std::process::Command;

fn bench(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_stitch4d"))
        .arg("bench-step")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/bags/intersection_s1.mcap"
        ))
        .args(["--profile", "ci", "--steps", "12"])
        .args(args)
        .output()
        .expect("running stitch4d bench-step")
}

fn phase(round: &Value, name: &str) -> f64 {
    round["phases"]
        .as_array()
        .and_then(|p| p.iter().find(|x| x["phase"] == name))
        .and_then(|x| x["ms_per_step"].as_f64())
        .unwrap_or_else(|| panic!("no phase {name:?} in {round}"))
}

#[test]
fn the_phase_table_adds_up_and_the_inter_pair_renders_each_view_once() {
    let out = bench(&["--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(v["profile"], "ci");
    assert_eq!(v["threads"], 2);
    let r = &v["rounds"][0];
    assert_eq!(r["steps"], 12);
    let total = r["ms_per_step"].as_f64().unwrap();
    let sum: f64 = r["phases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["ms_per_step"].as_f64().unwrap())
        .sum();
    assert!(
        total > 0.0 && (sum - total).abs() <= 1e-6 * total,
        "{sum} vs {total}"
    );
    for name in [
        "views: projection",
        "views: raster forward",
        "views: raster backward",
        "views: projection backward",
        "views: loss + copies",
        "L_inter: raster forward",
        "L_inter: raster backward",
        "Adam",
    ] {
        assert!(phase(r, name) > 0.0, "{name}: {r}");
    }
    // no unaccounted time beyond bookkeeping
    assert!(phase(r, "other") < 0.05 * total, "{r}");
    let batch = v["batch_size"].as_f64().unwrap();
    let (f, b) = (
        r["forwards_per_step"].as_f64().unwrap(),
        r["backwards_per_step"].as_f64().unwrap(),
    );
    assert!(
        f > batch,
        "{f} forwards per step: the L_inter pair did not run"
    );
    assert_eq!(f, b, "every forward is followed by one backward");
    assert!(r["per_view_pass"][0].as_f64().unwrap() > 100.0, "{r}");
}

#[test]
fn a_baseline_binary_runs_side_by_side() {
    let me = env!("CARGO_BIN_EXE_stitch4d");
    let out = bench(&["--baseline", me, "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let (a, b) = (&v["this"]["rounds"][0], &v["baseline"]["rounds"][0]);
    // the same binary, the same seed: the same training
    assert_eq!(a["final_loss"], b["final_loss"]);
    assert_eq!(a["gaussians_end"], b["gaussians_end"]);
    assert!(v["speedup"].as_f64().unwrap() > 0.0);
    let table = bench(&["--baseline", me]);
    assert!(table.status.success());
    let text = String::from_utf8_lossy(&table.stdout);
    assert!(
        text.contains("baseline ms") && text.contains("step total"),
        "{text}"
    );
    let bad = bench(&["--baseline", "/nonexistent/stitch4d"]);
    assert!(!bad.status.success());
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains("/nonexistent/stitch4d"),
        "the error names the baseline"
    );
}

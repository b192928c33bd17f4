//! `stitch4d bench-ros --json` on a tiny generated bag: a reconstruction node is started,
//! trains, answers every timed render request with an image, and the JSON has the
//! documented shape (spreads ordered, the transfer case complete). Speeds are not asserted
//! (benchmarks report them; these machines are shared). In a network namespace of its own
//! with only loopback (DESIGN.md's network rule); needs root for `unshare -n`.
#![allow(clippy::unwrap_used)]

use std::process::Command;

#[test]
fn bench_ros_times_renders_of_a_training_node_and_an_image_hop() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("tiny.mcap");
    let exe = env!("CARGO_BIN_EXE_stitch4d");
    let st = Command::new(exe)
        .args(["synth", "--out"])
        .arg(&bag)
        .args([
            "--frames",
            "3",
            "--erp-width",
            "64",
            "--supersample",
            "1",
            "--eval-size",
            "32",
            "--headings",
            "1",
        ])
        .status()
        .unwrap();
    assert!(st.success());
    let out = dir.path().join("bench.json");
    let script = format!(
        "ip link set lo up; '{exe}' bench-ros '{bag}' --requests 5 --request-rate 20 --size 32 \
         --replay-rate 10 --transfer-frames 3 --transfer-width 64 --json > '{out}'",
        bag = bag.display(),
        out = out.display()
    );
    let st = Command::new("unshare")
        .args(["-n", "sh", "-c", &script])
        .status()
        .expect("unshare (util-linux) must exist");
    assert!(st.success());
    let j: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    let r = &j["render"];
    assert_eq!(r["requests"], 5, "{j:#}");
    assert_eq!(r["answered"], 5, "{j:#}");
    assert_eq!(r["ok"], 5, "{j:#}");
    assert_eq!(r["lost"], 0);
    for s in ["round_trip", "node_arrival_to_rendered"] {
        let (p50, p99, max) = (
            r[s]["p50_ms"].as_f64().unwrap(),
            r[s]["p99_ms"].as_f64().unwrap(),
            r[s]["max_ms"].as_f64().unwrap(),
        );
        assert!(p50 > 0.0 && p50 <= p99 && p99 <= max, "{s}: {j:#}");
    }
    // the round trip contains the node's own time
    assert!(
        r["round_trip"]["max_ms"].as_f64().unwrap()
            >= r["node_arrival_to_rendered"]["p50_ms"].as_f64().unwrap(),
        "{j:#}"
    );
    assert!(r["model_steps"][1].as_u64().unwrap() >= r["model_steps"][0].as_u64().unwrap());
    let t = j["transfer"].as_array().unwrap();
    let names: Vec<&str> = t.iter().map(|t| t["transport"].as_str().unwrap()).collect();
    assert_eq!(names, ["dds", "iceoryx2"], "both hops, side by side");
    for t in t {
        assert_eq!(
            (t["width"].as_u64(), t["height"].as_u64()),
            (Some(64), Some(32))
        );
        assert_eq!(t["bytes"], 64 * 32 * 3);
        assert_eq!(t["frames"], 3);
        assert_eq!(t["lost"], 0, "{j:#}");
        assert!(t["per_frame"]["p50_ms"].as_f64().unwrap() > 0.0);
    }
    let ratio = j["dds_over_iceoryx2_p50"].as_f64().unwrap();
    let p50 = |i: usize| t[i]["per_frame"]["p50_ms"].as_f64().unwrap();
    assert!(
        (ratio - p50(0) / p50(1)).abs() < 1e-9 * ratio.max(1.0),
        "{j:#}"
    );
}

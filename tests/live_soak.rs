//! The shortened soak of issue 30, in CI: the bundled 1-s bag looped 70 times as one
//! restamped 70-s stream at 10 fps (`stitch4d bench-live --passes 70`) through the suite
//! launched from launch_configs/demo.yaml with a 10-s sliding window, watched from outside
//! for 80 s, then stopped with SIGINT. Guards what "live" means: every node alive until the
//! stop, the launch stops within 2 s of SIGINT with exit 0, the model keeps up with the
//! cameras (sets per second, bounded latency that does not grow), and memory is flat
//! after the warm-up. In a network namespace of its own with only loopback (DESIGN.md's
//! network rule); needs root for `unshare -n`. The bounds are the targets with
//! room for a loaded CI machine, stated next to each assert; measured figures are in
//! README and the closing note.
#![allow(clippy::unwrap_used)]

use std::process::Command;

mod ros_common;
use ros_common::repo;

#[test]
fn a_long_stream_is_followed_at_camera_rate_with_flat_memory_and_a_prompt_stop() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("soak");
    let exe = env!("CARGO_BIN_EXE_stitch4d");
    let script = format!(
        "ip link set lo up; cd '{repo}'; timeout -s INT 300 '{exe}' bench-live launch_configs/demo.yaml \
         --bag bags/intersection_s1.mcap --passes 70 --duration 80 --warmup-s 25 --window-s 10 --static-refresh-s 25 \
         --out '{out}' --json > '{out}.json' 2> '{out}.err'",
        repo = repo().display(),
        out = out.display()
    );
    std::fs::create_dir_all(&out).unwrap();
    let st = Command::new("unshare")
        .args(["-n", "sh", "-c", &script])
        .status()
        .expect("unshare (util-linux) must exist");
    let log = std::fs::read_to_string(out.join("launch.log")).unwrap_or_default();
    let tail: Vec<&str> = log.lines().rev().take(60).collect();
    let tail = tail.into_iter().rev().collect::<Vec<_>>().join("\n");
    let err = std::fs::read_to_string(format!("{}.err", out.display())).unwrap_or_default();
    assert!(
        st.success(),
        "bench-live failed ({st}):\n{err}\n--- launch log:\n{tail}"
    );
    let r: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("bench_live.json")).unwrap()).unwrap();
    let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
    eprintln!(
        "soak: {} sets in the model, {:.2}/s; model latency p50/p99 {:.0}/{:.0} ms (p50 mid/end {:.0}/{:.0}, p99 max first/second half {:.0}/{:.0}); stop {:.2} s; memory {}",
        r["sets_in_model"],
        f("sets_per_s_after_warmup"),
        r["latency"]["model_p50_ms"].as_f64().unwrap_or(f64::NAN),
        r["latency"]["model_p99_ms"].as_f64().unwrap_or(f64::NAN),
        f("model_p50_ms_mid"),
        f("model_p50_ms_end"),
        f("model_p99_ms_max_first_half"),
        f("model_p99_ms_max_second_half"),
        f("stop_s"),
        r["memory"]
    );
    assert_eq!(r["exit_code"], 0, "{tail}");
    assert_eq!(r["nodes_alive_until_stop"], true, "{tail}");
    // the target: every node stops within 2 s of SIGINT
    assert!(f("stop_s") <= 2.0, "stop took {} s:\n{tail}", f("stop_s"));
    // 10 fps cameras admitted at 5 sets/s (the node's token bucket, --admit-hz 5): the
    // issue's alternative target is ≥ 5/s by a stated policy with every skip counted
    assert!(
        f("sets_per_s_after_warmup") >= 4.5,
        "{} sets/s into the model",
        f("sets_per_s_after_warmup")
    );
    let skipped = r["skipped_admission"].as_u64().unwrap()
        + r["skipped_bridge_busy"].as_u64().unwrap()
        + r["skipped_recon_busy"].as_u64().unwrap();
    assert!(
        skipped > 0,
        "at 10 fps and 5 admitted per second, skips are counted"
    );
    // capture → model p99 target ≤ 1.5 s; and it must not grow over the run
    let p99_end = r["latency"]["model_p99_ms"].as_f64().unwrap();
    assert!(p99_end > 0.0 && p99_end <= 3000.0, "model p99 {p99_end} ms");
    // (2026-12-24: a set could wait 9.5 s on CI for its first step, untrained behind
    // newer ones when steps slowed; a never-trained frame now goes first,
    // `recon::engine::pick_frame`: p99 after the warm-up 250–520 ms here)
    // it must not grow over the run: the p50 over the last 100 sets (20 s at the admitted
    // 5/s) at mid-run and at the end is the trend; the p99 of 100 sets is not a trend
    // measure (one static-scene refresh, work beside the hot path, moves it by seconds:
    // CI measured 302 ms at mid-run and 1668 ms at the end of a run whose first half
    // peaked at 8569 ms; a local run's second half peaked at 4756 ms after 7067 ms in the
    // first), so the tail is held against itself: the highest p99 of the second half is
    // no higher than that of the first half after the warm-up, or 3 s
    let (mid, end) = (f("model_p50_ms_mid"), f("model_p50_ms_end"));
    assert!(
        mid > 0.0 && end <= 1.5 * mid + 300.0,
        "latency grows: p50 {mid} ms at mid-run, {end} ms at the end"
    );
    let (p99_early, p99_late) = (
        f("model_p99_ms_max_first_half"),
        f("model_p99_ms_max_second_half"),
    );
    assert!(
        p99_late > 0.0 && p99_late <= p99_early.max(3000.0),
        "the latency tail grows: p99 peaked at {p99_early} ms in the first half, {p99_late} ms in the second"
    );
    // every latency stage measured: the watcher renders at 2 Hz, so sets are shown
    for k in ["bridge_p50_ms", "model_p50_ms", "render_p50_ms"] {
        let v = r["latency"][k].as_f64().unwrap();
        assert!(v.is_finite() && v > 0.0, "{k} {v}");
    }
    let renders = &r["renders"];
    let (asked, ok) = (
        renders["asked"].as_u64().unwrap(),
        renders["ok"].as_u64().unwrap(),
    );
    assert!(
        asked > 100 && ok * 10 >= asked * 9,
        "renders while streaming: {renders}"
    );
    // the render target while streaming is p50 ≤ 50 ms at 256² (here 100 ms of
    // room for a shared runner)
    let p50 = renders["round_trip_p50_ms"].as_f64().unwrap();
    assert!(p50 > 0.0 && p50 <= 150.0, "render round trip p50 {p50} ms");
    // the depth came from the static scene, and skips are counted, not silent
    assert!(r["static_scene"].as_u64().unwrap() >= 1);
    assert_eq!(r["frames_dropped"], 0, "{tail}");
    // memory flat after the warm-up: the last quarter's median RSS within ±10 % of the
    // first quarter's (the target), every node
    for m in r["memory"].as_array().unwrap() {
        let node = m["node"].as_str().unwrap();
        let growth = m["growth_pct"].as_f64().unwrap();
        assert!(growth.abs() <= 10.0, "{node}: RSS grew {growth:.1} % ({m})");
    }
    for node in ["recon", "bridge", "ingest cam0", "ingest cam1", "replay"] {
        assert!(
            r["memory"]
                .as_array()
                .unwrap()
                .iter()
                .any(|m| m["node"] == node),
            "{node} was not watched: {}",
            r["memory"]
        );
    }
    assert!(out.join("bench_live.png").exists());
}

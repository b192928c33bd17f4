//! Every node process stops cleanly on SIGINT and on SIGTERM at every phase it can be in
//! without input: before it has joined the graph (held at the `node.before_graph`
//! failpoint, right after its signal handlers are in) and idle on the graph with nothing
//! to do. "Cleanly" is exit 0, its closing line logged, within a few seconds. (A signal
//! with a frame set entering the model, mid-render and mid-checkpoint: tests/ros_render.rs,
//! tests/ros_recon_resume.rs; what the launch does with nodes deaf to signals, or that end
//! early: `launch::tests`.)
//!
//! Every run is inside a network namespace of its own with only loopback (DESIGN.md's
//! network rule); needs root for `unshare -n`.
#![allow(clippy::unwrap_used)]

use std::process::Command;

const PARAMS: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/launch_configs/two_cameras.params.yaml"
);

/// The nodes (name, command line, the line each logs when it stops).
fn nodes() -> Vec<(&'static str, String, &'static str)> {
    vec![
        (
            "ingest",
            format!(
                "'{}' --ros-args -p name:=cam0 --params-file '{PARAMS}'",
                env!("CARGO_BIN_EXE_stitch4d-ingest")
            ),
            "camera cam0 stopped: 0 frames published",
        ),
        (
            "bridge",
            format!(
                "'{}' --ros-args --params-file '{PARAMS}' -p profile:=ci",
                env!("CARGO_BIN_EXE_stitch4d-bridge")
            ),
            "bridge stopped: 0 frame sets published",
        ),
        (
            "recon",
            format!(
                "'{}' --ros-args --params-file '{PARAMS}' -p profile:=ci",
                env!("CARGO_BIN_EXE_stitch4d-recon")
            ),
            "stopped after 0 steps",
        ),
        (
            "view",
            format!(
                "'{}' view --bind 127.0.0.1:0",
                env!("CARGO_BIN_EXE_stitch4d")
            ),
            "viewer stopped",
        ),
        (
            "record",
            format!(
                "'{}' record --out \"$d/rec\" /cam0/image_raw:sensor_msgs/msg/Image",
                env!("CARGO_BIN_EXE_stitch4d")
            ),
            "0 messages",
        ),
    ]
}

/// Runs `cmd` (with `$d` a scratch directory) in its own loopback-only namespace, sends
/// `signal` once `ready` is in its log (or after `after_s` when `ready` is empty), and
/// returns the log with `rc=N` and the seconds from the signal to the exit appended. A node
/// still running 20 s after the signal is killed (and so fails the test instead of hanging
/// it: a background job of `sh` ignores SIGINT unless the node handles it itself).
fn signal_when(cmd: &str, env: &str, ready: &str, signal: &str, after_s: f64) -> String {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("node.log");
    let wait = if ready.is_empty() {
        format!("sleep {after_s}")
    } else {
        format!(
            "for i in $(seq 300); do grep -q '{ready}' '{l}' && break; sleep 0.1; done",
            l = log.display()
        )
    };
    let script = format!(
        "ip link set lo up; d='{d}'; {env} {cmd} > '{l}' 2>&1 & pid=$!; {wait}; \
         t0=$(date +%s%N); kill -{signal} $pid; \
         (sleep 20; echo 'still running 20 s after the signal' >> '{l}'; kill -KILL $pid) & dog=$!; \
         wait $pid; rc=$?; t1=$(date +%s%N); kill $dog 2>/dev/null; \
         echo \"rc=$rc\" >> '{l}'; echo \"took_ms=$(( (t1 - t0) / 1000000 ))\" >> '{l}'",
        d = dir.path().display(),
        l = log.display()
    );
    let st = Command::new("unshare")
        .args(["-n", "sh", "-c", &script])
        .status()
        .expect("unshare (util-linux) must exist");
    assert!(st.success());
    std::fs::read_to_string(&log).unwrap()
}

fn assert_clean(node: &str, phase: &str, signal: &str, log: &str, stop_line: &str) {
    assert!(
        log.lines().any(|l| l == "rc=0"),
        "{node} {phase}, SIG{signal}: not a clean exit:\n{log}"
    );
    assert!(
        log.contains(stop_line),
        "{node} {phase}, SIG{signal}: no closing line {stop_line:?}:\n{log}"
    );
    let took_ms: u64 = log
        .lines()
        .find_map(|l| l.strip_prefix("took_ms="))
        .and_then(|t| t.trim().parse().ok())
        .unwrap_or(u64::MAX);
    assert!(
        took_ms < 10_000,
        "{node} {phase}, SIG{signal}: {took_ms} ms from the signal to the exit:\n{log}"
    );
}

#[test]
fn every_node_stops_cleanly_on_a_signal_before_it_joins_the_graph() {
    for (node, cmd, stop_line) in nodes() {
        for signal in ["INT", "TERM"] {
            let log = signal_when(
                &cmd,
                "STITCH4D_FAILPOINT=node.before_graph:1:sleep=1500",
                "failpoint node.before_graph (hit 1)",
                signal,
                0.0,
            );
            assert!(
                log.contains("(hit 1): sleeping 1500 ms"),
                "{node}: never held before the graph:\n{log}"
            );
            assert_clean(node, "before the graph", signal, &log, stop_line);
        }
    }
}

#[test]
fn every_node_idle_on_the_graph_stops_cleanly_on_a_signal() {
    for (node, cmd, stop_line) in nodes() {
        for signal in ["INT", "TERM"] {
            let log = signal_when(&cmd, "", "", signal, 2.0);
            assert_clean(node, "idle on the graph", signal, &log, stop_line);
        }
    }
}

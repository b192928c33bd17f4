//! A camera that bursts (issue 32, silent loss and memory): a Cyclone DDS peer publishes
//! 1000 rgb8 frames at up to 200 Hz to one ingest node, twice (two peer processes). Every
//! frame is accounted for in the node's closing line — published, refused, malformed,
//! dropped waiting for a pose, or lost by the transport (sequence gaps) — and the node's
//! memory after both bursts is bounded well below what it received (not back within
//! 10 % of its start, the issue's target: not met), and it logs no ERROR line. The node runs with the malloc
//! settings the launch gives an ingest node (`launch::node_glibc_tunables`).
//!
//! And a node started with `--limits FILE` refuses what is over those limits.
//!
//! In a network namespace of its own with only loopback (DESIGN.md's network rule); needs
//! root for `unshare -n` and the venv with tests/py/requirements-dds.txt.
#![allow(clippy::unwrap_used)]

mod ros_common;
use ros_common::{netns_stdout, python, repo, value_of};

/// Runs one ingest node (`cam0` of two_cameras.params.yaml; `env` before it, `args` after
/// its executable) in its own loopback-only netns with `$pid` its pid and the Cyclone peer's
/// configuration exported, runs `body` after 2 s, then stops the node with SIGINT and
/// echoes `rc=N`. Returns the script's stdout and the node's log.
fn with_ingest(dir: &std::path::Path, env: &str, args: &str, body: &str) -> (String, String) {
    let log = dir.join("ingest.log");
    let script = format!(
        "{env} '{ingest}' {args} --ros-args -p name:=cam0 --params-file '{params}' > '{log}' 2>&1 & pid=$!; \
         export CYCLONEDDS_URI='file://{xml}'; sleep 2; {body}; \
         kill -INT $pid; wait $pid; echo \"rc=$?\"",
        ingest = env!("CARGO_BIN_EXE_stitch4d-ingest"),
        params = repo().join("launch_configs/two_cameras.params.yaml").display(),
        log = log.display(),
        xml = repo().join("tests/py/cyclonedds-loopback.xml").display(),
    );
    let text = netns_stdout(&script);
    (text, std::fs::read_to_string(&log).unwrap_or_default())
}

/// The peer's burst command: `frames` frames at `rate` Hz.
fn burst(frames: u32, rate: u32) -> String {
    format!(
        "'{}' '{}' --frames {frames} --rate {rate}",
        python().display(),
        repo().join("tests/py/dds_burst.py").display()
    )
}

/// The node's closing line and its five counts: published, refused, malformed, dropped
/// waiting for a pose, lost by the transport.
fn closing_counts(node_log: &str) -> (String, Vec<u64>) {
    let line = node_log
        .lines()
        .find(|l| l.contains("camera cam0 stopped:"))
        .unwrap_or_else(|| panic!("no closing line:\n{node_log}"));
    let counts: Vec<u64> = line[line.find("stopped:").unwrap()..]
        .split(|c: char| !c.is_ascii_digit())
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().unwrap())
        .collect();
    assert_eq!(counts.len(), 5, "{line}");
    (line.to_string(), counts)
}

#[test]
fn peer_a_burst_of_frames_is_accounted_for_and_memory_stays_bounded() {
    let dir = tempfile::tempdir().unwrap();
    let (text, node_log) = with_ingest(
        dir.path(),
        &format!(
            "GLIBC_TUNABLES={}",
            stitch4d::launch::node_glibc_tunables(&["ingest".to_string()])
        ),
        "",
        &format!(
            "kb() {{ grep \"^VmRSS:\" /proc/$pid/status | tr -dc 0-9; }}; echo \"rss0=$(kb)\"; \
             for k in 1 2; do {}; echo \"burst$k=$?\"; sleep 4; echo \"rss$k=$(kb)\"; done",
            burst(1000, 200)
        ),
    );
    eprintln!("{text}");
    let get = |k: &str| -> f64 {
        value_of(&text, k).unwrap_or_else(|| panic!("no {k} in:\n{text}\nnode:\n{node_log}"))
    };
    assert_eq!(get("burst1"), 0.0, "{text}");
    assert_eq!(get("burst2"), 0.0, "{text}");
    assert_eq!(get("rc"), 0.0, "{node_log}");
    // no ERROR line: the node runs past the no-subscriber grace (nothing subscribes to its
    // frames here), which it reports as a warning of its own
    let errors: Vec<&str> = node_log.lines().filter(|l| l.contains(" ERROR ")).collect();
    assert!(
        errors.is_empty(),
        "ERROR lines in a run where nothing failed: {errors:#?}"
    );
    let (line, counts) = closing_counts(&node_log);
    assert_eq!(
        counts.iter().sum::<u64>(),
        2000,
        "every frame of both bursts accounted for: {line}"
    );
    assert!(counts[0] > 1000, "most frames published: {line}");
    let (after1, after2) = (get("rss1") / 1024.0, get("rss2") / 1024.0);
    eprintln!(
        "ingest RSS {:.0} MB before, {after1:.0} MB after one burst, {after2:.0} MB after two; {line}",
        get("rss0") / 1024.0
    );
    // Two bursts are 196 MB of frames; with the ingest node's malloc settings and the
    // vendored RustDDS's bounded caches (patches 7 and 8) it holds +8 MB after both
    // (measured 21 → 29 MB, the same after one burst as after two; +13.5 MB before those
    // patches, +28 to +49 MB with the other nodes' 4-MiB threshold). Not back within 10 %
    // of where it started (issue 32's target: missed by ≈ 6 MB).
    let rise = after2 - get("rss0") / 1024.0;
    assert!(
        rise <= 16.0,
        "{rise:.0} MB more after two bursts ({after1:.0} MB after the first)"
    );
}

/// A node started with `--limits FILE` applies those limits to what it receives: with a
/// widest image of 128 px, every 256×128 frame of a peer is refused naming the limit (and
/// counted), none published; the node keeps running and stops cleanly.
#[test]
fn peer_a_node_started_with_a_limits_file_refuses_frames_over_them() {
    let dir = tempfile::tempdir().unwrap();
    let limits = dir.path().join("limits.json");
    std::fs::write(&limits, r#"{"max_image_width": 128}"#).unwrap();
    let (text, node_log) = with_ingest(
        dir.path(),
        "",
        &format!("--limits '{}'", limits.display()),
        &format!("{}; echo \"burst=$?\"; sleep 1", burst(20, 20)),
    );
    assert_eq!(value_of(&text, "burst"), Some(0.0), "{text}");
    assert_eq!(value_of(&text, "rc"), Some(0.0), "{node_log}");
    assert!(
        node_log.contains("over the limit"),
        "the refusal names the limit:\n{node_log}"
    );
    let (line, counts) = closing_counts(&node_log);
    assert_eq!(counts[0], 0, "nothing over the limit published: {line}");
    assert!(counts[1] >= 1, "{line}");
    assert_eq!(
        counts[1] + counts[4],
        20,
        "every frame refused or counted lost: {line}"
    );
}

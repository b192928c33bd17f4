//! Node settings are ROS 2 parameters, live: a reconstruction node and an ingest node
//! started with `--ros-args` (`-p`, the bundled parameter file, `-r __node:=…`) declare
//! every setting with the value in effect, serve them over the `rcl_interfaces` parameter
//! services, and refuse changes while they run, with the reason; `stitch4d param` is the
//! client (ros2-client's `Client`, the Enhanced service mapping that rclcpp peers use).
//!
//! Every run is inside a network namespace of its own with only loopback (DESIGN.md's
//! network rule); needs root for `unshare -n`.
#![allow(clippy::unwrap_used)]

use std::process::Command;

mod ros_common;
use ros_common::run_in_netns;

fn exe(name: &str) -> String {
    match name {
        "stitch4d" => env!("CARGO_BIN_EXE_stitch4d").into(),
        "recon" => env!("CARGO_BIN_EXE_stitch4d-recon").into(),
        _ => env!("CARGO_BIN_EXE_stitch4d-ingest").into(),
    }
}

#[test]
fn running_nodes_serve_their_settings_as_read_only_parameters() {
    let dir = tempfile::tempdir().unwrap();
    let params = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/launch_configs/two_cameras.params.yaml"
    );
    let out = dir.path().join("out.txt");
    let log = dir.path().join("nodes.log");
    // the recon node renamed (so the file's /stitch4d/recon section is not its own: the rig
    // size by -p), a setting by -p; an ingest node named by -p, the rest from the file
    let script = format!(
        "'{recon}' --ros-args --params-file '{params}' -p render_queue:=4 -p cameras:=2 -r __node:=recon_a >> '{log}' 2>&1 & r=$!; \
         '{ingest}' --ros-args -p name:=cam1 --params-file '{params}' >> '{log}' 2>&1 & i=$!; \
         p='{st}'; o='{out}'; \
         $p param list /stitch4d/recon_a > $o; echo \"list rc=$?\" >> $o; \
         $p param get /stitch4d/recon_a render_queue cameras profile checkpoint_every_s window_s >> $o; echo \"get rc=$?\" >> $o; \
         $p param get /stitch4d/ingest_cam1 index image_topic pose_topic >> $o; echo \"get rc=$?\" >> $o; \
         $p param set /stitch4d/recon_a render_queue 8 >> $o 2>> '{log}'; echo \"set rc=$?\" >> $o; \
         $p param get /stitch4d/recon_a render_queue >> $o; \
         $p param --timeout 2 list /stitch4d/nobody >> $o 2>> '{log}'; echo \"absent rc=$?\" >> $o; \
         kill -INT $r $i; wait $r; echo \"recon rc=$?\" >> $o; wait $i; echo \"ingest rc=$?\" >> $o",
        recon = exe("recon"),
        ingest = exe("ingest"),
        st = exe("stitch4d"),
        out = out.display(),
        log = log.display(),
    );
    run_in_netns(&script);
    let text = std::fs::read_to_string(&out).unwrap();
    let logs = std::fs::read_to_string(&log).unwrap_or_default();
    let tail: String = logs.lines().rev().take(20).collect::<Vec<_>>().join("\n");
    let lines: Vec<&str> = text.lines().collect();
    // every setting of `stitch4d recon --help` is listed (plus use_sim_time)
    for name in [
        "bag",
        "cameras",
        "checkpoint",
        "checkpoint_every_s",
        "config",
        "domain_id",
        "interfaces",
        "limits",
        "method",
        "profile",
        "rate",
        "render_queue",
        "snapshot_every",
        "time_unit_s",
        "use_sim_time",
        "window_s",
    ] {
        assert!(lines.contains(&name), "{name} not listed:\n{text}\n{tail}");
    }
    let want = [
        "list rc=0",
        "render_queue: 4",
        "cameras: 2",
        "profile: ci",
        "checkpoint_every_s: 30.0",
        "window_s: not set",
        "index: 1",
        "image_topic: /cam1/image_raw",
        "pose_topic: /cam1/pose",
        "set rc=1",
        "absent rc=1",
        "recon rc=0",
        "ingest rc=0",
    ];
    for w in want {
        assert!(lines.contains(&w), "{w:?} missing:\n{text}\n{tail}");
    }
    // the refusal names the reason; the value is unchanged
    assert!(
        logs.contains("refused render_queue") && logs.contains("read-only while the node runs"),
        "{tail}"
    );
    assert_eq!(
        lines.iter().filter(|l| **l == "render_queue: 4").count(),
        2,
        "{text}"
    );
    assert!(logs.contains("no reply within"), "{tail}");
}

#[test]
fn an_unknown_or_invalid_parameter_stops_the_node_before_it_joins_the_graph() {
    // refused while parsing the command line, before any DDS participant; still in a
    // loopback-only namespace, so a regression that got further could not reach a network
    for (args, want) in [
        (
            &["--ros-args", "-p", "rendr_queue:=4"][..],
            "has no parameter \"rendr_queue\"",
        ),
        (&["--ros-args", "-p", "render_queue:=-4"][..], "-4"),
        (
            &["--ros-args", "--params-file", "/nonexistent/p.yaml"][..],
            "/nonexistent/p.yaml",
        ),
        (&["--ros-args", "-r", "__ns:=city"][..], "must start with /"),
    ] {
        let o = Command::new("unshare")
            .args([
                "-n",
                "sh",
                "-c",
                "ip link set lo up; exec \"$0\" \"$@\"",
                &exe("recon"),
            ])
            .args(args)
            .output()
            .expect("unshare (util-linux) must exist");
        assert!(!o.status.success(), "{args:?}");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains(want), "{args:?}: {e}");
    }
}

/// `stitch4d launch --dry-run` prints one command line per node, each followed by the
/// settings file it would be started with, which that node's own `--config` reads back;
/// it starts nothing (no DDS participant: it runs outside any network namespace, and
/// ends at once).
#[test]
fn a_dry_run_prints_every_node_with_its_settings_and_starts_nothing() {
    let t0 = std::time::Instant::now();
    let out = Command::new(exe("stitch4d"))
        .args(["launch", "--dry-run"])
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/launch_configs/two_cameras.yaml"
        ))
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    assert!(t0.elapsed().as_secs_f64() < 10.0);
    let text = String::from_utf8_lossy(&out.stdout);
    let commands: Vec<&str> = text
        .lines()
        .filter(|l| l.starts_with(exe("stitch4d").as_str()))
        .collect();
    let kinds: Vec<&str> = commands
        .iter()
        .map(|l| l.split_whitespace().nth(1).unwrap())
        .collect();
    assert_eq!(kinds, ["ingest", "ingest", "bridge", "recon"], "{text}");
    for c in &commands {
        let file = c.split_whitespace().last().unwrap();
        assert!(c.contains("--config"), "{c}");
        // the settings file is printed under its name (the files go with the dry run)
        assert!(text.contains(&format!("\n# {file}\n")), "{file}:\n{text}");
        assert!(!std::path::Path::new(file).exists(), "{file} left behind");
    }
    for want in ["name: cam0", "name: cam1", "- cam0", "cameras: 2"] {
        assert!(text.contains(want), "{want}:\n{text}");
    }
    // `--viewer` adds the browser viewer with its defaults
    let out = Command::new(exe("stitch4d"))
        .args(["launch", "--dry-run", "--viewer"])
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/launch_configs/two_cameras.yaml"
        ))
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    let text = String::from_utf8_lossy(&out.stdout);
    let view: Vec<&str> = text
        .lines()
        .filter(|l| l.starts_with(&format!("{} view --config", exe("stitch4d"))))
        .collect();
    assert_eq!(view.len(), 1, "{text}");
    assert!(text.contains("bind: 127.0.0.1:8080"), "{text}");
}

/// `backend: auto` / `render_backend: auto` on a node: a hardware GPU when there is one,
/// else the CPU reference, said in the log; the node trains and serves on what it found
/// and stops cleanly. (Where only a CPU adapter such as lavapipe exists, as on CI, auto
/// means the CPU.)
#[test]
fn a_recon_node_with_backend_auto_says_what_it_found_and_trains() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("recon.log");
    let script = format!(
        "'{recon}' '{bag}' --profile ci --backend auto --render-backend auto \
         --duration 20 > '{log}' 2>&1; echo \"rc=$?\" >> '{log}'",
        recon = exe("recon"),
        bag = concat!(env!("CARGO_MANIFEST_DIR"), "/bags/intersection_s1.mcap"),
        log = log.display(),
    );
    run_in_netns(&script);
    let l = std::fs::read_to_string(&log).unwrap();
    assert!(l.contains("rc=0"), "{l}");
    let cpu = l.contains("training on the cpu backend");
    let gpu = l.contains("training on the gpu (");
    assert!(cpu ^ gpu, "the training backend is named once:\n{l}");
    if cpu {
        assert!(
            l.contains("backend auto: CPU reference ("),
            "why not a GPU is said:\n{l}"
        );
    }
    assert!(l.contains("render requests on the "), "{l}");
    let steps = l
        .lines()
        .rev()
        .find_map(|x| x.split("stopped after ").nth(1))
        .and_then(|x| x.split_whitespace().next())
        .and_then(|x| x.parse::<u64>().ok())
        .unwrap_or(0);
    assert!(steps > 0, "it trained:\n{l}");
}

//! `stitch4d record` against `stitch4d replay` over DDS, in a network namespace with only
//! loopback (DESIGN.md's network rule; needs root for `unshare -n`): a recording of two
//! real cameras (written by Python `rosbags`, `tests/py/interop.py record`: raw bgr8 +
//! PoseStamped, PNG CompressedImage + a /tf_static chain) is replayed onto the graph and
//! recorded again; the new rosbag2 directory must read in rosbags (its metadata.yaml),
//! hold every message, and import to exactly the bundled frames.
#![allow(clippy::unwrap_used)]

use std::process::Command;

use stitch4d::training_reader::TrainingReader;

mod ros_common;
use ros_common::{our_log_lines, python, repo};

fn py_json(args: &[&str]) -> serde_json::Value {
    let out = Command::new(python())
        .arg(repo().join("tests/py/interop.py"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "interop.py {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn peer_record_of_a_replayed_recording_keeps_every_message() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("street_rec");
    let bag = repo().join("bags/intersection_s1.mcap");
    py_json(&["record", bag.to_str().unwrap(), rec.to_str().unwrap()]);
    let again = dir.path().join("again");
    let log = |n: &str| dir.path().join(format!("{n}.log"));
    let exe = env!("CARGO_BIN_EXE_stitch4d");
    let script = format!(
        "set -e; ip link set lo up; \
         '{exe}' replay '{rec}' --delay 6 --clock 50 > '{lp}' 2>&1 & rp=$!; \
         '{exe}' record -o '{again}' --duration 10 /front/image_raw /front/pose \
           /back/image_raw/compressed /tf_static /clock > '{lr}' 2>&1; \
         wait $rp",
        rec = rec.display(),
        again = again.display(),
        lp = log("replay").display(),
        lr = log("record").display(),
    );
    let st = Command::new("unshare")
        .args(["-n", "sh", "-c", &script])
        .status()
        .expect("unshare (util-linux) must exist");
    let logs = ["replay", "record"]
        .iter()
        .map(|n| format!("--- {n} ---\n{}", our_log_lines(&log(n)).join("\n")))
        .collect::<Vec<_>>()
        .join("\n");
    assert!(st.success(), "replay/record failed ({st}):\n{logs}");
    let rec_out = std::fs::read_to_string(log("record")).unwrap();
    // the recorder heard every topic: the replay does not warn that nobody did
    let replay_out = std::fs::read_to_string(log("replay")).unwrap();
    assert!(!replay_out.contains("no subscriber ever matched"), "{logs}");
    // type and QoS learnt from the replay's publishers
    assert!(
        rec_out.contains("recording /tf_static (tf2_msgs/msg/TFMessage; 1 publisher(s), reliable, transient-local)"),
        "{logs}"
    );
    // every message of the recording arrived once (reliable publishers, reliable reader)
    let v = py_json(&["readdir", again.to_str().unwrap()]);
    let topics = v["topics"].as_object().unwrap();
    let count = |t: &str| topics[t]["count"].as_u64().unwrap();
    assert_eq!(count("/front/image_raw"), 11, "{v:#}\n{logs}");
    assert_eq!(count("/back/image_raw/compressed"), 11);
    assert_eq!(count("/tf_static"), 1);
    assert_eq!(count("/front/pose"), 2);
    let src = py_json(&["readdir", rec.to_str().unwrap()]);
    let clocks = count("/clock");
    assert_eq!(
        src["count"].as_u64().unwrap() + clocks,
        v["count"].as_u64().unwrap(),
        "as many messages as the source recording, plus /clock"
    );
    // /clock: the bag's time at 50 Hz over its 2.1 s, never backwards, within the bag
    assert!((60..=130).contains(&clocks), "{clocks} /clock messages");
    let (start, end) = (src["start"].as_u64().unwrap(), src["end"].as_u64().unwrap());
    let mut last = 0u64;
    for m in stitch4d::bag::BagReader::read_topic::<stitch4d::msgs::rosgraph_msgs::Clock>(
        &again, "/clock",
    )
    .unwrap()
    {
        let t = m.unwrap().1.clock.to_nanos();
        assert!(
            t >= last && (start..=end).contains(&t),
            "{t} after {last}, bag {start}..{end}"
        );
        last = t;
    }
    assert_eq!(
        topics["/back/image_raw/compressed"]["type"],
        "sensor_msgs/msg/CompressedImage"
    );
    assert_eq!(v["messages"], v["count"]);
    // and it imports to exactly the bundled frames
    let scene = dir.path().join("scene.mcap");
    let o = Command::new(exe)
        .args(["bag", "import", again.to_str().unwrap(), "--rig"])
        .arg(repo().join("launch_configs/recorded_street.yaml"))
        .arg("-o")
        .arg(&scene)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bundled: Vec<_> = TrainingReader::open(&bag)
        .unwrap()
        .map(|s| s.unwrap())
        .collect();
    let got: Vec<_> = TrainingReader::open(&scene)
        .unwrap()
        .map(|s| s.unwrap())
        .collect();
    assert_eq!(got.len(), bundled.len());
    for (a, b) in got.iter().zip(&bundled) {
        for (ca, cb) in a.cameras.iter().zip(&b.cameras) {
            assert_eq!(
                ca.rgb.data, cb.rgb.data,
                "set {} camera {}",
                a.frame_index, ca.camera
            );
            assert!(ca.pose.translation.distance(cb.pose.translation) < 1e-9);
        }
    }
}

/// A replay that nobody hears (here: the only listener would be on another DDS domain)
/// says so, naming the topics and its domain, before and after playing.
#[test]
fn a_replay_nobody_hears_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("replay.log");
    let ingest_log = dir.path().join("ingest.log");
    let exe = env!("CARGO_BIN_EXE_stitch4d");
    // the replay on domain 7; an ingest node on domain 0 with no bridge to hear it
    let script = format!(
        "ip link set lo up; \
         '{exe}' ingest --name cam0 --index 0 --image-topic /cam0/image_raw \
           --pose-topic /cam0/pose --duration 12 > '{ingest_log}' 2>&1 & p=$!; \
         '{exe}' replay '{bag}' --delay 1 --domain-id 7 \
         --topics /cam0/image_raw,/cam0/pose > '{log}' 2>&1; wait $p",
        bag = repo().join("bags/intersection_s1.mcap").display(),
        log = log.display(),
        ingest_log = ingest_log.display(),
    );
    let st = Command::new("unshare")
        .args(["-n", "sh", "-c", &script])
        .status()
        .expect("unshare (util-linux) must exist");
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(st.success(), "{text}");
    assert!(
        text.contains("no subscriber of /cam0/image_raw, /cam0/pose matched")
            && text.contains("DDS domain 7")
            && text.contains("no subscriber ever matched /cam0/image_raw, /cam0/pose"),
        "{text}"
    );
    // a node's output nobody subscribes to is reported once, after the grace
    let ingest = std::fs::read_to_string(&ingest_log).unwrap();
    assert_eq!(
        ingest
            .matches(
                "no subscriber of /stitch4d/camera_frames matched after 10.0 s on DDS domain 0"
            )
            .count(),
        1,
        "{ingest}"
    );
}

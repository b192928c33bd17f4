//! The node suite on a real DDS graph, fed by cameras that are not ours.
//!
//! In a network namespace of its own with only loopback (DESIGN.md's network rule), a
//! Python peer (tests/py/dds_camera_publisher.py, Eclipse Cyclone DDS) plays the bundled
//! intersection bag's two cameras as live cameras would: sensor_msgs/msg/Image (rgb8) and
//! geometry_msgs/msg/PoseStamped per camera, stamped with the wall clock, at 10 fps; no
//! /scene/info, no project type. `stitch4d launch launch_configs/two_cameras.yaml` starts
//! two ingest nodes, one bridge and one reconstruction node as separate processes; the
//! render peer
//! (tests/py/dds_render_client.py) waits until the status reports all 10 frame sets in
//! the model and 60 steps, then asks for every seen-camera evaluation view of the bag at
//! its live time. cam1's peer also sends four broken frames (an unsupported encoding, data
//! cut short, a square image, a duplicate stamp), which its ingest node must refuse, by
//! reason, without losing a good one. The renders are scored against the bag's ground truth.
//!
//! Needs root for `unshare -n` and the venv with tests/py/requirements-dds.txt
//! (`STITCH4D_PYTHON`); missing either fails. `cargo test -- --skip peer_` opts out.
#![allow(clippy::unwrap_used)]

use std::process::Command;

use stitch4d::eval::protocol::{read_eval_views, Condition};
use stitch4d::method::read_scene;
use stitch4d::msgs::convert::rgb8_image;
use stitch4d::msgs::std_msgs::Header;

mod ros_common;
use ros_common::{
    assert_every_set_in, our_log_lines, python, read_results, repo, request_json, result_by_id,
    score_renders, shipped_config_as_test, shipped_config_with_test_preset, write_requests, Req,
    LIVE_SEEN_PSNR_MIN_DB,
};

#[test]
fn peer_cameras_feed_ingest_bridge_and_recon_whose_renders_show_the_scene() {
    let py = python();
    let bag = repo().join("bags/intersection_s1.mcap");
    let scene = read_scene(&bag).unwrap();
    let evals = read_eval_views(&bag).unwrap();
    let dir = tempfile::tempdir().unwrap();
    // the cameras' frames for the peer: raw rgb8 and poses, nothing else from the bag
    let frames_dir = dir.path().join("frames");
    std::fs::create_dir(&frames_dir).unwrap();
    let first = scene.frames[0].stamp_ns;
    let pano = &scene.frames[0].cameras[0].rgb;
    for (f, fs) in scene.frames.iter().enumerate() {
        for c in &fs.cameras {
            let img = rgb8_image(Header::default(), &c.rgb).unwrap();
            std::fs::write(frames_dir.join(format!("{f}_{}.rgb", c.camera)), img.data).unwrap();
        }
    }
    let poses: Vec<serde_json::Value> = scene.frames[0]
        .cameras
        .iter()
        .map(|c| {
            let (t, q) = (c.pose.translation, c.pose.rotation);
            serde_json::json!([t.x, t.y, t.z, q.x, q.y, q.z, q.w])
        })
        .collect();
    let spec = serde_json::json!({
        "width": pano.width,
        "height": pano.height,
        "cameras": ["cam0", "cam1"],
        "offsets_ns": scene.frames.iter().map(|f| f.stamp_ns - first).collect::<Vec<_>>(),
        "poses": poses,
    });
    std::fs::write(frames_dir.join("frames.json"), spec.to_string()).unwrap();
    // live stamps: the cameras start 8 s from now (the nodes are up and discovered)
    let base_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
        + 8_000_000_000;
    let mut reqs = Vec::new();
    for (k, e) in evals
        .iter()
        .filter(|e| e.condition == Condition::Seen)
        .enumerate()
    {
        let live_stamp = base_ns + (scene.frames[e.frame].stamp_ns - first);
        reqs.push(Req {
            id: k as u64,
            json: request_json(k as u64, live_stamp, &e.camera, 0.0),
            truth: Some(e.image.clone()),
        });
    }
    let req_file = write_requests(dir.path(), &reqs);
    let out = dir.path().join("out");
    let log = |n: &str| dir.path().join(format!("{n}.log"));
    let xml = repo().join("tests/py/cyclonedds-loopback.xml");
    assert_eq!(
        scene.info.camera_height_m, 2.5,
        "the launch config's camera height"
    );
    let script = format!(
        "set -e; ip link set lo up; export CYCLONEDDS_URI='file://{xml}'; \
         '{exe}' launch '{cfg}' > '{ll}' 2>&1 & pl=$!; \
         '{py}' '{publisher}' --frames '{frames}' --base-ns {base_ns} --bad-camera 1 > '{lp}' 2>&1 & pp=$!; \
         set +e; '{py}' '{client}' --requests '{req}' --out '{out}' --min-step 60 --min-frames {n} --settle-steps 300 --timeout 400; rc=$?; \
         kill -INT $pl $pp 2>/dev/null; wait $pl; echo $? > '{lrc}'; wait; exit $rc",
        xml = xml.display(),
        exe = env!("CARGO_BIN_EXE_stitch4d"),
        cfg = shipped_config_as_test("two_cameras.yaml", dir.path()).display(),
        ll = log("launch").display(),
        lrc = log("launch_rc").display(),
        lp = log("publisher").display(),
        py = py.display(),
        publisher = repo().join("tests/py/dds_camera_publisher.py").display(),
        frames = frames_dir.display(),
        client = repo().join("tests/py/dds_render_client.py").display(),
        req = req_file.display(),
        out = out.display(),
        n = scene.frames.len(),
    );
    let st = Command::new("unshare")
        .args(["-n", "sh", "-c", &script])
        .status()
        .expect("unshare (util-linux) must exist");
    let logs = ["publisher", "launch"]
        .iter()
        .map(|n| {
            let lines = our_log_lines(&log(n));
            let tail: Vec<&str> = lines.iter().map(String::as_str).rev().take(15).collect();
            format!(
                "--- {n} ---\n{}",
                tail.into_iter().rev().collect::<Vec<_>>().join("\n")
            )
        })
        .collect::<Vec<_>>()
        .join("\n");
    assert!(
        st.success(),
        "the render peer did not get every result ({st}); logs:\n{logs}"
    );
    let status = assert_every_set_in(&out, scene.frames.len());
    let launch_log = std::fs::read_to_string(log("launch")).unwrap();
    // cam1's peer also sent 7 broken frames (a 2x1 first frame, encoding, short data,
    // not 2:1, a duplicate stamp, a stamp in 2038, another camera's frame_id) and a pose in
    // another frame: refused with the reason, nothing else lost (issue 32: one bad frame
    // cannot disable a camera)
    for (cam, refused) in [("cam0", 0), ("cam1", 7)] {
        let want = format!(
            "camera {cam} stopped: {} frames published, {refused} refused",
            scene.frames.len()
        );
        assert!(launch_log.contains(&want), "no {want:?} in:\n{logs}");
    }
    for reason in [
        "camera cam1: unsupported image encoding \"yuv422\"",
        "camera cam1: image size mismatch",
        "camera cam1: panorama 128x128 is not equirectangular",
        "camera cam1: stamp",
        "its size was not confirmed by the next frame",
        "ahead of this node's clock",
        "image frame_id \"cam0\", this camera's images are \"cam1\"",
        "camera cam1: pose refused: pose in frame \"map\"",
    ] {
        assert!(launch_log.contains(reason), "no {reason:?} in:\n{logs}");
    }
    // SIGINT to the launcher stopped every node cleanly
    let rc = std::fs::read_to_string(log("launch_rc")).unwrap();
    assert_eq!(rc.trim(), "0", "launch exit status; logs:\n{logs}");
    assert!(launch_log.contains("suite stopped"), "{logs}");
    let results = read_results(&out);
    assert_eq!(results.len(), reqs.len());
    let by_id = |id: u64| result_by_id(&results, id);
    let (mean, black) = score_renders(&reqs, &by_id, &out);
    let lat = status["latency_ms"].as_f64().unwrap_or(f64::NAN);
    eprintln!(
        "live suite (peer cameras → 2 ingest → bridge → recon): mean PSNR {mean:.2} dB over {} \
         seen views (black {black:.2} dB); newest set's latency {lat:.0} ms",
        reqs.len()
    );
    assert!(
        mean > LIVE_SEEN_PSNR_MIN_DB,
        "renders must show the scene: {mean:.2} dB (black {black:.2} dB); logs:\n{logs}"
    );
}

/// A node that dies is reported by name and the launch exits non-zero: the reconstruction
/// node refuses a damaged checkpoint at start (and leaves it as it was).
#[test]
fn launch_reports_a_node_that_dies_and_exits_non_zero() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("damaged.ckpt");
    std::fs::write(&ckpt, b"not a checkpoint").unwrap();
    let cfg = dir.path().join("suite.yaml");
    let text = shipped_config_with_test_preset("two_cameras.yaml").replace(
        "  time_unit_s: 1.0",
        &format!("  time_unit_s: 1.0\n  checkpoint: {}", ckpt.display()),
    );
    std::fs::write(&cfg, text).unwrap();
    let out = Command::new("unshare")
        .args(["-n", "sh", "-c"])
        .arg(format!(
            "ip link set lo up; timeout 120 '{}' launch '{}'",
            env!("CARGO_BIN_EXE_stitch4d"),
            cfg.display()
        ))
        .output()
        .expect("unshare (util-linux) must exist");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "launch must fail:\n{err}");
    assert_ne!(
        out.status.code(),
        Some(124),
        "launch did not notice the dead node:\n{err}"
    );
    assert!(err.contains("node recon failed"), "{err}");
    assert!(
        err.contains("cannot resume from"),
        "the node's own reason: {err}"
    );
    assert_eq!(
        std::fs::read(&ckpt).unwrap(),
        b"not a checkpoint",
        "checkpoint kept"
    );
}

/// Plays `replayed` (a bag or a recording; `replay_args` e.g. `--topics …`) into the suite
/// of `launch_config` (a shipped config's name, or a path), has the render peer ask for the bundled bag's seen views at their
/// stamps + `stamp_offset_ns` once all sets are in and 60 steps ran, and checks the renders
/// against the bag's ground truth (mean PSNR > 15 dB and > black + 5 dB). `sidecars` are
/// shell commands started before the suite and stopped with it by SIGINT. Returns the
/// replay's and the launch's log lines of ours.
fn replay_into_suite_and_score(
    launch_config: &str,
    replayed: &std::path::Path,
    replay_args: &str,
    stamp_offset_ns: u64,
    what: &str,
    sidecars: &[String],
) -> String {
    let py = python();
    let bag = repo().join("bags/intersection_s1.mcap");
    let scene = read_scene(&bag).unwrap();
    let evals = read_eval_views(&bag).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let reqs: Vec<Req> = evals
        .iter()
        .filter(|e| e.condition == Condition::Seen)
        .enumerate()
        .map(|(k, e)| Req {
            id: k as u64,
            json: request_json(
                k as u64,
                scene.frames[e.frame].stamp_ns + stamp_offset_ns,
                &e.camera,
                0.0,
            ),
            truth: Some(e.image.clone()),
        })
        .collect();
    let req_file = write_requests(dir.path(), &reqs);
    let out = dir.path().join("out");
    let log = |n: &str| dir.path().join(format!("{n}.log"));
    let exe = env!("CARGO_BIN_EXE_stitch4d");
    let side: String = sidecars
        .iter()
        .map(|c| format!("{c} & side=\"$side $!\"; "))
        .collect();
    let script = format!(
        "set -e; ip link set lo up; export CYCLONEDDS_URI='file://{xml}'; side=''; {side}\
         '{exe}' launch '{cfg}' > '{ll}' 2>&1 & pl=$!; \
         '{exe}' replay '{rec}' --delay 3 {replay_args} > '{lr}' 2>&1 & pr=$!; \
         set +e; '{py}' '{client}' --requests '{req}' --out '{out}' --min-step 60 --min-frames {n} --settle-steps 300 --timeout 400; rc=$?; \
         kill -INT $pl $pr $side 2>/dev/null; wait; exit $rc",
        xml = repo().join("tests/py/cyclonedds-loopback.xml").display(),
        // a shipped config by name (with the test preset), or a file of the test's own
        cfg = if launch_config.contains('/') {
            std::path::PathBuf::from(launch_config)
        } else {
            shipped_config_as_test(launch_config, dir.path())
        }
        .display(),
        ll = log("launch").display(),
        lr = log("replay").display(),
        rec = replayed.display(),
        py = py.display(),
        client = repo().join("tests/py/dds_render_client.py").display(),
        req = req_file.display(),
        out = out.display(),
        n = scene.frames.len(),
    );
    let st = Command::new("unshare")
        .args(["-n", "sh", "-c", &script])
        .status()
        .expect("unshare (util-linux) must exist");
    let ours = |n: &str| our_log_lines(&log(n)).join("\n");
    let logs = format!(
        "--- replay ---\n{}\n--- launch ---\n{}",
        ours("replay"),
        ours("launch")
    );
    assert!(
        st.success(),
        "the render peer did not get every result ({st}); logs:\n{logs}"
    );
    assert_every_set_in(&out, scene.frames.len());
    let results = read_results(&out);
    let by_id = |id: u64| result_by_id(&results, id);
    let (mean, black) = score_renders(&reqs, &by_id, &out);
    eprintln!(
        "{what} replayed into the launched suite: mean PSNR {mean:.2} dB over {} seen views (black {black:.2} dB)",
        reqs.len()
    );
    assert!(
        mean > LIVE_SEEN_PSNR_MIN_DB,
        "renders must show the scene: {mean:.2} dB (black {black:.2} dB); logs:\n{logs}"
    );
    logs
}

/// `stitch4d replay` plays the bundled bag's camera topics (original bytes and stamps,
/// images before poses as recorded) into a suite started by `stitch4d launch`; the render
/// peer asks for the bag's seen views at the bag's own stamps.
#[test]
fn peer_renders_a_bag_replayed_into_a_launched_suite() {
    let bag = repo().join("bags/intersection_s1.mcap");
    let logs = replay_into_suite_and_score(
        "two_cameras.yaml",
        &bag,
        "--topics /cam0/image_raw,/cam0/pose,/cam1/image_raw,/cam1/pose",
        0,
        "bag",
        &[],
    );
    assert!(
        logs.contains("replay done: 40 messages published"),
        "{logs}"
    );
}

/// A recording of real cameras (written by `rosbags`, `tests/py/interop.py record`: one
/// raw bgr8 camera with a 1 Hz PoseStamped topic whose first message comes after two
/// images, one PNG CompressedImage camera whose pose is only a two-level `/tf_static`
/// chain, wall-clock stamps jittered by ±4 ms, a half-size and a duplicated frame) replayed
/// by `stitch4d replay` into the suite of `launch_configs/recorded_street.yaml`: the
/// `/tf_static` pose source of the ingest node works live, all 10 sets reach the model,
/// and the seen views render the scene at the recording's stamps.
#[test]
fn peer_a_recording_with_a_tf_static_camera_replays_into_a_launched_suite() {
    let py = python();
    let bag = repo().join("bags/intersection_s1.mcap");
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("street_rec");
    let o = Command::new(&py)
        .arg(repo().join("tests/py/interop.py"))
        .args(["record", bag.to_str().unwrap(), rec.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "interop.py record failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    // the recording's stamps are the bag's moved to wall-clock time (interop.py's base)
    const BASE_NS: u64 = 1_700_000_000 * 1_000_000_000;
    let logs =
        replay_into_suite_and_score("recorded_street.yaml", &rec, "", BASE_NS, "recording", &[]);
    // the back camera's pose came from the /tf_static chain; each camera's bad frame was
    // refused and the ten good ones published
    assert!(
        logs.contains("camera back: pose from /tf_static frame \"back_cam\""),
        "{logs}"
    );
    for cam in ["front", "back"] {
        assert!(
            logs.contains(&format!(
                "camera {cam} stopped: 10 frames published, 1 refused"
            )),
            "{cam}: {logs}"
        );
    }
}

/// Bridges from a remote view model: the suite of `launch_configs/remote_synthesis.yaml`
/// (bridge node with `synthesizer: remote`) asks a Cyclone DDS Python peer serving
/// `stitch4d/srv/SynthesizeView` (tests/py/dds_synth_server.py: the endpoints blended by
/// the bridge's position, confidence 0.75; its first request refused with "model warming
/// up") for every bridge of the replayed bag. `stitch4d record` keeps the bridge node's
/// frame sets: every bridge but the refused one is the peer's blend (±1 level), the
/// refused one came from the depth warp, nothing is lost, and the renders still show the
/// scene.
#[test]
fn peer_bridges_come_from_a_remote_synthesis_service() {
    use stitch4d::bag::BagReader;
    use stitch4d::msgs::stitch4d::FrameSet;
    let py = python();
    let bag = repo().join("bags/intersection_s1.mcap");
    let dir = tempfile::tempdir().unwrap();
    let stats = dir.path().join("synth_stats.json");
    let rec = dir.path().join("frame_sets");
    let exe = env!("CARGO_BIN_EXE_stitch4d");
    let sidecars = [
        format!(
            "'{py}' '{server}' --refuse-first 1 --stats '{stats}' > '{log}' 2>&1",
            py = py.display(),
            server = repo().join("tests/py/dds_synth_server.py").display(),
            stats = stats.display(),
            log = dir.path().join("synth.log").display(),
        ),
        format!(
            "'{exe}' record -o '{rec}' /stitch4d/frame_sets > '{log}' 2>&1",
            rec = rec.display(),
            log = dir.path().join("record.log").display(),
        ),
    ];
    let logs = replay_into_suite_and_score(
        "remote_synthesis.yaml",
        &bag,
        "--topics /cam0/image_raw,/cam0/pose,/cam1/image_raw,/cam1/pose",
        0,
        "bag with remote bridges",
        &sidecars,
    );
    // the recorder and the peer stop on SIGINT after the suite; wait for their files
    let t = std::time::Instant::now();
    while !(stats.exists() && rec.join("metadata.yaml").exists()) && t.elapsed().as_secs() < 30 {
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    let peer = || std::fs::read_to_string(dir.path().join("synth.log")).unwrap_or_default();
    let stats: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&stats)
            .unwrap_or_else(|e| panic!("no peer stats ({e}); peer:\n{}", peer())),
    )
    .unwrap();
    let sets: Vec<FrameSet> = BagReader::read_topic::<FrameSet>(&rec, "/stitch4d/frame_sets")
        .unwrap()
        .map(|m| m.unwrap().1)
        .collect();
    assert_eq!(sets.len(), 10, "every set recorded; logs:\n{logs}");
    let (mut blends, mut other, mut worst) = (0, 0, 0i32);
    for set in &sets {
        assert!(!set.bridges.is_empty(), "set {} has no bridges", set.index);
        let pos = |p: &stitch4d::msgs::geometry_msgs::Pose| {
            glam::DVec3::new(p.position.x, p.position.y, p.position.z)
        };
        let frame = |cam: u32| {
            set.frames
                .iter()
                .find(|f| f.camera == cam)
                .unwrap_or_else(|| panic!("set {}: camera {cam} absent", set.index))
        };
        for b in &set.bridges {
            let (fa, fb) = (frame(b.camera_a), frame(b.camera_b));
            let c = pos(&b.pose);
            let da = c.distance(pos(&set.rig_poses[b.camera_a as usize]));
            let db = c.distance(pos(&set.rig_poses[b.camera_b as usize]));
            let t = da / (da + db);
            let diff = fa
                .image
                .data
                .iter()
                .zip(&fb.image.data)
                .zip(&b.image.data)
                .map(|((&x, &y), &got)| {
                    let want = ((1.0 - t) * x as f64 + t * y as f64).round() as i32;
                    (want - got as i32).abs()
                })
                .max()
                .unwrap();
            let conf: Vec<f32> = b
                .confidence
                .data
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            if diff <= 1 && conf.iter().all(|&v| v == 0.75) {
                blends += 1;
                worst = worst.max(diff);
            } else {
                other += 1;
            }
        }
    }
    let total = blends + other;
    eprintln!(
        "remote bridges: {blends} of {total} from the peer (worst level error {worst}), {other} from the depth warp; peer stats {stats}"
    );
    assert_eq!(stats["requests"], total as u64, "one request per bridge");
    assert_eq!(stats["refused"], 1);
    // the time each request carries: seconds since the bridge node's first set — one per
    // set, 0.1 s apart (the bag's 10 fps), the first 0
    let times: Vec<f64> = stats["times"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|t| t.as_f64())
        .collect();
    assert_eq!(times.len(), sets.len(), "one time per set: {times:?}");
    assert!(times[0].abs() < 1e-6, "{times:?}");
    assert!(
        times.windows(2).all(|w| (w[1] - w[0] - 0.1).abs() < 0.01),
        "sets 0.1 s apart: {times:?}"
    );
    assert_eq!(
        other, 1,
        "exactly the refused bridge came from the fallback"
    );
    assert!(
        logs.contains(
            "/stitch4d/synthesize_view gave no bridge: refused (status 2): model warming up"
        ),
        "{logs}"
    );
    assert!(
        logs.contains(&format!(
            "bridges: {blends} from /stitch4d/synthesize_view, 1 from the depth warp"
        )),
        "{logs}"
    );
}

/// Node frames through shared memory: the suite of `launch_configs/two_cameras.yaml` with
/// `frames: iceoryx2` (a prefix of this test's own) passes camera frames and frame sets
/// over iceoryx2 instead of DDS; the replayed bag's 10 sets all reach the model and the
/// renders show the scene.
#[test]
fn peer_frames_travel_over_iceoryx2_between_the_suites_nodes() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = format!("stitch4d_test_{}", std::process::id());
    let cfg = dir.path().join("shm.yaml");
    let two = shipped_config_with_test_preset("two_cameras.yaml");
    let shm = two.replace(
        "frames: dds ",
        &format!("shm_prefix: {prefix}\nframes: iceoryx2 "),
    );
    assert_ne!(shm, two, "two_cameras.yaml names its frame transport");
    std::fs::write(&cfg, shm).unwrap();
    let bag = repo().join("bags/intersection_s1.mcap");
    let logs = replay_into_suite_and_score(
        cfg.to_str().unwrap(),
        &bag,
        "--topics /cam0/image_raw,/cam0/pose,/cam1/image_raw,/cam1/pose",
        0,
        "bag over iceoryx2",
        &[],
    );
    for what in ["camera_frames", "frame_sets"] {
        assert!(
            logs.contains(&format!("iceoryx2 {prefix}/stitch4d/{what}")),
            "{what}: {logs}"
        );
    }
    assert!(
        logs.contains("bridge stopped: 10 frame sets published"),
        "{logs}"
    );
}

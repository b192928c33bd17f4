//! Recordings of real cameras (standard types only, no `/scene/info`), written by an
//! independent rosbag2 writer (Python `rosbags`, `tests/py/interop.py record`) from the
//! bundled intersection bag's frames: one camera raw bgr8 with a 1 Hz PoseStamped topic
//! whose first message comes after two images, one PNG CompressedImage with its pose in a
//! two-level `/tf_static` chain, stamps jittered by ±4 ms and 3.3 ms apart between the
//! cameras, a half-size frame and a duplicated frame. `stitch4d bag import` with
//! `launch_configs/recorded_street.yaml` must recover exactly the bundled frames and
//! poses and count the two bad messages; our rosbag2 directories must read in rosbags.
#![allow(clippy::unwrap_used)]

mod bag_common;
use bag_common::{python, run_py};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use stitch4d::training_reader::TrainingReader;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn stitch4d(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_stitch4d"))
        .args(args)
        .output()
        .unwrap()
}

fn read_json(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

/// Runs stitch4d and requires success (stderr in the failure message).
fn stitch4d_ok(args: &[&str]) {
    let o = stitch4d(args);
    assert!(
        o.status.success(),
        "stitch4d {args:?}:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

fn record(dir: &Path) -> (PathBuf, Value) {
    let py = python();
    let rec = dir.join("street_rec");
    let bag = repo().join("bags/intersection_s1.mcap");
    let v = run_py(
        &py,
        &["record", bag.to_str().unwrap(), rec.to_str().unwrap()],
        None,
    );
    (rec, v)
}

fn import(rec: &Path, out: &Path) -> Value {
    let rig = repo().join("launch_configs/recorded_street.yaml");
    let o = stitch4d(&[
        "bag",
        "import",
        rec.to_str().unwrap(),
        "--rig",
        rig.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert!(
        o.status.success(),
        "import failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).unwrap()
}

#[test]
fn peer_recording_imports_to_the_bundled_frames_and_counts_the_bad_ones() {
    let dir = tempfile::tempdir().unwrap();
    let (rec, written) = record(dir.path());
    let out = dir.path().join("street.mcap");
    let rep = import(&rec, &out);
    assert_eq!(rep["sets"], 10, "{rep:#}");
    assert_eq!(rep["incomplete_sets"], 0);
    let cams = rep["cameras"].as_array().unwrap();
    let (front, back) = (&cams[0], &cams[1]);
    assert_eq!(front["name"], "front");
    // 10 frames + the half-size one; the half-size one refused, nothing else lost
    assert_eq!(front["images"], 11);
    assert_eq!(front["refused"], 1);
    assert_eq!(front["written"], 10);
    assert_eq!(front["dropped_waiting_for_pose"], 0, "{front:#}");
    // 10 frames + the repeated one; the repeat refused as a duplicate stamp
    assert_eq!(back["images"], 11);
    assert_eq!(back["refused"], 1);
    assert_eq!(back["written"], 10);
    for c in cams {
        assert_eq!(c["undecodable"], 0);
        assert_eq!(c["in_incomplete_sets"], 0);
        assert_eq!(c["held_at_end"], 0, "{c:#}");
        assert!(
            c["not_synchronised"].as_object().unwrap().is_empty(),
            "{c:#}"
        );
    }
    assert!(back["pose_source"].as_str().unwrap().contains("tf_static"));
    // largest spread: 3.3 ms + up to 8 ms of opposite jitter
    let spread = rep["max_spread_ms"].as_f64().unwrap();
    assert!((3.0..=11.4).contains(&spread), "{spread}");
    assert!((9.0..11.0).contains(&rep["fps"].as_f64().unwrap()));

    // the imported scene bag holds exactly the bundled frames and poses
    let bundled: Vec<_> = TrainingReader::open(repo().join("bags/intersection_s1.mcap"))
        .unwrap()
        .map(|s| s.unwrap())
        .collect();
    let imported = TrainingReader::open(&out).unwrap();
    let info = imported.info().clone();
    assert_eq!(info.camera_names, ["front", "back"]);
    assert_eq!(info.frames, 10);
    assert_eq!((info.erp_width, info.erp_height), (256, 128));
    assert_eq!(info.camera_height_m, 2.5);
    let imported: Vec<_> = imported.map(|s| s.unwrap()).collect();
    assert_eq!(imported.len(), bundled.len());
    let sets = written["sets"].as_array().unwrap();
    for ((a, b), w) in imported.iter().zip(&bundled).zip(sets) {
        // the set's stamp is the mean of its members' (ApproximateTime, as live)
        let mean = (w["front"].as_u64().unwrap() + w["back"].as_u64().unwrap()) / 2;
        assert!(a.stamp_ns.abs_diff(mean) <= 1, "{} vs {mean}", a.stamp_ns);
        for (ca, cb) in a.cameras.iter().zip(&b.cameras) {
            assert_eq!(
                ca.rgb.data, cb.rgb.data,
                "set {} camera {}",
                a.frame_index, ca.camera
            );
            let dt = ca.pose.translation.distance(cb.pose.translation);
            let dq = ca.pose.rotation.dot(cb.pose.rotation).abs();
            assert!(
                dt < 1e-9 && (1.0 - dq) < 1e-12,
                "pose of camera {}: {dt} {dq}",
                ca.camera
            );
        }
    }
}

/// The import follows the ingest node's size rule (`ingest::SizeGate`): a camera whose
/// first frame has another size (half the resolution, as a driver's odd first frame)
/// is not fixed to it — that frame is refused when the next does not confirm it, and
/// every real frame goes in. (Under the old rule, the first frame fixing the size, all
/// ten of the camera's frames were refused and the import found no complete set.)
#[test]
fn peer_a_first_frame_of_another_size_does_not_fix_the_camera() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("odd_rec");
    let bag = repo().join("bags/intersection_s1.mcap");
    run_py(
        &python(),
        &[
            "record",
            bag.to_str().unwrap(),
            rec.to_str().unwrap(),
            "odd-first",
        ],
        None,
    );
    let rep = import(&rec, &dir.path().join("odd.mcap"));
    assert_eq!(rep["sets"], 10, "{rep:#}");
    let back = &rep["cameras"].as_array().unwrap()[1];
    assert_eq!(back["name"], "back");
    // 10 frames, the repeated one and the odd first one; the last two refused
    assert_eq!(back["images"], 12, "{back:#}");
    assert_eq!(back["refused"], 2, "{back:#}");
    assert_eq!(back["written"], 10, "{back:#}");
}

#[test]
fn peer_our_rosbag2_directories_read_in_rosbags() {
    let dir = tempfile::tempdir().unwrap();
    let (rec, _) = record(dir.path());
    let out = dir.path().join("street_scene");
    let rep = import(&rec, &out);
    assert_eq!(rep["scene_bag"], out.to_str().unwrap());
    assert!(out.join("metadata.yaml").is_file());
    assert!(out.join("street_scene_0.mcap").is_file());
    let v = run_py(&python(), &["readdir", out.to_str().unwrap()], None);
    let topics = v["topics"].as_object().unwrap();
    assert_eq!(topics["/cam0/image_raw"]["count"], 10, "{v:#}");
    assert_eq!(
        topics["/cam1/pose"]["type"],
        "geometry_msgs/msg/PoseStamped"
    );
    assert_eq!(topics["/scene/info"]["count"], 1);
    // metadata.yaml's count and the messages rosbags iterates agree
    assert_eq!(v["messages"], v["count"]);
    assert_eq!(v["messages"], 41, "{v:#}");
    // and the directory reads here as a bag like the file
    let o = stitch4d(&["bag", "info", out.to_str().unwrap(), "--json"]);
    assert!(o.status.success());
    let info: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(info["message_count"], 41);
    assert_eq!(TrainingReader::open(&out).unwrap().count(), 10);
}

#[test]
fn peer_a_rig_that_does_not_match_the_recording_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let (rec, _) = record(dir.path());
    let rig = dir.path().join("rig.yaml");
    let text = std::fs::read_to_string(repo().join("launch_configs/recorded_street.yaml"))
        .unwrap()
        .replace("/front/image_raw", "/left/image_raw");
    std::fs::write(&rig, text).unwrap();
    let o = stitch4d(&[
        "bag",
        "import",
        rec.to_str().unwrap(),
        "--rig",
        rig.to_str().unwrap(),
        "-o",
        dir.path().join("x.mcap").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    // names the missing topic and lists what the recording has
    assert!(
        err.contains("/left/image_raw")
            && err.contains("/front/image_raw (sensor_msgs/msg/Image, 11)"),
        "{err}"
    );
    assert!(!dir.path().join("x.mcap").exists());
}

/// The seen views a recording is scored on are resampled from its panoramas: on the
/// bundled bag they must match the generator's own seen views (rendered by ray tracing at
/// the same poses) up to resampling blur.
#[test]
fn panorama_seen_views_match_the_generators_seen_views() {
    use stitch4d::eval::protocol::{panorama_seen_views, read_eval_views, Condition};
    let bag = repo().join("bags/intersection_s1.mcap");
    let scene = stitch4d::method::read_scene(&bag).unwrap();
    let gt: Vec<_> = read_eval_views(&bag)
        .unwrap()
        .into_iter()
        .filter(|e| e.condition == Condition::Seen && e.frame == 3)
        .collect();
    let ours = panorama_seen_views(&scene, &[3]);
    assert_eq!(ours.len(), 2 * 4);
    let mut matched = 0;
    for g in &gt {
        // the same viewpoint and look direction (the cameras face along the street)
        let Some(o) = ours.iter().find(|o| {
            o.camera
                .pose
                .translation
                .distance(g.camera.pose.translation)
                < 1e-6
                && (o.camera.pose.rotation * glam::DVec3::X)
                    .dot(g.camera.pose.rotation * glam::DVec3::X)
                    > 0.999
        }) else {
            continue;
        };
        matched += 1;
        // resample at the ground truth's own intrinsics to compare pixel by pixel
        let set = &scene.frames[3].cameras[o.viewpoint];
        let rot = (set.pose.rotation.conjugate() * g.camera.pose.rotation).normalize();
        let img = stitch4d::geometry::erp_to_pinhole(&set.rgb, rot, &g.camera.intrinsics, false);
        let psnr = stitch4d::metrics::psnr(&img, &g.image).unwrap();
        assert!(
            psnr > 25.0,
            "viewpoint {} heading {}: {psnr:.2} dB",
            o.viewpoint,
            o.heading
        );
        // and a view turned by 90° does not match (the check can fail)
        let turned = glam::DQuat::from_rotation_z(std::f64::consts::FRAC_PI_2);
        let wrong = stitch4d::geometry::erp_to_pinhole(
            &set.rgb,
            (rot * turned).normalize(),
            &g.camera.intrinsics,
            false,
        );
        let bad = stitch4d::metrics::psnr(&wrong, &g.image).unwrap();
        eprintln!(
            "viewpoint {} heading {}: {psnr:.2} dB (turned 90°: {bad:.2} dB)",
            o.viewpoint, o.heading
        );
        assert!(bad < psnr - 3.0, "{bad:.2} vs {psnr:.2}");
    }
    assert_eq!(
        matched,
        gt.len(),
        "every seen view of the generator has a twin"
    );
    assert!(matched >= 8, "{matched}");
}

/// `eval --rig` and `train --rig` take the recording itself: imported first, then scored
/// on the temporal split's held-out frames (seen views from their own panoramas).
#[test]
fn peer_eval_and_train_take_a_recording_with_its_rig() {
    let dir = tempfile::tempdir().unwrap();
    let (rec, _) = record(dir.path());
    let rig = repo().join("launch_configs/recorded_street.yaml");
    let out = dir.path().join("eval");
    stitch4d_ok(&[
        "eval",
        rec.to_str().unwrap(),
        "--rig",
        rig.to_str().unwrap(),
        "--profile",
        "ci",
        "--method",
        "stitch4d",
        "--sheet-views",
        "0",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(out.join("imported/street_rec.import.json").is_file());
    let rep: Value = read_json(&out.join("report.json"));
    let scene = &rep["scenes"][0];
    assert!(scene["evaluation_views"]
        .as_str()
        .unwrap()
        .contains("trajectory views and the full setting need ground truth"));
    let m = &scene["metrics"]["stitch4d"];
    // the temporal split only, seen views only: 2 held-out frames × 2 cameras × 4 headings
    assert_eq!(m.as_object().unwrap().len(), 1, "{m:#}");
    let seen = &m["temporal"]["seen"];
    assert!(m["temporal"]["trajectory"].is_null());
    assert_eq!(seen["views"], 16);
    let psnr = seen["psnr"].as_f64().unwrap();
    // ci profile (12 steps): far above a blank render, far below a fit
    assert!((12.0..30.0).contains(&psnr), "{psnr}");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("recording without /eval/views"), "{md}");

    let tout = dir.path().join("train");
    stitch4d_ok(&[
        "train",
        rec.to_str().unwrap(),
        "--rig",
        rig.to_str().unwrap(),
        "--iterations",
        "4",
        "--size",
        "16",
        "--views",
        "4",
        "--out",
        tout.to_str().unwrap(),
    ]);
    let imp: Value = read_json(&tout.join("import.json"));
    assert_eq!(imp["sets"], 10);
    let rep: Value = read_json(&tout.join("report.json"));
    assert_eq!(rep["iterations"], 4);
    assert!(rep["train"]["psnr"].as_f64().unwrap().is_finite());
}

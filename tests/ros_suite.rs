//! The node suite on a real DDS graph, fed by cameras that are not ours.
//!
//! In a network namespace of its own with only loopback (DESIGN.md's network rule), a
//! Python peer (tests/py/dds_camera_publisher.py, Eclipse Cyclone DDS) plays the bundled
//! intersection bag's two cameras as live cameras would: sensor_msgs/msg/Image (rgb8) and
//! geometry_msgs/msg/PoseStamped per camera, stamped with the wall clock, at 10 fps; no
//! /scene/info, no project type. Two `stitch4d-ingest` nodes, one `stitch4d-bridge` and
//! one `stitch4d-recon --cameras 2` run as separate processes; the render peer
//! (tests/py/dds_render_client.py) waits until the status reports all 10 frame sets in
//! the model and 60 steps, then asks for every seen-camera evaluation view of the bag at
//! its live time. The renders are scored against the bag's ground truth.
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
use ros_common::{python, repo, request_json, score_renders, Req};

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
    let req_file = dir.path().join("requests.json");
    let body: Vec<&str> = reqs.iter().map(|r| r.json.as_str()).collect();
    std::fs::write(&req_file, format!("[{}]", body.join(",\n"))).unwrap();
    let out = dir.path().join("out");
    let log = |n: &str| dir.path().join(format!("{n}.log"));
    let xml = repo().join("tests/py/cyclonedds-loopback.xml");
    let script = format!(
        "set -e; ip link set lo up; export CYCLONEDDS_URI='file://{xml}'; \
         '{ingest}' --name cam0 --index 0 --image-topic /cam0/image_raw --pose-topic /cam0/pose > '{li0}' 2>&1 & p1=$!; \
         '{ingest}' --name cam1 --index 1 --image-topic /cam1/image_raw --pose-topic /cam1/pose > '{li1}' 2>&1 & p2=$!; \
         '{bridge}' --cameras cam0,cam1 --profile ci --camera-height {h} --lower-bound-ms 90 > '{lb}' 2>&1 & p3=$!; \
         '{recon}' --cameras 2 --profile ci > '{lr}' 2>&1 & p4=$!; \
         '{py}' '{publisher}' --frames '{frames}' --base-ns {base_ns} > '{lp}' 2>&1 & p5=$!; \
         set +e; '{py}' '{client}' --requests '{req}' --out '{out}' --min-step 60 --min-frames {n} --timeout 400; rc=$?; \
         kill -INT $p1 $p2 $p3 $p4 $p5 2>/dev/null; wait; exit $rc",
        xml = xml.display(),
        ingest = env!("CARGO_BIN_EXE_stitch4d-ingest"),
        bridge = env!("CARGO_BIN_EXE_stitch4d-bridge"),
        recon = env!("CARGO_BIN_EXE_stitch4d-recon"),
        h = scene.info.camera_height_m,
        li0 = log("ingest0").display(),
        li1 = log("ingest1").display(),
        lb = log("bridge").display(),
        lr = log("recon").display(),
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
    let logs = ["publisher", "ingest0", "ingest1", "bridge", "recon"]
        .iter()
        .map(|n| {
            let text = std::fs::read_to_string(log(n)).unwrap_or_default();
            // our lines only (RustDDS warns about unreachable locators in a namespace)
            let tail: Vec<&str> = text
                .lines()
                .filter(|l| {
                    !l.contains("rustdds")
                        && !l.contains("RtpsReaderProxy")
                        && !l.contains("multicast")
                })
                .rev()
                .take(15)
                .collect();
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
    let status: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("status.json")).unwrap()).unwrap();
    eprintln!("status when requests started: {status}");
    assert_eq!(
        status["frames_received"].as_u64(),
        Some(scene.frames.len() as u64),
        "{status}"
    );
    assert_eq!(status["frames_dropped"].as_u64(), Some(0), "{status}");
    for cam in ["ingest0", "ingest1"] {
        let text = std::fs::read_to_string(log(cam)).unwrap();
        assert!(
            text.contains(&format!(
                "{} frames published, 0 refused",
                scene.frames.len()
            )),
            "{cam} log:\n{text}"
        );
    }
    let results: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(results.len(), reqs.len());
    let by_id = |id: u64| {
        results
            .iter()
            .find(|r| r["id"].as_u64() == Some(id))
            .unwrap_or_else(|| panic!("no result for request {id}"))
    };
    let (mean, black) = score_renders(&reqs, &by_id, &out);
    let lat = status["latency_ms"].as_f64().unwrap_or(f64::NAN);
    eprintln!(
        "live suite (peer cameras → 2 ingest → bridge → recon): mean PSNR {mean:.2} dB over {} \
         seen views (black {black:.2} dB); newest set's latency {lat:.0} ms",
        reqs.len()
    );
    assert!(
        mean > black + 5.0 && mean > 15.0,
        "renders must show the scene: {mean:.2} dB (black {black:.2} dB); logs:\n{logs}"
    );
}

//! The reconstruction node on a real DDS graph, asked for renders by a peer that is not ours.
//!
//! In a network namespace of its own with only loopback (DESIGN.md's network rule:
//! `unshare -n`, then `ip link set lo up`), `stitch4d-recon` replays the bundled
//! intersection bag into the engine and serves renders; the Python peer
//! (tests/py/dds_render_client.py, Eclipse Cyclone DDS with the types declared from msgs/)
//! waits for the node's status to pass a step count, then requests every seen-camera
//! evaluation view of the bag (pose, intrinsics and time from /eval/views, in the ROS
//! conventions of msgs/msg/RenderRequest.msg) plus two bad requests. The renders are
//! scored against the bag's ground truth.
//!
//! Needs root for `unshare -n` and the venv with tests/py/requirements-dds.txt
//! (`STITCH4D_PYTHON`); missing either fails. `cargo test -- --skip peer_` opts out.
#![allow(clippy::unwrap_used)]

use std::process::Command;

use stitch4d::eval::protocol::{read_eval_views, Condition};
use stitch4d::method::read_scene;
use stitch4d::metrics::psnr;

mod ros_common;
use ros_common::{
    assert_every_set_in, assert_service_image, first_seen_view, netns_stdout, python, read_results,
    repo, request_json, result_by_id, run_in_netns, score_renders, square_view, value_of,
    with_fields, write_requests, Req, LIVE_SEEN_PSNR_MIN_DB,
};

/// Runs `stitch4d-recon` on `bag` and the Cyclone DDS render client
/// (`tests/py/dds_render_client.py --requests REQ --out DIR/out CLIENT_ARGS`) beside it, in
/// a network namespace of its own with only loopback (DESIGN.md's network rule); SIGINT to
/// the node once the client ends. Returns the client's exit status and the node's log.
fn run_client_against_recon(
    bag: &std::path::Path,
    dir: &std::path::Path,
    req_file: &std::path::Path,
    client_args: &str,
) -> (std::process::ExitStatus, String) {
    let log = dir.join("recon.log");
    let script = format!(
        "set -e; ip link set lo up; \
         '{recon}' '{bag}' --profile ci > '{log}' 2>&1 & pid=$!; set +e; \
         CYCLONEDDS_URI='file://{xml}' '{py}' '{client}' --requests '{req}' --out '{out}' \
           {client_args}; rc=$?; \
         kill -INT $pid 2>/dev/null || true; wait $pid || true; exit $rc",
        recon = env!("CARGO_BIN_EXE_stitch4d-recon"),
        bag = bag.display(),
        log = log.display(),
        xml = repo().join("tests/py/cyclonedds-loopback.xml").display(),
        py = python().display(),
        client = repo().join("tests/py/dds_render_client.py").display(),
        req = req_file.display(),
        out = dir.join("out").display(),
    );
    let st = Command::new("unshare")
        .args(["-n", "sh", "-c", &script])
        .status()
        .expect("unshare (util-linux) must exist");
    (st, std::fs::read_to_string(&log).unwrap_or_default())
}

#[test]
fn peer_render_requests_over_dds_return_the_scene() {
    let bag = repo().join("bags/intersection_s1.mcap");
    let scene = read_scene(&bag).unwrap();
    let evals = read_eval_views(&bag).unwrap();
    let stamps: Vec<u64> = scene.frames.iter().map(|f| f.stamp_ns).collect();
    let mut reqs = Vec::new();
    for (k, e) in evals
        .iter()
        .filter(|e| e.condition == Condition::Seen)
        .enumerate()
    {
        reqs.push(Req {
            id: k as u64,
            json: request_json(k as u64, stamps[e.frame], &e.camera, 0.0),
            truth: Some(e.image.clone()),
        });
    }
    assert!(reqs.len() >= 4, "the bag has {} seen views", reqs.len());
    // The first seen view again, compressed: JPEG (quality 90) and PNG replies.
    let (s0, first_seen) = evals
        .iter()
        .find(|e| e.condition == Condition::Seen)
        .map(|e| (stamps[e.frame], e))
        .unwrap();
    for (id, fmt) in [
        (3000u64, "\"jpeg\", \"jpeg_quality\": 90"),
        (3001, "\"png\""),
    ] {
        let json = request_json(id, s0, &first_seen.camera, 0.0);
        let json = with_fields(json, &format!("\"image_format\": {fmt}"));
        reqs.push(Req {
            id,
            json,
            truth: None,
        });
    }
    let e0 = &evals[0];
    // Bad requests: a NaN position, and a time 1000 s after the clip.
    reqs.push(Req {
        id: 1000,
        json: request_json(1000, stamps[0], &e0.camera, f64::NAN),
        truth: None,
    });
    reqs.push(Req {
        id: 1001,
        json: request_json(1001, stamps[0] + 1_000_000_000_000, &e0.camera, 0.0),
        truth: None,
    });
    let dir = tempfile::tempdir().unwrap();
    let req_file = write_requests(dir.path(), &reqs);
    // Through the service: a 512×256 equirectangular panorama at camera 0 (a 393 KB reply,
    // many datagrams: the case RustDDS 0.15.1's service replies lose, see ros::render_topics).
    let c0 = &evals
        .iter()
        .find(|e| e.condition == Condition::Seen)
        .unwrap()
        .camera;
    let (q, t) = (c0.pose.rotation, c0.pose.translation);
    let erp = format!(
        "{{\"id\": 2000, \"sec\": {}, \"nanosec\": {}, \"position\": [{}, {}, {}], \
         \"orientation\": [{}, {}, {}, {}], \"projection\": 1, \"width\": 512, \"height\": 256, \
         \"fx\": 0, \"fy\": 0, \"cx\": 0, \"cy\": 0}}",
        stamps[0] / 1_000_000_000,
        stamps[0] % 1_000_000_000,
        t.x,
        t.y,
        t.z,
        q.x,
        q.y,
        q.z,
        q.w
    );
    let service_file = dir.path().join("service.json");
    std::fs::write(&service_file, format!("[{erp}]")).unwrap();
    let out = dir.path().join("out");
    let (st, node_log) = run_client_against_recon(
        &bag,
        dir.path(),
        &req_file,
        &format!(
            "--min-step 300 --min-frames {} --settle-steps 300 --timeout 400 --service-requests '{}'",
            scene.frames.len(),
            service_file.display()
        ),
    );
    assert!(
        st.success(),
        "the peer did not get every result ({st}); node log:\n{node_log}"
    );
    // the whole bag went through ingest, sync, depth and bridges into the engine
    assert_every_set_in(&out, scene.frames.len());
    let results = read_results(&out);
    assert_eq!(results.len(), reqs.len());
    let by_id = |id: u64| result_by_id(&results, id);
    let bad = by_id(1000);
    assert_eq!(bad["status"].as_u64(), Some(1), "{bad}");
    assert!(
        bad["message"].as_str().unwrap().contains("pose.position"),
        "{bad}"
    );
    let late = by_id(1001);
    assert_eq!(late["status"].as_u64(), Some(3), "{late}");
    // compressed replies: no raw image, the codec named, the file decodes to the view at
    // the size asked, shows the scene like the raw replies, and JPEG is the smaller
    let truth = &first_seen.image;
    let raw_bytes = (truth.width * truth.height * 3) as u64;
    let (mut sizes, mut psnrs) = (Vec::new(), Vec::new());
    for (id, codec, ext) in [(3000u64, "jpeg", "jpg"), (3001, "png", "png")] {
        let r = by_id(id);
        assert_eq!(r["status"].as_u64(), Some(0), "{r}");
        assert_eq!(
            r["width"].as_u64(),
            Some(0),
            "a compressed reply has no raw image: {r}"
        );
        assert_eq!(
            r["compressed_format"].as_str(),
            Some(format!("rgb8; {codec} compressed rgb8").as_str()),
            "{r}"
        );
        let data = std::fs::read(out.join(format!("{id}.{ext}"))).unwrap();
        assert_eq!(r["compressed_bytes"].as_u64(), Some(data.len() as u64));
        let img = stitch4d::msgs::convert::compressed_to_rgb(
            &stitch4d::msgs::sensor_msgs::CompressedImage {
                header: Default::default(),
                format: codec.into(),
                data,
            },
        )
        .unwrap();
        assert_eq!((img.width, img.height), (truth.width, truth.height));
        let p = psnr(&img, truth).unwrap();
        // one view, not a mean of 80: 2 dB of slack under the suite's bound
        assert!(p > LIVE_SEEN_PSNR_MIN_DB - 2.0, "{codec} reply: {p:.2} dB");
        psnrs.push(p);
        sizes.push(r["compressed_bytes"].as_u64().unwrap());
        eprintln!(
            "{codec} reply: {} bytes (raw {raw_bytes}), {p:.2} dB",
            sizes[sizes.len() - 1]
        );
    }
    assert!(
        sizes[0] < raw_bytes / 3 && sizes[0] < sizes[1],
        "{sizes:?} vs raw {raw_bytes}"
    );
    // JPEG at quality 90 costs little against the truth next to the lossless PNG
    assert!((psnrs[0] - psnrs[1]).abs() < 1.0, "jpeg vs png: {psnrs:?}");

    let (mean, mean_black) = score_renders(&reqs, &by_id, &out);
    let mut rtt: Vec<f64> = results
        .iter()
        .filter_map(|r| r["round_trip_ms"].as_f64())
        .collect();
    rtt.sort_by(f64::total_cmp);
    let n_views = reqs.iter().filter(|r| r.truth.is_some()).count();
    eprintln!(
        "seen views over DDS: mean PSNR {mean:.2} dB over {} views (black image {mean_black:.2} dB); \
         round trip p50 {:.1} ms, max {:.1} ms (4 in flight, 96 px views, training running)",
        n_views,
        rtt[rtt.len() / 2],
        rtt[rtt.len() - 1]
    );
    assert!(
        mean > LIVE_SEEN_PSNR_MIN_DB,
        "renders must show the scene: {mean:.2} dB (black {mean_black:.2} dB); node log:\n{node_log}"
    );
    let rtt = assert_service_image(&out, 512, 256);
    eprintln!("service reply of 393 KB: round trip {rtt:.1} ms");
    // the Gaussians as a standard PointCloud2, decoded by the peer
    let cloud: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("cloud.json")).unwrap()).unwrap();
    eprintln!("point cloud: {cloud}");
    assert_eq!(cloud["frame_id"], "world");
    assert_eq!(cloud["point_step"].as_u64(), Some(20));
    assert_eq!(
        cloud["fields"],
        serde_json::json!([
            ["x", 0, 7, 1],
            ["y", 4, 7, 1],
            ["z", 8, 7, 1],
            ["rgb", 12, 7, 1],
            ["opacity", 16, 7, 1]
        ])
    );
    assert!(cloud["width"].as_u64().unwrap() > 100, "{cloud}");
    for k in 0..3 {
        let (lo, hi) = (
            cloud["xyz_min"][k].as_f64().unwrap(),
            cloud["xyz_max"][k].as_f64().unwrap(),
        );
        assert!(lo > -500.0 && hi < 500.0 && lo < hi, "axis {k}: {lo}..{hi}");
    }
    let (omin, omax) = (
        cloud["opacity_min"].as_f64().unwrap(),
        cloud["opacity_max"].as_f64().unwrap(),
    );
    assert!(omin >= 1.0 / 255.0 - 1e-6 && omax <= 1.0, "{cloud}");
    // /diagnostics as a standard DiagnosticArray, decoded by the peer.
    let diags: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(out.join("diagnostics.json")).unwrap())
            .unwrap();
    let d = diags
        .iter()
        .rev()
        .find(|d| d["name"] == "stitch4d/recon: engine")
        .expect("no /diagnostics status from the node");
    let step: u64 = d["values"]["step"].as_str().unwrap().parse().unwrap();
    assert!(step >= 60 && d["level"].as_u64() == Some(0), "{d}");
    // All 10 frames of the bag (stamps 0 to 0.9 s) are in the window.
    assert_eq!(
        d["values"]["window (s)"].as_str(),
        Some("0.000 to 0.900"),
        "{d}"
    );
    // SIGINT is a clean stop: the node reports what it served.
    assert!(node_log.contains("stopped after"), "node log:\n{node_log}");
    assert!(
        node_log.contains("is outside the model's time range"),
        "the refusal is logged:\n{node_log}"
    );
}

/// A hostile client floods the render topic (issue 32, "silent loss under a flood"): 2000
/// requests written back to back while the node trains. Every one must come back answered
/// (rendered, or refused BUSY / past its deadline) or be counted by the node as lost by the
/// transport (a gap in the client's sequence numbers, reported on /diagnostics): none may
/// vanish without a trace.
#[test]
fn peer_a_flood_of_render_requests_is_answered_or_counted() {
    let (bag, stamp, camera) = first_seen_view();
    let req = Req {
        id: 1,
        json: request_json(1, stamp, &camera, 0.0),
        truth: None,
    };
    let dir = tempfile::tempdir().unwrap();
    let req_file = write_requests(dir.path(), &[req]);
    let out = dir.path().join("out");
    let sent = 2000;
    let (st, node_log) = run_client_against_recon(
        &bag,
        dir.path(),
        &req_file,
        &format!("--min-step 20 --timeout 300 --flood {sent}"),
    );
    assert!(st.success(), "the flood client failed ({st}):\n{node_log}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("flood.json")).unwrap()).unwrap();
    eprintln!("flood of {sent} render requests: {report}");
    let answered = report["answered"].as_u64().unwrap();
    let lost = report["lost_counted"]
        .as_u64()
        .expect("the node's /diagnostics name the requests lost by the transport");
    assert_eq!(
        answered + lost,
        sent,
        "every request answered or counted lost: {report}\n{node_log}"
    );
    let ok = report["statuses"]["0"].as_u64().unwrap_or(0);
    assert!(ok > 0, "some of the flood is rendered: {report}");
    // SIGINT is a clean stop after it: the node reports what it served and what was lost
    assert!(
        node_log.contains("requests lost by the transport"),
        "node log:\n{node_log}"
    );
}

/// A SIGINT while a render is in progress (held at the `render.mid` failpoint, after the
/// request was validated and before the splatting): the render finishes, its reply reaches
/// the client, and the node stops cleanly with exit 0, counting it served.
#[test]
fn peer_sigint_mid_render_answers_the_render_in_progress_and_stops_cleanly() {
    let (bag, stamp, camera) = first_seen_view();
    let req = Req {
        id: 7,
        json: request_json(7, stamp, &camera, 0.0),
        truth: None,
    };
    let dir = tempfile::tempdir().unwrap();
    let req_file = write_requests(dir.path(), &[req]);
    let (log, out) = (dir.path().join("recon.log"), dir.path().join("out"));
    let script = format!(
        "STITCH4D_FAILPOINT=render.mid:1:sleep=2500 '{recon}' '{bag}' --profile ci > '{log}' 2>&1 & pid=$!; \
         CYCLONEDDS_URI='file://{xml}' '{py}' '{client}' --requests '{req}' --out '{out}' \
           --min-step 5 --timeout 120 2> '{log}.client' & cpid=$!; \
         for i in $(seq 1500); do grep -q 'failpoint render.mid (hit 1)' '{log}' && break; sleep 0.1; done; \
         kill -INT $pid; wait $pid; echo \"rc=$?\" >> '{log}'; wait $cpid; echo \"client rc=$?\" >> '{log}'",
        recon = env!("CARGO_BIN_EXE_stitch4d-recon"),
        bag = bag.display(),
        log = log.display(),
        xml = repo().join("tests/py/cyclonedds-loopback.xml").display(),
        py = python().display(),
        client = repo().join("tests/py/dds_render_client.py").display(),
        req = req_file.display(),
        out = out.display(),
    );
    run_in_netns(&script);
    let l = std::fs::read_to_string(&log).unwrap();
    let client = std::fs::read_to_string(dir.path().join("recon.log.client")).unwrap_or_default();
    assert!(
        l.contains("failpoint render.mid (hit 1): sleeping 2500 ms"),
        "the render was never held:\n{l}\nclient:\n{client}"
    );
    assert!(l.contains("rc=0"), "the node must stop cleanly:\n{l}");
    assert!(
        l.contains("renders: 1 ok, 0 refused"),
        "the render in progress must be served:\n{l}"
    );
    assert!(l.contains("client rc=0"), "client:\n{client}\nnode:\n{l}");
    let results = read_results(&out);
    let r = result_by_id(&results, 7);
    assert_eq!(r["status"], 0, "{r}");
    assert!(
        r["waited_ms"].as_f64().unwrap() < 2000.0 && r["latency_ms"].as_f64().unwrap() >= 2500.0,
        "the reply is the held render's (2.5 s in the render, not in the queue): {r}"
    );
}

/// A small render is not held up by a large one (issue 32, head-of-line): a 2048² JPEG
/// render (seconds of CPU beside training, a small reply) and a 64² one sent right after
/// it. The two run on separate lanes, so the small reply comes back while the large render
/// is still running, in well under the large one's time.
#[test]
fn peer_a_small_render_is_not_held_up_by_a_large_one() {
    let (bag, stamp, camera) = first_seen_view();
    let sized = |side: usize| square_view(&camera, side);
    let large = with_fields(
        request_json(1, stamp, &sized(2048), 0.0),
        "\"image_format\": \"jpeg\"",
    );
    let reqs = [
        Req {
            id: 1,
            json: large,
            truth: None,
        },
        Req {
            id: 2,
            json: request_json(2, stamp, &sized(64), 0.0),
            truth: None,
        },
    ];
    let dir = tempfile::tempdir().unwrap();
    let req_file = write_requests(dir.path(), &reqs);
    let (st, node_log) =
        run_client_against_recon(&bag, dir.path(), &req_file, "--min-step 20 --timeout 180");
    assert!(st.success(), "client failed ({st}):\n{node_log}");
    let results = read_results(&dir.path().join("out"));
    let (big, small) = (result_by_id(&results, 1), result_by_id(&results, 2));
    eprintln!("large: {big}\nsmall: {small}");
    assert_eq!(big["status"], 0, "{big}");
    assert_eq!(small["status"], 0, "{small}");
    let ms = |r: &serde_json::Value, k: &str| r[k].as_f64().unwrap();
    assert!(
        ms(big, "latency_ms") >= 300.0,
        "the large render must take long enough to hold a queue up: {big}"
    );
    assert!(
        ms(small, "round_trip_ms") < ms(big, "latency_ms"),
        "the small reply came back after the large render finished: {small}\n{big}"
    );
    assert!(
        ms(small, "latency_ms") <= 250.0,
        "the small render waited (target ≤ 100 ms from arrival to reply): {small}"
    );
}

/// A large render's memory is bounded and given back (issue 32): with the malloc settings
/// the launch gives a reconstruction node (`launch::node_glibc_tunables`), a 2048² pinhole render with
/// depth (a 29 MB reply) raises the node's resident memory by at most 135 MB at its peak,
/// and 6 s after the reply (past the transport's 4-s history cleaning) the node is back
/// within 10 % of where it was; a second one does the same (nothing accumulates). The
/// 29 MB reply itself arrives within 30 s (the vendored RustDDS's fragment repair).
#[test]
fn peer_a_large_render_s_memory_is_bounded_and_given_back() {
    let (bag, stamp, camera) = first_seen_view();
    let sized = |side: usize| square_view(&camera, side);
    let dir = tempfile::tempdir().unwrap();
    for sub in ["small", "large"] {
        std::fs::create_dir_all(dir.path().join(sub)).unwrap();
    }
    let small = write_requests(
        &dir.path().join("small"),
        &[Req {
            id: 1,
            json: request_json(1, stamp, &sized(64), 0.0),
            truth: None,
        }],
    );
    let large = write_requests(
        &dir.path().join("large"),
        &[Req {
            id: 2,
            json: with_fields(
                request_json(2, stamp, &sized(2048), 0.0),
                "\"want_depth\": true, \"deadline_ms\": 60000",
            ),
            truth: None,
        }],
    );
    let log = dir.path().join("recon.log");
    let script = format!(
        "GLIBC_TUNABLES={tunables} '{recon}' '{bag}' --profile ci > '{log}' 2>&1 & pid=$!; \
         kb() {{ grep \"^$1:\" /proc/$pid/status | tr -dc 0-9; }}; \
         export CYCLONEDDS_URI='file://{xml}'; \
         '{py}' '{client}' --requests '{small}' --out '{d}/warm' --min-step 30 --timeout 200 --in-flight 1 2> '{d}/c0.log'; \
         echo \"rss_before=$(kb VmRSS)\"; \
         for k in 1 2; do \
           '{py}' '{client}' --requests '{large}' --out \"{d}/p$k\" --min-step 30 --timeout 200 2> \"{d}/c$k.log\"; \
           echo \"client$k=$?\"; echo \"hwm$k=$(kb VmHWM)\"; sleep 6; echo \"rss_later$k=$(kb VmRSS)\"; \
         done; \
         kill -INT $pid; wait $pid; echo \"rc=$?\"",
        tunables = stitch4d::launch::node_glibc_tunables(&["recon".to_string()]),
        recon = env!("CARGO_BIN_EXE_stitch4d-recon"),
        bag = bag.display(),
        log = log.display(),
        xml = repo().join("tests/py/cyclonedds-loopback.xml").display(),
        py = python().display(),
        client = repo().join("tests/py/dds_render_client.py").display(),
        small = small.display(),
        large = large.display(),
        d = dir.path().display(),
    );
    let text = netns_stdout(&script);
    let node_log = std::fs::read_to_string(&log).unwrap_or_default();
    eprintln!("{text}");
    let get = |k: &str| -> f64 {
        value_of(&text, k).unwrap_or_else(|| panic!("no {k} in:\n{text}\nnode:\n{node_log}"))
    };
    assert_eq!(get("rc"), 0.0, "{node_log}");
    let before = get("rss_before") / 1024.0;
    for k in 1..=2 {
        assert_eq!(get(&format!("client{k}")), 0.0, "client {k}:\n{text}");
        let r = read_results(&dir.path().join(format!("p{k}")));
        let r = result_by_id(&r, 2);
        assert_eq!(r["status"], 0, "{r}");
        assert_eq!(
            (r["width"].as_u64(), r["height"].as_u64()),
            (Some(2048), Some(2048))
        );
        let trip = r["round_trip_ms"].as_f64().unwrap();
        assert!(trip < 30_000.0, "the 29 MB reply took {trip} ms");
        let peak = get(&format!("hwm{k}")) / 1024.0 - before;
        let later = get(&format!("rss_later{k}")) / 1024.0;
        eprintln!(
            "render {k}: RSS before {before:.0} MB, peak +{peak:.0} MB, 6 s after {later:.0} MB, round trip {trip:.0} ms"
        );
        assert!(peak <= 135.0, "peak rise {peak:.0} MB for one 2048² render");
        assert!(
            later <= before * 1.10,
            "not given back: {later:.0} MB 6 s after, {before:.0} MB before"
        );
    }
}

//! Shared parts of the DDS tests: the Python peer's interpreter, render requests in the
//! peer's JSON form, and the scoring of the renders it saved.
#![allow(dead_code, clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use stitch4d::img::ImageF32;
use stitch4d::metrics::psnr;

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The text of shipped launch config `name` (`launch_configs/NAME`) with the test preset
/// (`profile: ci`) in place of the profile it ships with (`mini`, for real cameras): the
/// tests check what travels between the nodes, and the test preset trains in seconds.
pub fn shipped_config_with_test_preset(name: &str) -> String {
    let text = std::fs::read_to_string(repo().join("launch_configs").join(name)).unwrap();
    let mut found = false;
    let lines: Vec<String> = text
        .lines()
        .map(|l| match l.strip_prefix("profile: mini") {
            Some(rest) => {
                found = true;
                format!("profile: ci{rest}")
            }
            None => l.to_string(),
        })
        .collect();
    assert!(found, "{name} ships with `profile: mini`");
    lines.join("\n") + "\n"
}

/// [`shipped_config_with_test_preset`] written to `dir`; returns its path.
pub fn shipped_config_as_test(name: &str, dir: &std::path::Path) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, shipped_config_with_test_preset(name)).unwrap();
    p
}

pub fn python() -> PathBuf {
    let p = std::env::var_os("STITCH4D_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo().join(".venv/bin/python"));
    assert!(
        p.exists(),
        "no Python at {} (run `bash tests/setup_and_test.sh`, or create the venv with \
         tests/py/requirements-dds.txt and set STITCH4D_PYTHON); `cargo test -- --skip peer_` \
         opts out of every Python-peer test",
        p.display()
    );
    p
}

pub struct Req {
    pub id: u64,
    pub json: String,
    pub truth: Option<ImageF32>,
}

pub fn request_json(
    id: u64,
    stamp_ns: u64,
    cam: &stitch4d::geometry::PinholeCamera,
    position_x: f64,
) -> String {
    let q = cam.pose.rotation;
    let t = cam.pose.translation;
    let i = cam.intrinsics;
    let x = if position_x.is_nan() {
        "NaN".to_string()
    } else {
        format!("{}", t.x + position_x)
    };
    format!(
        "{{\"id\": {id}, \"sec\": {}, \"nanosec\": {}, \"position\": [{x}, {}, {}], \
         \"orientation\": [{}, {}, {}, {}], \"width\": {}, \"height\": {}, \"fx\": {}, \
         \"fy\": {}, \"cx\": {}, \"cy\": {}}}",
        stamp_ns / 1_000_000_000,
        stamp_ns % 1_000_000_000,
        t.y,
        t.z,
        q.x,
        q.y,
        q.z,
        q.w,
        i.width,
        i.height,
        i.fx,
        i.fy,
        // internal pixel centres at i + 0.5 → ROS/OpenCV at integers
        i.cx - 0.5,
        i.cy - 0.5
    )
}

/// Mean PSNR of the peer's renders of every request with a truth, and of a black image
/// (the floor a render must clear).
pub fn score_renders<'a>(
    reqs: &[Req],
    by_id: &dyn Fn(u64) -> &'a serde_json::Value,
    out: &Path,
) -> (f64, f64) {
    let mut psnrs = Vec::new();
    let mut black = Vec::new();
    for r in reqs.iter().filter(|r| r.truth.is_some()) {
        let res = by_id(r.id);
        assert_eq!(res["status"].as_u64(), Some(0), "{res}");
        let truth = r.truth.as_ref().unwrap();
        assert_eq!(res["width"].as_u64(), Some(truth.width as u64));
        assert_eq!(res["height"].as_u64(), Some(truth.height as u64));
        assert_eq!(res["encoding"].as_str(), Some("rgb8"));
        let bytes = std::fs::read(out.join(format!("{}.rgb", r.id))).unwrap();
        let img = ImageF32::from_rgb8(truth.width, truth.height, &bytes).unwrap();
        psnrs.push(psnr(&img, truth).unwrap());
        black.push(truth);
    }
    assert!(!psnrs.is_empty());
    let n = psnrs.len() as f64;
    (psnrs.iter().sum::<f64>() / n, mean_black_psnr(black))
}

/// The seen-view PSNR a live suite on the intersection bag must reach (ci profile, every
/// set in, and 300 steps after the last arrived — `dds_render_client.py --settle-steps`):
/// measured 22.95–23.33 (`ros_render`), 22.66–22.91 (`ros_suite`'s four suites), 23.12
/// (`demo`, 9 frames at 50 s) and 22.93–23.40 dB (`ros_hosts`), so this is about 2.2 dB
/// under the lowest — near enough that a model which learned half as much fails (a flat
/// image of each view's mean colour scores ≈ 15.7 dB, black ≈ 10 dB). Scored as soon as
/// the last set was in, without the settling steps, one run gave 20.47 dB.
pub const LIVE_SEEN_PSNR_MIN_DB: f64 = 20.5;

/// Mean PSNR of a black image against each of `truths` (reported beside the bound).
pub fn mean_black_psnr<'a>(truths: impl IntoIterator<Item = &'a ImageF32>) -> f64 {
    let v: Vec<f64> = truths
        .into_iter()
        .map(|t| psnr(&ImageF32::new(t.width, t.height, t.channels), t).unwrap())
        .collect();
    assert!(!v.is_empty());
    v.iter().sum::<f64>() / v.len() as f64
}

/// The peer's one service reply (`service.json` in its output directory): status OK and
/// the whole `width`×`height` rgb8 image; returns its round trip (ms).
pub fn assert_service_image(out: &Path, width: u64, height: u64) -> f64 {
    let service: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(out.join("service.json")).unwrap()).unwrap();
    assert_eq!(service.len(), 1);
    let s0 = &service[0];
    assert_eq!(s0["status"].as_u64(), Some(0), "{s0}");
    assert_eq!(
        (s0["width"].as_u64(), s0["height"].as_u64()),
        (Some(width), Some(height))
    );
    assert_eq!(
        s0["bytes"].as_u64(),
        Some(width * height * 3),
        "the whole image must arrive: {s0}"
    );
    s0["round_trip_ms"].as_f64().unwrap_or(f64::NAN)
}

/// Writes the requests as the JSON list the render peer reads; returns its path.
pub fn write_requests(dir: &Path, reqs: &[Req]) -> PathBuf {
    let file = dir.join("requests.json");
    let body: Vec<&str> = reqs.iter().map(|r| r.json.as_str()).collect();
    std::fs::write(&file, format!("[{}]", body.join(",\n"))).unwrap();
    file
}

/// A node log's own lines (RustDDS warns about unreachable locators in a namespace).
pub fn our_log_lines(path: &Path) -> Vec<String> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .filter(|l| {
            !l.contains("rustdds") && !l.contains("RtpsReaderProxy") && !l.contains("multicast")
        })
        .map(str::to_string)
        .collect()
}

/// The status the peer saw when it started its requests: every one of `frames` sets in
/// the model and none dropped.
pub fn assert_every_set_in(out: &Path, frames: usize) -> serde_json::Value {
    let status: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("status.json")).unwrap()).unwrap();
    eprintln!("status when requests started: {status}");
    assert_eq!(
        status["frames_received"].as_u64(),
        Some(frames as u64),
        "{status}"
    );
    assert_eq!(status["frames_dropped"].as_u64(), Some(0), "{status}");
    status
}

/// The peer's results (results.json).
pub fn read_results(out: &Path) -> Vec<serde_json::Value> {
    serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap()
}

/// The result of request `id`.
pub fn result_by_id(results: &[serde_json::Value], id: u64) -> &serde_json::Value {
    results
        .iter()
        .find(|r| r["id"].as_u64() == Some(id))
        .unwrap_or_else(|| panic!("no result for request {id}"))
}

/// For a test that runs its body inside a network namespace of its own with only
/// loopback (DESIGN.md's network rule): outside one, re-runs this test binary's `test`
/// under `unshare -n` and returns its output (the caller asserts on it and returns);
/// inside, returns `None` and the caller goes on with its body.
pub fn rerun_in_netns(test: &str) -> Option<std::process::Output> {
    const INSIDE: &str = "STITCH4D_TEST_IN_NETNS";
    if std::env::var_os(INSIDE).is_some() {
        return None;
    }
    let me = std::env::current_exe().unwrap();
    let script = format!(
        "ip link set lo up && exec '{}' --exact {test} --nocapture",
        me.display()
    );
    Some(
        std::process::Command::new("unshare")
            .args(["-n", "sh", "-c", &script])
            .env(INSIDE, "1")
            .output()
            .expect("unshare (util-linux) must exist"),
    )
}

/// [`rerun_in_netns`] for a test whose outer run only needs the inner one to pass: false
/// outside (the inner run's output printed, its success asserted: the caller returns),
/// true inside (the caller goes on with its body).
pub fn inside_netns(test: &str) -> bool {
    let Some(out) = rerun_in_netns(test) else {
        return true;
    };
    println!("{}", String::from_utf8_lossy(&out.stdout));
    assert!(
        out.status.success(),
        "{test} failed inside its network namespace:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    false
}

/// The number after `key=` on a line of `text` (what the tests' shell scripts echo).
pub fn value_of(text: &str, key: &str) -> Option<f64> {
    text.lines()
        .find_map(|l| l.strip_prefix(&format!("{key}=")))
        .and_then(|v| v.trim().parse::<f64>().ok())
}

/// `cam` with a square image of `side` px, the same horizontal field of view, the
/// principal point centred.
pub fn square_view(
    cam: &stitch4d::geometry::PinholeCamera,
    side: usize,
) -> stitch4d::geometry::PinholeCamera {
    let mut cam = *cam;
    let s = side as f64 / cam.intrinsics.width as f64;
    cam.intrinsics = stitch4d::geometry::Pinhole {
        width: side,
        height: side,
        fx: cam.intrinsics.fx * s,
        fy: cam.intrinsics.fy * s,
        cx: side as f64 / 2.0,
        cy: side as f64 / 2.0,
    };
    cam
}

/// A request's JSON (as `request_json` writes it) with more fields.
pub fn with_fields(json: String, extra: &str) -> String {
    format!("{}, {extra}}}", json.trim_end().trim_end_matches('}'))
}

/// Runs `script` with `sh` in a fresh network namespace with only loopback up
/// (DESIGN.md's network rule); the script must succeed (its stdout and stderr are the
/// test's).
pub fn run_in_netns(script: &str) {
    let st = std::process::Command::new("unshare")
        .args(["-n", "sh", "-c", &format!("ip link set lo up; {script}")])
        .status()
        .expect("unshare (util-linux) must exist");
    assert!(
        st.success(),
        "the script in the network namespace failed ({st})"
    );
}

/// Runs `script` with `sh` in a fresh network namespace with only loopback up
/// (DESIGN.md's network rule) and returns what it wrote to stdout.
pub fn netns_stdout(script: &str) -> String {
    let out = std::process::Command::new("unshare")
        .args(["-n", "sh", "-c", &format!("ip link set lo up; {script}")])
        .output()
        .expect("unshare (util-linux) must exist");
    String::from_utf8_lossy(&out.stdout).to_string()
}

/// The bundled intersection bag, and the stamp and camera of its first seen evaluation
/// view (what the single-request tests ask for: the model has seen it from there).
pub fn first_seen_view() -> (PathBuf, u64, stitch4d::geometry::PinholeCamera) {
    use stitch4d::eval::protocol::{read_eval_views, Condition};
    let bag = repo().join("bags/intersection_s1.mcap");
    let scene = stitch4d::method::read_scene(&bag).unwrap();
    let e = read_eval_views(&bag)
        .unwrap()
        .into_iter()
        .find(|e| e.condition == Condition::Seen)
        .unwrap();
    (bag, scene.frames[e.frame].stamp_ns, e.camera)
}

/// A render client of our own on the graph (the project's codec over ros2-client): made
/// before it is needed, so that discovery is done when it asks.
pub struct RenderClient {
    _node: ros2_client::Node,
    requests:
        ros2_client::Publisher<stitch4d::ros::wire::Wire<stitch4d::msgs::stitch4d::RenderRequest>>,
    results: ros2_client::Subscription<stitch4d::ros::wire::RawBody>,
    status: ros2_client::Subscription<stitch4d::ros::wire::RawBody>,
    malformed: std::sync::atomic::AtomicU64,
}

impl RenderClient {
    pub fn new() -> Self {
        use stitch4d::msgs::stitch4d::{ReconStatus, RenderRequest, RenderResult};
        use stitch4d::ros;
        let ctx = ros::context(&ros::DdsConfig::default()).unwrap();
        let mut node = ros::node(&ctx, "test_render_client").unwrap();
        let qos = ros::reliable_qos(16);
        let requests =
            ros::publisher::<RenderRequest>(&mut node, ros::RENDER_REQUEST_TOPIC, &qos).unwrap();
        let results =
            ros::subscription::<RenderResult>(&mut node, ros::RENDER_RESULT_TOPIC, &qos).unwrap();
        let status =
            ros::subscription::<ReconStatus>(&mut node, ros::STATUS_TOPIC, &ros::reliable_qos(4))
                .unwrap();
        Self {
            _node: node,
            requests,
            results,
            status,
            malformed: Default::default(),
        }
    }

    /// The node's newest status once `ok` holds for it (within `within`).
    pub fn wait_status(
        &self,
        ok: impl Fn(&stitch4d::msgs::stitch4d::ReconStatus) -> bool,
        within: std::time::Duration,
    ) -> stitch4d::msgs::stitch4d::ReconStatus {
        use stitch4d::msgs::stitch4d::ReconStatus;
        use stitch4d::ros;
        let t0 = std::time::Instant::now();
        loop {
            let got =
                ros::take_all::<ReconStatus>(&self.status, ros::STATUS_TOPIC, &self.malformed);
            if let Some(s) = got.into_iter().next_back().filter(|s| ok(s)) {
                return s;
            }
            assert!(t0.elapsed() < within, "no such status within {within:?}");
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
    }

    /// The reply to `req` (asked again every 3 s: a request before the node's reader has
    /// matched ours is lost); fails after 60 s or on a refusal.
    pub fn render(
        &self,
        req: stitch4d::msgs::stitch4d::RenderRequest,
    ) -> stitch4d::msgs::stitch4d::RenderResult {
        use std::time::{Duration, Instant};
        use stitch4d::msgs::stitch4d::RenderResult;
        use stitch4d::ros;
        let t0 = Instant::now();
        let mut last_sent = None::<Instant>;
        loop {
            if last_sent.is_none_or(|t| t.elapsed() > Duration::from_secs(3)) {
                assert!(self.requests.publish(ros::wire::Wire(req.clone())).is_ok());
                last_sent = Some(Instant::now());
            }
            for r in ros::take_all::<RenderResult>(
                &self.results,
                ros::RENDER_RESULT_TOPIC,
                &self.malformed,
            ) {
                if r.id == req.id {
                    assert_eq!(
                        r.status,
                        RenderResult::STATUS_OK,
                        "request {}: {}",
                        req.id,
                        r.message
                    );
                    return r;
                }
            }
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "no reply to request {}",
                req.id
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

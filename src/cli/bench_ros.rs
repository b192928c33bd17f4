//! `stitch4d bench-ros`: what the ROS graph costs a user of the suite: the render round
//! trip over DDS while the reconstruction node trains, and the per-frame cost of moving a
//! camera-sized image between two nodes over DDS and over iceoryx2 shared memory, side by
//! side; checked here, not by a timed test.

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::AtomicU64;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use serde::Serialize;

use crate::method::{read_scene, Profile};
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::geometry_msgs::Pose as PoseMsg;
use crate::msgs::sensor_msgs::Image;
use crate::msgs::std_msgs::Header;
use crate::msgs::stitch4d::{RenderRequest, RenderResult};
use crate::ros::shm::{FramePublisher, FrameSubscription, FramesArgs, FramesTransport};
use crate::ros::{self, wire::Wire};

/// Time the render service over DDS with training running, and DDS image transfer.
///
/// Starts a reconstruction node (`stitch4d recon BAG`, a child process on the same DDS
/// domain and interfaces) that replays the bag at --replay-rate and trains; once it
/// answers with an image, sends --requests render requests (pinhole --size², 90°, midway
/// between the first two cameras, at the clip's middle stamp) at --request-rate on
/// /stitch4d/render_request and times each until its /stitch4d/render_result arrives
/// (round trip), next to the node's own arrival-to-rendered time. Then, in this process,
/// sends --transfer-frames sensor_msgs/Image of --transfer-width × width/2 rgb8 from one
/// node to another, one at a time, first over DDS (two participants, reliable), then over
/// iceoryx2 shared memory (`frames: iceoryx2`): the per-frame cost of an image hop between
/// nodes, encoding and decoding included, both measured in the same run. Prints a table
/// or JSON. The target is a round-trip p50 ≤ 50 ms.
///
/// The node's log is deleted after a clean run; STITCH4D_KEEP_LOG=1 keeps it (its path is
/// $TMPDIR/stitch4d-bench-ros-PID.log; RUST_LOG=stitch4d::nodes::render=debug adds each
/// render's counts and stage times).
///
/// DDS stays on 127.0.0.1 unless --interface says otherwise; run it in a network
/// namespace of its own to keep it apart from other DDS traffic:
///
///   unshare -n sh -c 'ip link set lo up; stitch4d bench-ros --json'
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// Scene bag the reconstruction node replays and trains on.
    #[arg(default_value = "bags/intersection_s1.mcap")]
    pub bag: PathBuf,
    /// Render requests to time.
    #[arg(long, default_value_t = 60)]
    pub requests: usize,
    /// Requests per second.
    #[arg(long, default_value_t = 5.0)]
    pub request_rate: f64,
    /// Width (and, without --height, height) of each render.
    #[arg(long, default_value_t = 256)]
    pub size: u32,
    /// Height of each render (default: --size; `--size 1024 --height 512` is a
    /// panorama-sized pinhole view).
    #[arg(long)]
    pub height: Option<u32>,
    /// Reply encoding asked for: raw (rgb8 `Image`), jpeg or png (`CompressedImage`).
    #[arg(long, default_value = "raw", value_parser = ["raw", "jpeg", "png"])]
    pub image_format: String,
    /// Frame sets per second the node replays (training runs throughout).
    #[arg(long, default_value_t = 2.0)]
    pub replay_rate: f64,
    /// The node's settings preset.
    #[arg(long, value_enum, default_value = "ci")]
    pub profile: Profile,
    /// Seconds to wait for the node's first image.
    #[arg(long, default_value_t = 300.0)]
    pub warmup_timeout: f64,
    /// Images for the DDS transfer case (0: skip it).
    #[arg(long, default_value_t = 20)]
    pub transfer_frames: usize,
    /// Width of the transfer case's images (height = width / 2).
    #[arg(long, default_value_t = 1024)]
    pub transfer_width: u32,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub dds: crate::ros::DdsConfig,
}

#[derive(Serialize, Debug, Clone, Copy, Default)]
struct Spread {
    p50_ms: f64,
    p99_ms: f64,
    max_ms: f64,
    mean_ms: f64,
}

/// Nearest-rank percentiles of `v` (ms).
fn spread(mut v: Vec<f64>) -> Spread {
    if v.is_empty() {
        return Spread::default();
    }
    v.sort_by(f64::total_cmp);
    let rank = |p: f64| v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
    Spread {
        p50_ms: rank(0.5),
        p99_ms: rank(0.99),
        max_ms: v[v.len() - 1],
        mean_ms: v.iter().sum::<f64>() / v.len() as f64,
    }
}

#[derive(Serialize, Debug)]
struct RenderBench {
    size: u32,
    height: u32,
    image_format: String,
    requests: usize,
    request_rate: f64,
    answered: usize,
    ok: usize,
    not_ok: Vec<(u8, String)>,
    lost: usize,
    round_trip: Spread,
    node_arrival_to_rendered: Spread,
    model_steps: (u64, u64),
    warmup_s: f64,
    target_p50_ms: f64,
    target_met: bool,
}

#[derive(Serialize, Debug)]
struct TransferBench {
    /// `dds` or `iceoryx2`.
    transport: String,
    width: u32,
    height: u32,
    bytes: usize,
    frames: usize,
    lost: usize,
    per_frame: Spread,
    mb_per_s: f64,
}

#[derive(Serialize, Debug)]
struct RosBench {
    bag: String,
    profile: String,
    threads: usize,
    render: RenderBench,
    /// The image hop over DDS, then over iceoryx2 (empty with --transfer-frames 0).
    transfer: Vec<TransferBench>,
    /// p50 per-frame cost over DDS ÷ over iceoryx2 (how much cheaper shared memory is).
    dds_over_iceoryx2_p50: Option<f64>,
}

/// The reconstruction node child, stopped like a launched suite's nodes
/// ([`crate::launch::stop_all`]: SIGINT, SIGTERM after 15 s, SIGKILL after 15 more) when dropped.
struct NodeChild {
    running: Vec<(String, Child)>,
    log: PathBuf,
}

impl NodeChild {
    fn child(&mut self) -> &mut Child {
        &mut self.running[0].1
    }

    fn tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(15)..].join("\n")
    }

    /// Stops the node; its log is kept only when something went wrong.
    fn finish(self) {
        let log = self.log.clone();
        drop(self);
        if std::env::var_os("STITCH4D_KEEP_LOG").is_none() {
            let _ = std::fs::remove_file(log);
        }
    }
}

impl Drop for NodeChild {
    fn drop(&mut self) {
        crate::launch::stop_all(&mut self.running, Duration::from_secs(15));
    }
}

fn request(id: u64, a: &Args, pose: &crate::geometry::Pose, stamp_ns: u64) -> RenderRequest {
    let (size, height) = (a.size, a.height.unwrap_or(a.size));
    let f = size as f64 / 2.0; // 90° horizontal field of view
    RenderRequest {
        id,
        scene_time: Time::from_nanos(stamp_ns),
        pose: PoseMsg::from(pose),
        projection: RenderRequest::PROJECTION_PINHOLE,
        width: size,
        height,
        fx: f,
        fy: f,
        cx: (size as f64 - 1.0) / 2.0,
        cy: (height as f64 - 1.0) / 2.0,
        want_depth: false,
        deadline_ms: 0,
        image_format: if a.image_format == "raw" {
            String::new()
        } else {
            a.image_format.clone()
        },
        jpeg_quality: 0,
    }
}

pub fn run(a: Args) -> anyhow::Result<()> {
    for (name, v) in [
        ("--request-rate", a.request_rate),
        ("--replay-rate", a.replay_rate),
        ("--warmup-timeout", a.warmup_timeout),
    ] {
        if !(v.is_finite() && v > 0.0) {
            anyhow::bail!("{name} {v} must be > 0");
        }
    }
    if a.requests == 0
        || a.size == 0
        || a.size > 4096
        || a.height.is_some_and(|h| h == 0 || h > 4096)
    {
        anyhow::bail!("--requests must be ≥ 1 and --size and --height within 1..=4096");
    }
    if a.transfer_width < 2 || a.transfer_width > 8192 {
        anyhow::bail!("--transfer-width must be within 2..=8192");
    }
    let scene = read_scene(&a.bag).with_context(|| format!("reading {}", a.bag.display()))?;
    let (first, last) = match (scene.frames.first(), scene.frames.last()) {
        (Some(f), Some(l)) => (f, l),
        _ => anyhow::bail!("{}: no frames", a.bag.display()),
    };
    let stamp = first.stamp_ns + (last.stamp_ns - first.stamp_ns) / 2;
    let mut pose = first.cameras[0].pose;
    if let Some(c1) = first.cameras.get(1) {
        pose.translation = (pose.translation + c1.pose.translation) / 2.0;
    }

    // the node under test
    let log = std::env::temp_dir().join(format!("stitch4d-bench-ros-{}.log", std::process::id()));
    let exe = std::env::current_exe().context("locating the stitch4d executable")?;
    let mut cmd = Command::new(exe);
    cmd.arg("recon")
        .arg(&a.bag)
        .args(["--profile", &crate::launch::value_name(&a.profile)])
        .args(["--rate", &a.replay_rate.to_string()])
        .args(["--domain-id", &a.dds.domain_id.to_string()]);
    for i in &a.dds.interfaces {
        cmd.args(["--interface", &i.to_string()]);
    }
    let logf = std::fs::File::create(&log)?;
    let child = cmd
        .stdin(Stdio::null())
        .stdout(logf.try_clone()?)
        .stderr(logf)
        .spawn()
        .context("starting the reconstruction node")?;
    let mut node_child = NodeChild {
        running: vec![("recon".into(), child)],
        log,
    };

    let ctx = ros::context(&a.dds)?;
    let mut node = ros::node(&ctx, "bench_ros")?;
    let qos = ros::reliable_qos(16);
    let requests = ros::publisher::<RenderRequest>(&mut node, ros::RENDER_REQUEST_TOPIC, &qos)?;
    let results = ros::subscription::<RenderResult>(&mut node, ros::RENDER_RESULT_TOPIC, &qos)?;
    let malformed = AtomicU64::new(0);

    // warm-up: probe until the node answers with an image
    let t0 = Instant::now();
    let mut probe = 1u64 << 40;
    let mut last_probe = None::<Instant>;
    tracing::info!("waiting for the reconstruction node's first image …");
    'warm: loop {
        if t0.elapsed().as_secs_f64() > a.warmup_timeout {
            anyhow::bail!(
                "no image from the reconstruction node within {} s; its log:\n{}",
                a.warmup_timeout,
                node_child.tail()
            );
        }
        if let Ok(Some(st)) = node_child.child().try_wait() {
            anyhow::bail!(
                "the reconstruction node exited ({st}); its log:\n{}",
                node_child.tail()
            );
        }
        if last_probe.is_none_or(|t| t.elapsed() > Duration::from_millis(500)) {
            probe += 1;
            requests
                .publish(Wire(request(probe, &a, &pose, stamp)))
                .map_err(|e| anyhow::anyhow!("publishing a render request: {e}"))?;
            last_probe = Some(Instant::now());
        }
        for r in ros::take_all::<RenderResult>(&results, ros::RENDER_RESULT_TOPIC, &malformed) {
            if r.status == RenderResult::STATUS_OK {
                break 'warm;
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let warmup_s = t0.elapsed().as_secs_f64();
    tracing::info!(
        "first image after {warmup_s:.1} s; timing {} requests",
        a.requests
    );

    // the timed requests, on a fixed schedule
    let mut sent: Vec<Option<Instant>> = vec![None; a.requests];
    let mut got: Vec<Option<RenderResult>> = vec![None; a.requests];
    let mut round_trip: Vec<Option<f64>> = vec![None; a.requests];
    let start = Instant::now();
    let period = Duration::from_secs_f64(1.0 / a.request_rate);
    let mut next = 0usize;
    let mut done_at = None::<Instant>;
    loop {
        if next < a.requests && start.elapsed() >= period * next as u32 {
            requests
                .publish(Wire(request(next as u64, &a, &pose, stamp)))
                .map_err(|e| anyhow::anyhow!("publishing a render request: {e}"))?;
            sent[next] = Some(Instant::now());
            next += 1;
        }
        for r in ros::take_all::<RenderResult>(&results, ros::RENDER_RESULT_TOPIC, &malformed) {
            let i = r.id as usize;
            if i < a.requests && got[i].is_none() {
                round_trip[i] = sent[i].map(|s| s.elapsed().as_secs_f64() * 1e3);
                got[i] = Some(r);
            }
        }
        let all = got.iter().all(Option::is_some);
        if next == a.requests && done_at.is_none() {
            done_at = Some(Instant::now());
        }
        if all || done_at.is_some_and(|t| t.elapsed() > Duration::from_secs(10)) {
            break;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    node_child.finish();

    let answered: Vec<&RenderResult> = got.iter().flatten().collect();
    let ok: Vec<usize> = (0..a.requests)
        .filter(|&i| {
            got[i]
                .as_ref()
                .is_some_and(|r| r.status == RenderResult::STATUS_OK)
        })
        .collect();
    let steps: Vec<u64> = ok
        .iter()
        .filter_map(|&i| got[i].as_ref().map(|r| r.model_step))
        .collect();
    let round = spread(ok.iter().filter_map(|&i| round_trip[i]).collect());
    let render = RenderBench {
        size: a.size,
        height: a.height.unwrap_or(a.size),
        image_format: a.image_format.clone(),
        requests: a.requests,
        request_rate: a.request_rate,
        answered: answered.len(),
        ok: ok.len(),
        not_ok: answered
            .iter()
            .filter(|r| r.status != RenderResult::STATUS_OK)
            .map(|r| (r.status, r.message.clone()))
            .take(5)
            .collect(),
        lost: a.requests - answered.len(),
        round_trip: round,
        node_arrival_to_rendered: spread(
            ok.iter()
                .filter_map(|&i| got[i].as_ref().map(|r| r.latency_ms))
                .collect(),
        ),
        model_steps: (
            steps.iter().copied().min().unwrap_or(0),
            steps.iter().copied().max().unwrap_or(0),
        ),
        warmup_s,
        target_p50_ms: 50.0,
        target_met: !ok.is_empty() && round.p50_ms <= 50.0,
    };
    let transfer = if a.transfer_frames > 0 {
        vec![
            transfer_bench(&a, FramesTransport::Dds)?,
            transfer_bench(&a, FramesTransport::Iceoryx2)?,
        ]
    } else {
        vec![]
    };
    let dds_over_iceoryx2_p50 = match transfer.as_slice() {
        [d, i] if i.per_frame.p50_ms > 0.0 => Some(d.per_frame.p50_ms / i.per_frame.p50_ms),
        _ => None,
    };
    let b = RosBench {
        bag: a.bag.display().to_string(),
        profile: crate::launch::value_name(&a.profile),
        threads: rayon::current_num_threads(),
        render,
        transfer,
        dds_over_iceoryx2_p50,
    };
    if a.json {
        println!("{}", serde_json::to_string(&b)?);
        return Ok(());
    }
    let r = &b.render;
    println!(
        "render over DDS, {0}×{7} pinhole as {8}, {1} requests at {2}/s while the node trains ({3}, profile {4}, {5} threads; first image after {6:.1} s)",
        r.size, r.requests, r.request_rate, b.bag, b.profile, b.threads, r.warmup_s, r.height, r.image_format
    );
    println!(
        "{:<34} {:>8} {:>8} {:>8} {:>8}",
        "", "p50 ms", "p99 ms", "max ms", "mean ms"
    );
    for (name, s) in [
        ("round trip (request → result)", r.round_trip),
        ("node: arrival → rendered", r.node_arrival_to_rendered),
    ] {
        println!(
            "{:<34} {:>8.1} {:>8.1} {:>8.1} {:>8.1}",
            name, s.p50_ms, s.p99_ms, s.max_ms, s.mean_ms
        );
    }
    println!(
        "answered {}/{} ({} ok, {} lost{}); model steps {}–{}; target p50 ≤ 50 ms: {}",
        r.answered,
        r.requests,
        r.ok,
        r.lost,
        if r.not_ok.is_empty() {
            String::new()
        } else {
            format!(", not ok: {:?}", r.not_ok)
        },
        r.model_steps.0,
        r.model_steps.1,
        if r.target_met { "met" } else { "MISSED" }
    );
    if let Some(t) = b.transfer.first() {
        println!(
            "image hop between two nodes, sensor_msgs/Image {}×{} rgb8 ({} KB), one at a time, encode + send + receive + decode:",
            t.width,
            t.height,
            t.bytes / 1024
        );
        println!(
            "{:<34} {:>8} {:>8} {:>8} {:>8} {:>7}",
            "", "p50 ms", "p99 ms", "max ms", "MB/s", "lost"
        );
    }
    for t in &b.transfer {
        println!(
            "{:<34} {:>8.2} {:>8.2} {:>8.2} {:>8.0} {:>7}",
            t.transport,
            t.per_frame.p50_ms,
            t.per_frame.p99_ms,
            t.per_frame.max_ms,
            t.mb_per_s,
            t.lost
        );
    }
    if let Some(r) = b.dds_over_iceoryx2_p50 {
        println!("per-frame p50: DDS / iceoryx2 = {r:.1}×");
    }
    Ok(())
}

/// One image at a time from one node to another, both in this process: over DDS the
/// bytes still go through RustDDS and the loopback UDP path, over iceoryx2 through a
/// shared-memory segment, as between two processes.
fn transfer_bench(a: &Args, transport: FramesTransport) -> anyhow::Result<TransferBench> {
    let cfg = a.dds.clone();
    let (ctx_a, ctx_b) = (ros::context(&cfg)?, ros::context(&cfg)?);
    let mut na = ros::node(&ctx_a, "bench_ros_tx")?;
    let mut nb = ros::node(&ctx_b, "bench_ros_rx")?;
    let topic = "/stitch4d/bench/image";
    let frames = FramesArgs {
        frames: transport,
        shm_prefix: format!("stitch4d_bench_{}", std::process::id()),
    };
    let tx = FramePublisher::<Image>::new(&mut na, &frames, topic, 4)?;
    let rx = FrameSubscription::new::<Image>(&mut nb, &frames, topic, 4)?;
    let (w, h) = (a.transfer_width, a.transfer_width / 2);
    let img = |k: u32| Image {
        header: Header {
            stamp: Time::from_nanos(k as u64),
            frame_id: "bench".into(),
        },
        height: h,
        width: w,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: 3 * w,
        data: vec![(k % 251) as u8; (3 * w * h) as usize],
    };
    let malformed = AtomicU64::new(0);
    // matching: send until the first one arrives
    let t0 = Instant::now();
    'matched: loop {
        if t0.elapsed() > Duration::from_secs(30) {
            anyhow::bail!("the transfer case's nodes did not match within 30 s");
        }
        tx.publish(img(u32::MAX))
            .map_err(|e| anyhow::anyhow!("publishing: {e}"))?;
        let t = Instant::now();
        while t.elapsed() < Duration::from_millis(500) {
            if !rx.take_all::<Image>(topic, &malformed).is_empty() {
                break 'matched;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    std::thread::sleep(Duration::from_millis(200));
    let _ = rx.take_all::<Image>(topic, &malformed);
    let mut times = Vec::new();
    let mut lost = 0;
    for k in 0..a.transfer_frames as u32 {
        let m = img(k);
        let t = Instant::now();
        tx.publish(m)
            .map_err(|e| anyhow::anyhow!("publishing: {e}"))?;
        let mut arrived = false;
        while t.elapsed() < Duration::from_secs(5) && !arrived {
            arrived = rx
                .take_all::<Image>(topic, &malformed)
                .iter()
                .any(|i| i.header.stamp == Time::from_nanos(k as u64));
            if !arrived {
                std::thread::sleep(Duration::from_micros(200));
            }
        }
        if arrived {
            times.push(t.elapsed().as_secs_f64() * 1e3);
        } else {
            lost += 1;
        }
    }
    let bytes = (3 * w * h) as usize;
    let per_frame = spread(times);
    Ok(TransferBench {
        transport: crate::launch::value_name(&transport),
        width: w,
        height: h,
        bytes,
        frames: a.transfer_frames,
        lost,
        per_frame,
        mb_per_s: if per_frame.p50_ms > 0.0 {
            bytes as f64 / 1e6 / (per_frame.p50_ms / 1e3)
        } else {
            0.0
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_nearest_rank() {
        let s = spread((1..=100).map(f64::from).collect());
        assert_eq!((s.p50_ms, s.p99_ms, s.max_ms), (50.0, 99.0, 100.0));
        assert!((s.mean_ms - 50.5).abs() < 1e-12);
        let one = spread(vec![7.0]);
        assert_eq!((one.p50_ms, one.p99_ms), (7.0, 7.0));
        assert_eq!(spread(vec![]).p50_ms, 0.0);
    }
}

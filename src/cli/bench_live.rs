//! `stitch4d bench-live`: the streaming benchmark. A launched suite runs on a long stream
//! at camera rate (a generated long bag, or a short bag looped with restamped headers),
//! and this command watches it from outside: the reconstruction node's status over DDS,
//! each node's resident memory from /proc, the launch's stop time and exit code, and (when
//! the stream is scored) the live client's PSNR over time. Prints a table, writes JSON
//! and a PNG of lag, PSNR and memory against time.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use serde::Serialize;

use crate::launch::LaunchConfig;
use crate::msgs::stitch4d::{ReconStatus, RenderRequest, RenderResult};
use crate::nodes::runtime::install_stop_signals;
use crate::plot::{palette, LinePlot, Series};
use crate::ros;

/// Run a launched suite on a long stream at camera rate and measure it.
///
/// The suite is CONFIG (default launch_configs/demo.yaml) with its demo bag replaced by
/// --bag, replayed --passes times as one stream (`replay --loop --restamp`: pass k's
/// stamps shifted by k × the bag's period) or once. A stream with ground truth played once
/// is scored by the demo's client (`live-eval`, checkpoints --checkpoints) and the launch
/// ends when its report is written; otherwise (--passes > 1, a soak) the suite runs
/// --duration seconds and is stopped with SIGINT, and the stop is timed.
///
/// Measured: frame sets into the model per second (after --warmup-s), the latency p50/p99
/// of each stage (ingest → bridge → first training step → first render, from
/// /stitch4d/status), sets skipped by reason, step time, each node's RSS over time (drift
/// after the warm-up), the time from SIGINT to the launch's exit and its exit code, and
/// trajectory/seen PSNR over time when scored. Writes OUT/bench_live.json,
/// OUT/bench_live.png, OUT/launch.yaml (the config run) and OUT/launch.log.
///
/// Every DDS participant binds the config's interfaces (the bundled configs: 127.0.0.1);
/// run it in a network namespace of its own on shared machines:
///
///   unshare -n sh -c 'ip link set lo up; stitch4d bench-live --bag bags/intersection_s1.mcap --passes 60 --duration 75'
///   stitch4d bench-live --bag long.mcap --checkpoints 15,30,45,60,90
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// The launch config (its `demo:` section's bag is replaced by --bag).
    #[arg(default_value = "launch_configs/demo.yaml")]
    pub config: PathBuf,
    /// The stream: a scene bag or recording.
    #[arg(long)]
    pub bag: PathBuf,
    /// Replay the bag this many times as one restamped stream (1: once, scored).
    #[arg(long, default_value_t = 1)]
    pub passes: u64,
    /// Stop the suite after this many seconds (default: a scored stream ends by itself;
    /// a looped one needs it).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Scoring checkpoints (s) of a stream played once (default: the config's).
    #[arg(long, value_delimiter = ',')]
    pub checkpoints: Vec<f64>,
    /// Seconds of the start left out of rates and memory drift.
    #[arg(long, default_value_t = 15.0)]
    pub warmup_s: f64,
    /// Replay speed factor.
    #[arg(long, default_value_t = 1.0)]
    pub rate: f64,
    /// The reconstruction node's sliding window (s; default: the config's). An endless
    /// stream needs one: without it every frame stays in the model.
    #[arg(long)]
    pub window_s: Option<f64>,
    /// Seconds of stream between the bridge's scheduled static-scene refreshes (default:
    /// the config's, 60).
    #[arg(long)]
    pub static_refresh_s: Option<f64>,
    /// The method's size preset (default: the config's).
    #[arg(long, value_enum)]
    pub profile: Option<crate::method::Profile>,
    /// Output directory.
    #[arg(long, default_value = "out/bench_live")]
    pub out: PathBuf,
    /// Print the JSON instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// One sample of the watched suite.
#[derive(Clone, Debug, Serialize)]
struct Sample {
    t_s: f64,
    /// Sets trained by at least one step, and sets received by the node.
    sets_in_model: u64,
    sets_received: u64,
    steps: u64,
    frames_in_window: u32,
    step_ms: f64,
    model_p50_ms: f64,
    model_p99_ms: f64,
    /// Resident memory per node (MiB), by node name.
    rss_mib: Vec<(String, f64)>,
}

#[derive(Debug, Serialize)]
struct Latencies {
    ingest_p50_ms: f64,
    ingest_p99_ms: f64,
    bridge_p50_ms: f64,
    bridge_p99_ms: f64,
    model_p50_ms: f64,
    model_p99_ms: f64,
    render_p50_ms: f64,
    render_p99_ms: f64,
}

/// The watcher's own render requests (256² pinhole at 2 Hz at the newest time in the
/// model), round trip over DDS.
#[derive(Debug, Default, Serialize)]
struct Renders {
    asked: u64,
    ok: u64,
    refused: u64,
    round_trip_p50_ms: f64,
    round_trip_p99_ms: f64,
}

#[derive(Debug, Serialize)]
struct NodeMemory {
    node: String,
    /// RSS while the stream runs after the warm-up (MiB): median, lowest, highest.
    median_mib: f64,
    min_mib: f64,
    max_mib: f64,
    /// Drift: the median of the last quarter of that window against the median of its
    /// first quarter, percent (a leak grows it; the soak's ±10 % target).
    growth_pct: f64,
    /// (highest − lowest) / median, percent: how much memory swings while flat.
    spread_pct: f64,
}

#[derive(Debug, Serialize)]
struct PsnrPoint {
    seconds: f64,
    scope: String,
    trajectory: Option<f64>,
    seen: Option<f64>,
}

#[derive(Debug, Serialize)]
struct LiveBench {
    bag: String,
    passes: u64,
    camera_fps: f64,
    stream_s: f64,
    ran_s: f64,
    /// Sets trained by at least one step (in the model), and received by the node.
    sets_in_model: u64,
    sets_received: u64,
    sets_per_s_after_warmup: f64,
    latency: Latencies,
    /// At the end, at the middle of the run (the status p99 is over the last 100 sets),
    /// and the highest model p99 over each half of the run after the warm-up.
    model_p99_ms_end: f64,
    model_p99_ms_mid: f64,
    /// The model p50 (over the same last 100 sets) at the middle and at the end: the
    /// trend measure, where one slow refresh moves the p99 of 100 sets by seconds.
    model_p50_ms_end: f64,
    model_p50_ms_mid: f64,
    model_p99_ms_max_second_half: f64,
    model_p99_ms_max_first_half: f64,
    skipped_bridge_busy: u64,
    skipped_bridge_warmup: u64,
    skipped_admission: u64,
    skipped_recon_busy: u64,
    frames_dropped: u64,
    step_ms: f64,
    static_scene: u64,
    static_age_s: f64,
    memory: Vec<NodeMemory>,
    /// Seconds from the SIGINT to the launch's exit (`None`: it ended by itself).
    stop_s: Option<f64>,
    exit_code: Option<i32>,
    nodes_alive_until_stop: bool,
    /// Nodes seen running that were gone at the stop (the replay may finish).
    nodes_gone_at_stop: Vec<String>,
    renders: Renders,
    psnr: Vec<PsnrPoint>,
    samples: Vec<Sample>,
}

/// The suite's node processes: children of the launch, named like the launch names them.
fn node_processes(launch_pid: u32) -> Vec<(String, u32)> {
    let mut out = Vec::new();
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return out;
    };
    for e in dir.flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
            continue;
        };
        // ppid is the second field after the parenthesised command name
        let ppid = stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().nth(1))
            .and_then(|p| p.parse::<u32>().ok());
        if ppid != Some(launch_pid) {
            continue;
        }
        let Ok(cmd) = std::fs::read(format!("/proc/{pid}/cmdline")) else {
            continue;
        };
        let args: Vec<String> = cmd
            .split(|b| *b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        let sub = args.get(1).cloned().unwrap_or_default();
        if !["ingest", "bridge", "recon", "replay", "live-eval"].contains(&sub.as_str()) {
            // a child between fork and exec still shows the launch's own command line
            continue;
        }
        let name = match sub.as_str() {
            "ingest" => {
                let after = |flag: &str| {
                    args.iter()
                        .position(|a| a == flag)
                        .and_then(|i| args.get(i + 1))
                        .cloned()
                };
                // the camera: its flag, else its settings file (how the launch starts it)
                let cam = after("--name")
                    .or_else(|| {
                        let text = std::fs::read_to_string(after("--config")?).ok()?;
                        serde_yaml::from_str::<crate::settings::IngestNodeSettings>(&text)
                            .ok()
                            .map(|s| s.camera.name)
                    })
                    .unwrap_or_default();
                format!("ingest {cam}")
            }
            s => s.to_string(),
        };
        out.push((name, pid));
    }
    out.sort();
    out
}

/// Resident memory of a process (MiB; `VmRSS`).
fn rss_mib(pid: u32) -> Option<f64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = s.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

fn interrupt(child: &Child) {
    // kill(1) -INT, as the launch stops its own nodes (no unsafe libc call here)
    let _ = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status();
}

/// The bag's frame rate from its first camera's stamps (10 when unknown).
fn bag_fps(bag: &Path) -> f64 {
    crate::method::read_scene(bag)
        .ok()
        .and_then(|s| {
            let st: Vec<u64> = s.frames.iter().map(|f| f.stamp_ns).collect();
            let gap = st.windows(2).map(|w| w[1].saturating_sub(w[0])).min()?;
            (gap > 0).then(|| 1e9 / gap as f64)
        })
        .unwrap_or(10.0)
}

pub fn run(a: Args) -> anyhow::Result<()> {
    anyhow::ensure!(a.passes >= 1, "--passes must be ≥ 1");
    anyhow::ensure!(a.rate.is_finite() && a.rate > 0.0, "--rate must be > 0");
    if let Some(d) = a.duration {
        anyhow::ensure!(d.is_finite() && d > 0.0, "--duration must be > 0");
    }
    anyhow::ensure!(
        a.passes == 1 || a.duration.is_some(),
        "a looped stream (--passes > 1) is not scored: give --duration"
    );
    let mut cfg = LaunchConfig::load(&a.config).map_err(anyhow::Error::msg)?;
    let fps = bag_fps(&a.bag);
    let scene = crate::method::read_scene(&a.bag)
        .with_context(|| format!("reading {}", a.bag.display()))?;
    let frames = scene.frames.len();
    // the client's view: 256² pinhole, 90° field of view, midway between the first two
    // cameras looking along the street (the first camera's pose with one camera)
    let view_pose = match scene.frames.first().map(|f| &f.cameras[..]) {
        Some([a, b, ..]) => crate::geometry::Pose::new(
            a.pose.rotation,
            (a.pose.translation + b.pose.translation) * 0.5,
        ),
        Some([a]) => a.pose,
        _ => crate::geometry::Pose::IDENTITY,
    };
    drop(scene);
    let stream_s = a.passes as f64 * frames as f64 / fps / a.rate;
    std::fs::create_dir_all(&a.out)?;
    {
        let d = cfg.demo.get_or_insert_with(|| crate::launch::DemoConfig {
            bag: a.bag.clone(),
            rate: 1.0,
            delay_s: 3.0,
            checkpoints_s: vec![20.0],
            out: a.out.join("demo"),
            lpips_weights: None,
            loop_passes: None,
            score: true,
        });
        d.bag = a.bag.clone();
        d.rate = a.rate;
        d.out = a.out.join("demo");
        d.loop_passes = (a.passes > 1).then_some(a.passes);
        d.score = a.passes == 1;
        if !a.checkpoints.is_empty() {
            d.checkpoints_s = a.checkpoints.clone();
        }
    }
    if let Some(w) = a.window_s {
        cfg.recon.window_s = Some(w);
    }
    if let Some(p) = a.profile {
        cfg.profile = p;
    }
    if let Some(r) = a.static_refresh_s {
        cfg.bridge.static_refresh_s = r;
    }
    cfg.validate().map_err(anyhow::Error::msg)?;
    let cfg_path = a.out.join("launch.yaml");
    std::fs::write(&cfg_path, serde_yaml::to_string(&cfg)?)?;
    let log = std::fs::File::create(a.out.join("launch.log"))?;
    let exe = std::env::current_exe().context("locating the stitch4d executable")?;
    let ctx = ros::context(&cfg.dds)?;
    let mut node = ros::node(&ctx, "bench_live")?;
    let status =
        ros::subscription::<ReconStatus>(&mut node, ros::STATUS_TOPIC, &ros::reliable_qos(4))?;
    let qos = ros::reliable_qos(16);
    let requests = ros::publisher::<RenderRequest>(&mut node, ros::RENDER_REQUEST_TOPIC, &qos)?;
    let results = ros::subscription::<RenderResult>(&mut node, ros::RENDER_RESULT_TOPIC, &qos)?;
    let mut sent: std::collections::HashMap<u64, Instant> = Default::default();
    let mut round_trips = crate::nodes::latency::LatencyWindow::default();
    let (mut renders_ok, mut renders_refused, mut next_id) = (0u64, 0u64, 1u64);
    let mut next_render = Instant::now() + Duration::from_secs(5);
    let malformed = AtomicU64::new(0);
    let stop = Arc::new(AtomicBool::new(false));
    install_stop_signals(&stop);
    tracing::info!(
        "bench-live: {} × {} ({} frames at {fps:.1} fps, {stream_s:.0} s of stream), config {}",
        a.passes,
        a.bag.display(),
        frames,
        cfg_path.display()
    );
    let mut child = Command::new(&exe)
        .arg("launch")
        .arg(&cfg_path)
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .context("starting the launch")?;
    let t0 = Instant::now();
    let mut samples: Vec<Sample> = Vec::new();
    let mut last: Option<ReconStatus> = None;
    let mut next_sample = Instant::now();
    let mut nodes_seen: Vec<String> = Vec::new();
    let mut alive = true;
    let mut gone: Vec<String> = Vec::new();
    let mut stop_s = None;
    let exit_code;
    loop {
        for s in ros::take_all::<ReconStatus>(&status, ros::STATUS_TOPIC, &malformed) {
            last = Some(s);
        }
        // a render client at 2 Hz: the newest time in the model, one fixed view
        for r in ros::take_all::<RenderResult>(&results, ros::RENDER_RESULT_TOPIC, &malformed) {
            if let Some(t) = sent.remove(&r.id) {
                if r.status == RenderResult::STATUS_OK {
                    renders_ok += 1;
                    round_trips.push(t.elapsed().as_secs_f64() * 1e3);
                } else {
                    renders_refused += 1;
                }
            }
        }
        if Instant::now() >= next_render {
            next_render += Duration::from_millis(500);
            if let Some(s) = last.as_ref().filter(|s| s.frames_in_window > 0) {
                let req = RenderRequest {
                    id: next_id,
                    scene_time: s.window_end.clone(),
                    pose: crate::msgs::geometry_msgs::Pose::from(&view_pose),
                    projection: RenderRequest::PROJECTION_PINHOLE,
                    width: 256,
                    height: 256,
                    fx: 128.0,
                    fy: 128.0,
                    cx: 127.5,
                    cy: 127.5,
                    want_depth: false,
                    deadline_ms: 0,
                    image_format: String::new(),
                    jpeg_quality: 0,
                };
                if requests.publish(crate::ros::wire::Wire(req)).is_ok() {
                    sent.insert(next_id, Instant::now());
                }
                next_id += 1;
                // answers older than 30 s are not waited for
                sent.retain(|_, t| t.elapsed() < Duration::from_secs(30));
            }
        }
        if let Some(st) = child.try_wait()? {
            exit_code = st.code();
            break;
        }
        let due = a.duration.is_some_and(|d| t0.elapsed().as_secs_f64() >= d);
        if due || stop.load(Ordering::Relaxed) {
            // every node still up at the stop?
            let procs = node_processes(child.id());
            // the replay may have finished its stream; every other node must be up
            gone = nodes_seen
                .iter()
                .filter(|n| !procs.iter().any(|(p, _)| p == *n))
                .cloned()
                .collect();
            alive = gone.iter().all(|n| n == "replay");
            let ts = Instant::now();
            interrupt(&child);
            let st = child.wait()?;
            stop_s = Some(ts.elapsed().as_secs_f64());
            exit_code = st.code();
            break;
        }
        if Instant::now() >= next_sample {
            next_sample += Duration::from_secs(1);
            let procs = node_processes(child.id());
            for (n, _) in &procs {
                if !nodes_seen.contains(n) {
                    nodes_seen.push(n.clone());
                }
            }
            let rss = procs
                .iter()
                .filter_map(|(n, p)| Some((n.clone(), rss_mib(*p)?)))
                .collect();
            let s = last.as_ref();
            samples.push(Sample {
                t_s: t0.elapsed().as_secs_f64(),
                sets_in_model: s.map_or(0, |s| s.frames_trained),
                sets_received: s.map_or(0, |s| s.frames_received),
                steps: s.map_or(0, |s| s.step),
                frames_in_window: s.map_or(0, |s| s.frames_in_window),
                step_ms: s.map_or(0.0, |s| s.step_ms),
                model_p50_ms: s.map_or(0.0, |s| s.model_p50_ms),
                model_p99_ms: s.map_or(0.0, |s| s.model_p99_ms),
                rss_mib: rss,
            });
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let ran_s = t0.elapsed().as_secs_f64();
    let mut report = summarise(
        &a, fps, stream_s, ran_s, last, samples, stop_s, exit_code, alive,
    );
    report.nodes_gone_at_stop = gone;
    report.renders = Renders {
        asked: next_id - 1,
        ok: renders_ok,
        refused: renders_refused,
        round_trip_p50_ms: round_trips.p50(),
        round_trip_p99_ms: round_trips.p99(),
    };
    std::fs::write(
        a.out.join("bench_live.json"),
        serde_json::to_string_pretty(&report)?,
    )?;
    plot(&report, &a.out.join("bench_live.png"))?;
    if a.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print_table(&report);
    }
    match report.exit_code {
        Some(0) => Ok(()),
        c => anyhow::bail!(
            "the launch exited with {c:?} (log: {})",
            a.out.join("launch.log").display()
        ),
    }
}

#[allow(clippy::too_many_arguments)]
fn summarise(
    a: &Args,
    fps: f64,
    stream_s: f64,
    ran_s: f64,
    last: Option<ReconStatus>,
    samples: Vec<Sample>,
    stop_s: Option<f64>,
    exit_code: Option<i32>,
    alive: bool,
) -> LiveBench {
    let warm = samples
        .iter()
        .find(|s| s.t_s >= a.warmup_s)
        .or(samples.first());
    let end = samples.last();
    // up to the last sample whose count still rose (a stream played once ends before
    // the run does)
    let end = end.and_then(|e| {
        samples
            .iter()
            .find(|s| s.sets_in_model == e.sets_in_model)
            .or(Some(e))
    });
    let sets_per_s = match (warm, end) {
        (Some(w), Some(e)) if e.t_s > w.t_s => {
            (e.sets_in_model.saturating_sub(w.sets_in_model)) as f64 / (e.t_s - w.t_s)
        }
        _ => 0.0,
    };
    // memory while the stream runs, after the warm-up, per node: the stream's end (the
    // last sample whose count still rose) closes the window, since a suite with no input
    // gives memory back
    let mut memory = Vec::new();
    let stream_end = end.map_or(f64::INFINITY, |e| e.t_s);
    let window: Vec<&Sample> = samples
        .iter()
        .filter(|s| s.t_s >= a.warmup_s && s.t_s <= stream_end)
        .collect();
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    };
    if let Some(first) = window.first() {
        for (node, _) in &first.rss_mib {
            let series: Vec<f64> = window
                .iter()
                .filter_map(|s| s.rss_mib.iter().find(|(n, _)| n == node).map(|x| x.1))
                .collect();
            if series.len() < 4 {
                continue;
            }
            let q = series.len() / 4;
            let mut head: Vec<f64> = series[..q.max(1)].to_vec();
            let mut tail: Vec<f64> = series[series.len() - q.max(1)..].to_vec();
            let mut all = series.clone();
            let (h, t, m) = (median(&mut head), median(&mut tail), median(&mut all));
            let (lo, hi) = series
                .iter()
                .fold((f64::INFINITY, 0.0f64), |(l, x), v| (l.min(*v), x.max(*v)));
            memory.push(NodeMemory {
                node: node.clone(),
                median_mib: m,
                min_mib: lo,
                max_mib: hi,
                growth_pct: 100.0 * (t - h) / h.max(1e-9),
                spread_pct: 100.0 * (hi - lo) / m.max(1e-9),
            });
        }
    }
    let half = ran_s / 2.0;
    // the first status sample of the second half
    let mid = samples.iter().find(|x| x.t_s >= half);
    let max_p99 = |f: &dyn Fn(f64) -> bool| {
        samples
            .iter()
            .filter(|s| f(s.t_s) && s.t_s >= a.warmup_s)
            .map(|s| s.model_p99_ms)
            .fold(0.0, f64::max)
    };
    let psnr = std::fs::read_to_string(a.out.join("demo").join("live.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v.get("anytime").and_then(|x| x.as_array()).cloned())
        .unwrap_or_default()
        .iter()
        .map(|p| PsnrPoint {
            seconds: p["seconds"].as_f64().unwrap_or(f64::NAN),
            scope: p["scope"].as_str().unwrap_or("").to_string(),
            trajectory: p["trajectory"]["psnr"].as_f64(),
            seen: p["seen"]["psnr"].as_f64(),
        })
        .collect();
    let s = last.unwrap_or_default();
    LiveBench {
        bag: a.bag.display().to_string(),
        passes: a.passes,
        camera_fps: fps * a.rate,
        stream_s,
        ran_s,
        sets_in_model: s.frames_trained,
        sets_received: s.frames_received,
        sets_per_s_after_warmup: sets_per_s,
        latency: Latencies {
            ingest_p50_ms: s.ingest_p50_ms,
            ingest_p99_ms: s.ingest_p99_ms,
            bridge_p50_ms: s.bridge_p50_ms,
            bridge_p99_ms: s.bridge_p99_ms,
            model_p50_ms: s.model_p50_ms,
            model_p99_ms: s.model_p99_ms,
            render_p50_ms: s.render_p50_ms,
            render_p99_ms: s.render_p99_ms,
        },
        model_p99_ms_end: s.model_p99_ms,
        model_p99_ms_mid: mid.map_or(0.0, |x| x.model_p99_ms),
        model_p50_ms_end: s.model_p50_ms,
        model_p50_ms_mid: mid.map_or(0.0, |x| x.model_p50_ms),
        model_p99_ms_max_first_half: max_p99(&|t| t < half),
        model_p99_ms_max_second_half: max_p99(&|t| t >= half),
        skipped_bridge_busy: s.skipped_bridge_busy,
        skipped_bridge_warmup: s.skipped_bridge_warmup,
        skipped_admission: s.skipped_admission,
        skipped_recon_busy: s.skipped_recon_busy,
        frames_dropped: s.frames_dropped,
        step_ms: s.step_ms,
        static_scene: s.static_scene,
        static_age_s: s.static_age_s,
        memory,
        stop_s,
        exit_code,
        nodes_alive_until_stop: alive,
        nodes_gone_at_stop: Vec::new(),
        renders: Renders::default(),
        psnr,
        samples,
    }
}

fn print_table(r: &LiveBench) {
    println!(
        "{}: {} pass(es), {:.1} fps, {:.0} s of stream, ran {:.0} s",
        r.bag, r.passes, r.camera_fps, r.stream_s, r.ran_s
    );
    println!(
        "sets into the model (trained): {} of {} received ({:.2}/s after the warm-up)",
        r.sets_in_model, r.sets_received, r.sets_per_s_after_warmup
    );
    let l = &r.latency;
    println!(
        "{:<28} {:>9} {:>9}",
        "latency from ingest receipt", "p50 ms", "p99 ms"
    );
    for (n, p50, p99) in [
        ("published by ingest", l.ingest_p50_ms, l.ingest_p99_ms),
        ("published by the bridge", l.bridge_p50_ms, l.bridge_p99_ms),
        ("first training step", l.model_p50_ms, l.model_p99_ms),
        ("first render", l.render_p50_ms, l.render_p99_ms),
    ] {
        println!("{n:<28} {p50:>9.0} {p99:>9.0}");
    }
    println!(
        "model p99 (last 100 sets): {:.0} ms at mid-run, {:.0} ms at the end; max {:.0} ms in the first half, {:.0} ms in the second",
        r.model_p99_ms_mid, r.model_p99_ms_end, r.model_p99_ms_max_first_half, r.model_p99_ms_max_second_half
    );
    println!(
        "model p50 (last 100 sets): {:.0} ms at mid-run, {:.0} ms at the end",
        r.model_p50_ms_mid, r.model_p50_ms_end
    );
    println!(
        "skipped: {} bridge busy, {} bridge warm-up, {} admission, {} training busy; {} lost",
        r.skipped_bridge_busy,
        r.skipped_bridge_warmup,
        r.skipped_admission,
        r.skipped_recon_busy,
        r.frames_dropped
    );
    println!(
        "step {:.0} ms; static scene {} ({:.1} s old at the end)",
        r.step_ms, r.static_scene, r.static_age_s
    );
    println!(
        "{:<14} {:>10} {:>8} {:>8} {:>9} {:>9}",
        "node", "RSS MiB", "min", "max", "growth %", "spread %"
    );
    for m in &r.memory {
        println!(
            "{:<14} {:>10.0} {:>8.0} {:>8.0} {:>9.1} {:>9.1}",
            m.node, m.median_mib, m.min_mib, m.max_mib, m.growth_pct, m.spread_pct
        );
    }
    println!(
        "renders while streaming (256² pinhole, 2 Hz): {} asked, {} ok, {} refused; round trip p50 {:.0} ms, p99 {:.0} ms",
        r.renders.asked,
        r.renders.ok,
        r.renders.refused,
        r.renders.round_trip_p50_ms,
        r.renders.round_trip_p99_ms
    );
    for p in &r.psnr {
        println!(
            "PSNR at {:>5.0} s ({}): trajectory {} seen {}",
            p.seconds,
            p.scope,
            p.trajectory.map_or("-".into(), |v| format!("{v:.2}")),
            p.seen.map_or("-".into(), |v| format!("{v:.2}"))
        );
    }
    println!(
        "stop: {}; exit code {:?}; every node alive until the stop: {}",
        r.stop_s.map_or("ended by itself".into(), |s| format!(
            "{s:.2} s after SIGINT"
        )),
        r.exit_code,
        r.nodes_alive_until_stop
    );
}

fn plot(r: &LiveBench, path: &Path) -> anyhow::Result<()> {
    let pal = palette();
    let series = |name: &str, c: usize, pts: Vec<(f64, f64)>| Series {
        name: name.into(),
        color: pal[c % pal.len()],
        points: pts,
    };
    let lag = LinePlot {
        title: format!("{}: latency to the model", r.bag),
        x_label: "seconds".into(),
        y_label: "ms".into(),
        series: vec![
            series(
                "p50",
                0,
                r.samples.iter().map(|s| (s.t_s, s.model_p50_ms)).collect(),
            ),
            series(
                "p99",
                1,
                r.samples.iter().map(|s| (s.t_s, s.model_p99_ms)).collect(),
            ),
        ],
        width: 640,
        height: 300,
    };
    let mut nodes: Vec<String> = r
        .samples
        .iter()
        .flat_map(|s| s.rss_mib.iter().map(|x| x.0.clone()))
        .collect();
    nodes.sort();
    nodes.dedup();
    let mem = LinePlot {
        title: "resident memory per node".into(),
        x_label: "seconds".into(),
        y_label: "MiB".into(),
        series: nodes
            .iter()
            .enumerate()
            .map(|(i, n)| {
                series(
                    n,
                    i,
                    r.samples
                        .iter()
                        .filter_map(|s| s.rss_mib.iter().find(|x| &x.0 == n).map(|x| (s.t_s, x.1)))
                        .collect(),
                )
            })
            .collect(),
        width: 640,
        height: 300,
    };
    let mut panels = vec![lag.render(), mem.render()];
    if !r.psnr.is_empty() {
        let pts = |scope: &str, traj: bool| {
            r.psnr
                .iter()
                .filter(|p| p.scope == scope)
                .filter_map(|p| Some((p.seconds, if traj { p.trajectory? } else { p.seen? })))
                .collect::<Vec<_>>()
        };
        panels.push(
            LinePlot {
                title: "PSNR over time".into(),
                x_label: "seconds".into(),
                y_label: "dB".into(),
                series: vec![
                    series("window trajectory", 0, pts("window", true)),
                    series("window seen", 1, pts("window", false)),
                    series("now trajectory", 2, pts("now", true)),
                    series("now seen", 3, pts("now", false)),
                ],
                width: 640,
                height: 300,
            }
            .render(),
        );
    }
    let rows: Vec<Vec<&crate::img::ImageF32>> = panels.iter().map(|p| vec![p]).collect();
    crate::img::contact_sheet(&rows, 4).save_png(path)?;
    Ok(())
}

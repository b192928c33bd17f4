//! `stitch4d recon` (also the `stitch4d-recon` executable): the reconstruction node.

use std::net::IpAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context as _;

use crate::method::{MethodConfig, MethodKind, Profile};
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use crate::msgs::std_msgs::Header;
use crate::msgs::stitch4d::ReconStatus;
use crate::msgs::RosMessage;
use crate::nodes::recon::{
    prepare_bag_feed, render_side, run_bag_feed, ReconLive, ReconNodeConfig,
};
use crate::nodes::{RenderLimits, RenderServer};
use crate::ros::render_topics::{spawn_render_loop, RenderLoopCounts};
use crate::ros::wire::Wire;
use crate::ros::{self, DdsConfig};
use crate::splat::CpuBackend;

/// The reconstruction node: trains the shared 4D scene online and serves renders on the
/// ROS 2 graph.
///
/// Frames come from a scene bag replayed at --rate through the live chain, wired with
/// channels: one ingest per camera (validation, causal dynamic masks), the frame-set
/// stage (ApproximateTime sync, cross-location depth, bridge views), then the engine,
/// which trains between arrivals and publishes a snapshot after every --snapshot-every
/// steps. (Ingest and bridge as separate nodes on the graph: see README, "ROS 2 node
/// suite".) Render requests
/// (stitch4d/msg/RenderRequest on /stitch4d/render_request) are answered on
/// /stitch4d/render_result from the latest snapshot, never waiting for a step; the colour
/// also goes to /stitch4d/render/image. Status (stitch4d/msg/ReconStatus) is published at
/// 1 Hz on /stitch4d/status and as diagnostic_msgs/DiagnosticArray on /diagnostics. With --checkpoint the node resumes after a crash or restart.
///
/// DDS uses only the addresses given with --interface (default 127.0.0.1: nothing leaves
/// the machine). Example, then a request from another shell (see README):
///
///   stitch4d recon bags/intersection_s1.mcap --profile ci --duration 60
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// Scene bag whose frames are replayed into the engine.
    pub bag: PathBuf,
    /// Size preset of the method's settings.
    #[arg(long, value_enum, default_value = "ci")]
    pub profile: Profile,
    /// Method (its engine configuration).
    #[arg(long, value_enum, default_value = "stitch4d")]
    pub method: MethodKind,
    /// Replay rate, frame sets per second (default: 10).
    #[arg(long, default_value_t = 10.0)]
    pub rate: f64,
    /// Sliding window in seconds of scene time (default: keep every frame).
    #[arg(long)]
    pub window: Option<f64>,
    /// Stop after this many seconds (default: run until SIGINT/SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Publish a snapshot for rendering after this many steps.
    #[arg(long, default_value_t = 1)]
    pub snapshot_every: u64,
    /// DDS domain id.
    #[arg(long, default_value_t = 0)]
    pub domain_id: u16,
    /// IP address of an interface DDS may use (repeatable; default 127.0.0.1).
    #[arg(long = "interface")]
    pub interfaces: Vec<IpAddr>,
    /// Checkpoint file: resumed from when it exists (its engine settings win), written
    /// every --checkpoint-every seconds and on stop. A file that does not load is an
    /// error, never overwritten.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Seconds between checkpoints.
    #[arg(long, default_value_t = 30.0)]
    pub checkpoint_every: f64,
    /// Render requests waiting at most (more are answered STATUS_BUSY).
    #[arg(long, default_value_t = 16)]
    pub render_queue: usize,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    if !(a.rate.is_finite() && a.rate > 0.0) {
        anyhow::bail!("--rate {} must be > 0", a.rate);
    }
    if let Some(d) = a.duration {
        if !(d.is_finite() && d > 0.0) {
            anyhow::bail!("--duration {d} must be > 0");
        }
    }
    if !(a.checkpoint_every.is_finite() && a.checkpoint_every > 0.0) {
        anyhow::bail!("--checkpoint-every {} must be > 0", a.checkpoint_every);
    }
    let cfg = ReconNodeConfig {
        method: MethodConfig::profile(a.profile),
        kind: a.method,
        rate_fps: a.rate,
        window_s: a.window,
        snapshot_every: a.snapshot_every.max(1),
        checkpoint: a.checkpoint.clone(),
        checkpoint_every_s: a.checkpoint_every,
    };
    let dds = DdsConfig {
        domain_id: a.domain_id,
        interfaces: if a.interfaces.is_empty() {
            DdsConfig::default().interfaces
        } else {
            a.interfaces.iter().map(|i| i.to_string()).collect()
        },
    };
    let t0 = Instant::now();
    let feed =
        prepare_bag_feed(&a.bag, &cfg).with_context(|| format!("preparing {}", a.bag.display()))?;
    tracing::info!(
        "{}: {} frames prepared in {:.1} s",
        a.bag.display(),
        feed.frames,
        t0.elapsed().as_secs_f64()
    );
    let (snapshots, time_map) = render_side(&feed);
    let limits = RenderLimits {
        queue: a.render_queue.max(1),
        ..Default::default()
    };
    let server = RenderServer::new(snapshots, time_map, CpuBackend::<f32>::new(), limits)
        .map_err(anyhow::Error::msg)?;

    let ctx = ros::context(&dds)?;
    let mut node = ros::node(&ctx, "recon")?;
    let stop = Arc::new(AtomicBool::new(false));
    install_stop_signals(&stop);
    let counts = Arc::new(RenderLoopCounts::default());
    let render = spawn_render_loop(&ctx, &mut node, server, stop.clone(), counts.clone())?;
    let status_topic = node
        .create_topic(
            &ros::topic_name(ros::STATUS_TOPIC)?,
            ros::type_name(ReconStatus::TYPE)?,
            &ros::reliable_qos(4),
        )
        .map_err(|e| anyhow::anyhow!("creating {}: {e:?}", ros::STATUS_TOPIC))?;
    let status_pub = node
        .create_publisher::<Wire<ReconStatus>>(&status_topic, None)
        .map_err(|e| anyhow::anyhow!("creating {}: {e:?}", ros::STATUS_TOPIC))?;
    let diag_topic = node
        .create_topic(
            &ros::topic_name(ros::DIAGNOSTICS_TOPIC)?,
            ros::type_name(DiagnosticArray::TYPE)?,
            &ros::reliable_qos(4),
        )
        .map_err(|e| anyhow::anyhow!("creating {}: {e:?}", ros::DIAGNOSTICS_TOPIC))?;
    let diag_pub = node
        .create_publisher::<Wire<DiagnosticArray>>(&diag_topic, None)
        .map_err(|e| anyhow::anyhow!("creating {}: {e:?}", ros::DIAGNOSTICS_TOPIC))?;
    tracing::info!(
        "serving renders on {} (domain {}, interfaces {:?})",
        ros::RENDER_REQUEST_TOPIC,
        dds.domain_id,
        dds.interfaces
    );

    let live = Arc::new(ReconLive::default());
    let train = {
        let (stop, live, cfg) = (stop.clone(), live.clone(), cfg.clone());
        let duration = a.duration.map(Duration::from_secs_f64);
        std::thread::Builder::new()
            .name("train".into())
            .spawn(move || {
                let r = run_bag_feed(feed, &cfg, &stop, duration, &live);
                stop.store(true, Ordering::Relaxed);
                r
            })?
    };
    let mut last_status = Instant::now() - Duration::from_secs(2);
    while !stop.load(Ordering::Relaxed) {
        if last_status.elapsed() >= Duration::from_secs(1) {
            last_status = Instant::now();
            let now_ns = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos() as u64)
                .unwrap_or(0);
            let status = ReconStatus {
                header: Header {
                    stamp: Time::from_nanos(now_ns),
                    frame_id: "world".into(),
                },
                step: live.steps.load(Ordering::Relaxed),
                gaussians: live.gaussians.load(Ordering::Relaxed) as u32,
                loss: live.loss(),
                frames_in_window: live.frames_in_window.load(Ordering::Relaxed) as u32,
                window_start: Time::from_nanos(live.window_start_ns.load(Ordering::Relaxed)),
                window_end: Time::from_nanos(live.window_end_ns.load(Ordering::Relaxed)),
                step_ms: live.step_ms(),
                latency_ms: live.latency_ms(),
                frames_received: live.frames_received.load(Ordering::Relaxed),
                frames_dropped: live.frames_dropped.load(Ordering::Relaxed),
                renders_ok: counts.ok.load(Ordering::Relaxed),
                renders_failed: counts.failed.load(Ordering::Relaxed),
            };
            tracing::info!(
                "step {}, {} Gaussians, loss {:.4}, {} frames, {:.0} ms/step, renders {} ok / {} refused",
                status.step,
                status.gaussians,
                status.loss,
                status.frames_received,
                status.step_ms,
                status.renders_ok,
                status.renders_failed
            );
            let diag = diagnostics(&status, counts.malformed.load(Ordering::Relaxed));
            if let Err(e) = status_pub.publish(Wire(status)) {
                tracing::debug!("status not published: {e}");
            }
            if let Err(e) = diag_pub.publish(Wire(diag)) {
                tracing::debug!("diagnostics not published: {e}");
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let engine = train
        .join()
        .map_err(|_| anyhow::anyhow!("the training thread panicked"))??;
    let served = render
        .join()
        .map_err(|_| anyhow::anyhow!("the render thread panicked"))?;
    tracing::info!(
        "stopped after {} steps; renders: {} ok, {} refused, {} malformed requests",
        engine.steps(),
        served.ok,
        served.failed(),
        counts.malformed.load(Ordering::Relaxed)
    );
    Ok(())
}

/// The status as one `diagnostic_msgs/DiagnosticStatus` (`stitch4d/recon`): OK while
/// training, WARN before the first step.
fn diagnostics(s: &ReconStatus, malformed: u64) -> DiagnosticArray {
    let kv = |k: &str, v: String| KeyValue {
        key: k.into(),
        value: v,
    };
    let (level, message) = if s.step == 0 {
        (DiagnosticStatus::WARN, "waiting for the first frames")
    } else {
        (DiagnosticStatus::OK, "training")
    };
    DiagnosticArray {
        header: s.header.clone(),
        status: vec![DiagnosticStatus {
            level,
            name: "stitch4d/recon: engine".into(),
            message: message.into(),
            hardware_id: "stitch4d".into(),
            values: vec![
                kv("step", s.step.to_string()),
                kv("gaussians", s.gaussians.to_string()),
                kv("loss", format!("{:.5}", s.loss)),
                kv("frames received", s.frames_received.to_string()),
                kv("frames in window", s.frames_in_window.to_string()),
                kv(
                    "window (s)",
                    format!(
                        "{:.3} to {:.3}",
                        s.window_start.to_nanos() as f64 * 1e-9,
                        s.window_end.to_nanos() as f64 * 1e-9
                    ),
                ),
                kv("step ms", format!("{:.1}", s.step_ms)),
                kv("frame latency ms", format!("{:.0}", s.latency_ms)),
                kv("frames dropped", s.frames_dropped.to_string()),
                kv("renders ok", s.renders_ok.to_string()),
                kv("renders refused", s.renders_failed.to_string()),
                kv("malformed requests", malformed.to_string()),
            ],
        }],
    }
}

/// SIGINT/SIGTERM set `stop` (a clean shutdown: threads finish, counts are logged).
fn install_stop_signals(stop: &Arc<AtomicBool>) {
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        if let Err(e) = signal_hook::flag::register(sig, stop.clone()) {
            tracing::warn!("cannot handle signal {sig}: {e}");
        }
    }
}

//! `stitch4d recon` (also the `stitch4d-recon` executable): the reconstruction node.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context as _;

use crate::method::MethodConfig;
use crate::method::RigGeometry;
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use crate::msgs::sensor_msgs::PointCloud2;
use crate::msgs::std_msgs::Header;
use crate::msgs::stitch4d::ReconStatus;
use crate::msgs::stitch4d::{FrameSet as FrameSetMsg, RigPlan as RigPlanMsg};
use crate::nodes::bridge::PreparedSet;
use crate::nodes::cloud::gaussian_cloud;
use crate::nodes::frame_msgs::{frame_set_from_msg, rig_plan_from_msg, rig_plan_msg};
use crate::nodes::latest::LatestQueue;
use crate::nodes::recon::{
    prepare_bag_feed, render_side, run_bag_feed, run_sets, BagFeed, ReconLive, ReconNodeConfig,
    Trainer,
};
use crate::nodes::runtime::{Every, Flow, Runtime};
use crate::nodes::{RenderLimits, RenderServer, TimeMapCell};
use crate::ros;
use crate::ros::render_topics::{spawn_render_loop, RenderLoopCounts};
use crate::ros::wire::Wire;
use crate::settings::ReconNodeSettings;

/// The reconstruction node: trains the shared 4D scene online and serves renders on the
/// ROS 2 graph.
///
/// Frames come either from the graph (no BAG: stitch4d/msg/FrameSet on
/// /stitch4d/frame_sets, published by `stitch4d bridge`, fed by one `stitch4d ingest`
/// per camera; give --cameras), or from a scene bag replayed at --rate through the same
/// chain wired with channels: one ingest per camera (validation, causal dynamic masks),
/// the frame-set stage (ApproximateTime sync, cross-location depth, bridge views), then
/// the engine, which trains between arrivals and publishes a snapshot after every
/// --snapshot-every steps. Render requests
/// (stitch4d/msg/RenderRequest on /stitch4d/render_request) are answered on
/// /stitch4d/render_result from the latest snapshot, never waiting for a step; the colour
/// also goes to /stitch4d/render/image. Status (stitch4d/msg/ReconStatus) is published at
/// 1 Hz on /stitch4d/status and as diagnostic_msgs/DiagnosticArray on /diagnostics; the
/// Gaussian centres with their colours every 2 s as sensor_msgs/PointCloud2 on
/// /stitch4d/gaussians (frame world), for rviz and Foxglove. With --checkpoint the node resumes after a crash or restart.
///
/// DDS uses only the addresses given with --interface (default 127.0.0.1: nothing leaves
/// the machine). Example, then a request from another shell (see docs/USAGE.md, "Render requests over ROS 2"):
///
///   stitch4d recon bags/intersection_s1.mcap --profile ci --duration 60
///   stitch4d recon --cameras 2 --profile ci        # frame sets from the graph
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// Settings file (YAML with the keys of the flags below, nested as `recon:`, `dds:`,
    /// `frames:`; `stitch4d launch` writes one per node); flags given as well win.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub node: ReconNodeSettings,
}

use crate::util::lower_thread_priority;

/// Makes the shared rayon pool (which only training uses here: renders have their own)
/// run at the training's priority.
fn lower_training_pool_priority(nice: u8) {
    if nice == 0 {
        return;
    }
    if let Err(e) = rayon::ThreadPoolBuilder::new()
        .start_handler(move |_| lower_thread_priority(nice))
        .build_global()
    {
        tracing::warn!("training pool priority not lowered: {e}");
    }
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let n = a.node;
    n.validate()?;
    let r = &n.recon;
    lower_training_pool_priority(r.train_nice);
    let cfg = ReconNodeConfig {
        method: MethodConfig::profile(n.profile),
        kind: n.method,
        rate_fps: n.rate,
        window_s: r.window_s,
        snapshot_every: r.snapshot_every.max(1),
        checkpoint: r.checkpoint.clone(),
        checkpoint_every_s: r.checkpoint_every_s,
        backends: crate::gpu::BackendFactory::open(r.backend)?,
        admit_hz: r.admit_hz,
        admit_burst: r.admit_burst,
        max_untrained: r.max_untrained,
        recent: crate::recon::RecentSampling {
            // a bag replay trains as the offline evaluation does (uniformly)
            fraction: if n.bag.is_some() {
                0.0
            } else {
                r.recent_fraction
            },
            frames: r.recent_frames.max(1),
        },
    };
    tracing::info!("training on the {} backend", cfg.backends.name());
    let dds = &n.dds;
    // the node's loop (below); the training thread sets its stop flag when it is done
    let rt = Runtime::new(IDLE, None).with_signals();
    let stop = rt.stop_flag();
    let ctx = ros::context(dds)?;
    let mut node = ros::node(&ctx, "recon")?;
    let live = Arc::new(ReconLive::default());
    let duration = n.duration.map(Duration::from_secs_f64);
    // the training side: a bag replay, or frame sets from the graph
    // a window for the tests of a signal that lands before the node has any data
    crate::util::failpoint("recon.before_input");
    let (render_src, source) = match &n.bag {
        Some(bag) => {
            let t0 = Instant::now();
            let feed = prepare_bag_feed(bag, &cfg)
                .with_context(|| format!("preparing {}", bag.display()))?;
            tracing::info!(
                "{}: {} frames read in {:.1} s; replaying at {} sets/s",
                bag.display(),
                feed.frames,
                t0.elapsed().as_secs_f64(),
                cfg.rate_fps
            );
            (render_side(&feed.trainer), Source::Bag(feed))
        }
        None => {
            let cameras = n
                .cameras
                .context("without BAG, --cameras N says how many cameras the rig has")?;
            let trainer = Trainer::new(
                cameras,
                None,
                10.0,
                &cfg,
                TimeMapCell::default(),
                r.time_unit_s,
            )?;
            let sub = ros::shm::FrameSubscription::new::<FrameSetMsg>(
                &mut node,
                &n.frames,
                ros::FRAME_SETS_TOPIC,
                16,
            )?;
            tracing::info!(
                "waiting for frame sets on {}",
                ros::shm::describe(&n.frames, ros::FRAME_SETS_TOPIC)
            );
            let plan_sub = ros::subscription::<RigPlanMsg>(
                &mut node,
                ros::RIG_PLAN_TOPIC,
                &ros::latched_qos(),
            )?;
            (render_side(&trainer), Source::Graph(trainer, sub, plan_sub))
        }
    };
    let (snapshots, time_map) = render_src;
    let cloud_snapshots = snapshots.clone();
    let limits = RenderLimits {
        queue: r.render_queue.max(1),
        budget_mb: r.render_budget_mb,
        ..Default::default()
    };
    let backends = crate::gpu::BackendFactory::open(r.render_backend)?;
    tracing::info!("render requests on the {} backend", backends.name());
    // two lanes (small renders, large ones), a backend each on one GPU context
    let quick = RenderServer::new(snapshots, time_map, backends.make(), limits)
        .map_err(anyhow::Error::msg)?;
    let large = quick.lane(backends.make()).renewing_backend({
        let backends = backends.clone();
        move || backends.make()
    });
    let counts = Arc::new(RenderLoopCounts::default());
    let render = spawn_render_loop(
        &ctx,
        &mut node,
        quick,
        large,
        r.render_service_mapping,
        stop.clone(),
        counts.clone(),
    )?;
    tracing::info!(
        "render service {} in the {} request mapping",
        crate::ros::render_topics::RENDER_SERVICE,
        r.render_service_mapping.name()
    );
    let status_pub =
        ros::publisher::<ReconStatus>(&mut node, ros::STATUS_TOPIC, &ros::reliable_qos(4))?;
    let cloud_pub =
        ros::publisher::<PointCloud2>(&mut node, ros::GAUSSIANS_TOPIC, &ros::reliable_qos(1))?;
    let mut cloud_tick = Every::after(CLOUD_EVERY, Instant::now());
    // A bag replay has no bridge node: this node says which rig its model is in (latched,
    // for viewers). On the graph the bridge node publishes it.
    let rig_pub = match n.bag {
        Some(_) => Some(ros::publisher::<RigPlanMsg>(
            &mut node,
            ros::RIG_PLAN_TOPIC,
            &ros::latched_qos(),
        )?),
        None => None,
    };
    let mut rig_sent = false;
    let diag_pub = ros::publisher::<DiagnosticArray>(
        &mut node,
        ros::DIAGNOSTICS_TOPIC,
        &ros::reliable_qos(4),
    )?;
    tracing::info!(
        "serving renders on {} (domain {}, interfaces {:?})",
        ros::RENDER_REQUEST_TOPIC,
        dds.domain_id,
        dds.interfaces
    );
    let malformed_sets = Arc::new(AtomicU64::new(0));
    let (graph_sub, graph_tx, train) = match source {
        Source::Bag(feed) => {
            let (stop, live, cfg) = (stop.clone(), live.clone(), cfg.clone());
            let nice = r.train_nice;
            let h = std::thread::Builder::new()
                .name("train".into())
                .spawn(move || {
                    lower_thread_priority(nice);
                    let r = run_bag_feed(feed, &cfg, &stop, duration, &live);
                    stop.store(true, Ordering::Relaxed);
                    r
                })?;
            (None, None, h)
        }
        Source::Graph(trainer, sub, plan_sub) => {
            let queue = Arc::new(LatestQueue::<PreparedSet>::new(r.set_queue.max(1)));
            let (stop, live, cfg) = (stop.clone(), live.clone(), cfg.clone());
            let dropped = malformed_sets.clone();
            let nice = r.train_nice;
            let (q, counts) = (queue.clone(), counts.clone());
            let h = std::thread::Builder::new()
                .name("train".into())
                .spawn(move || {
                    lower_thread_priority(nice);
                    let rendered = || counts.take_rendered();
                    let r = run_sets(
                        trainer, &*q, &rendered, &dropped, &cfg, &stop, duration, &live,
                    );
                    stop.store(true, Ordering::Relaxed);
                    r
                })?;
            (Some((sub, plan_sub)), Some(queue), h)
        }
    };
    // the rig the bridge node planned (latched): sets are taken once it is known
    let mut plan: Option<Arc<RigGeometry>> = None;
    let mut status_tick = Every::new(STATUS_EVERY);
    rt.run(|turn| {
        let mut work = Flow::Idle;
        if let (Some((sub, plan_sub)), Some(tx)) = (&graph_sub, &graph_tx) {
            for msg in ros::take_all::<RigPlanMsg>(plan_sub, ros::RIG_PLAN_TOPIC, &malformed_sets) {
                match (rig_plan_from_msg(&msg), &plan) {
                    (Ok(g), None) => {
                        tracing::info!(
                            "rig plan received: {} cameras, {} bridges, panoramas {}x{}",
                            g.poses.len(),
                            g.bridges.len(),
                            g.erp.width,
                            g.erp.height
                        );
                        plan = Some(Arc::new(g));
                    }
                    (Ok(g), Some(p)) if **p != g => tracing::warn!(
                        "a new rig plan ({} cameras, {} bridges) refused: this node trains in the first one ({} cameras, {} bridges); restart it to train in another rig",
                        g.poses.len(),
                        g.bridges.len(),
                        p.poses.len(),
                        p.bridges.len()
                    ),
                    (Ok(_), Some(_)) => {}
                    (Err(e), _) => {
                        malformed_sets.fetch_add(1, Ordering::Relaxed);
                        tracing::warn!("rig plan refused: {e}");
                    }
                }
            }
            // until the plan is known, sets wait in the subscription (keep-last)
            let sets = match &plan {
                Some(p) => sub
                    .take_all::<FrameSetMsg>(ros::FRAME_SETS_TOPIC, &malformed_sets)
                    .into_iter()
                    .map(|m| (frame_set_from_msg(&m, p), m.index))
                    .collect(),
                None => Vec::new(),
            };
            for (set, index) in sets {
                work = Flow::Busy;
                match set {
                    Ok(mut set) => {
                        if set.timing.bridge_published_ns == 0 {
                            // a bridge node that does not stamp its sets: from here on
                            set.timing.bridge_published_ns = turn.wall_ns;
                        }
                        // waiting sets more than SET_MAX_LAG behind the newest go first
                        // (a burst gets through whole, a busy loop never falls behind)
                        let skipped =
                            tx.push_within(set, SET_MAX_LAG.as_nanos() as i64, |s| s.stamp_ns);
                        for old in skipped {
                            tracing::debug!(
                                "frame set {} skipped: newer ones took its place while training was busy",
                                old.index
                            );
                        }
                    }
                    Err(e) => {
                        malformed_sets.fetch_add(1, Ordering::Relaxed);
                        tracing::warn!("frame set {} refused: {e}", index);
                    }
                }
            }
        }
        if let (Some(p), false, Some(g)) = (&rig_pub, rig_sent, live.rig.get()) {
            rig_sent = true;
            match p.publish(Wire(rig_plan_msg(g, turn.wall_ns))) {
                Ok(()) => tracing::info!("rig plan published on {}", ros::RIG_PLAN_TOPIC),
                Err(e) => tracing::warn!("rig plan not published: {e}"),
            }
        }
        // the Gaussian centres for rviz / Foxglove, every 2 s (a render-side read of the
        // latest snapshot: training never waits for it)
        let now_ns = turn.wall_ns.max(0) as u64;
        if cloud_tick.due(turn.now) {
            let snap = cloud_snapshots.load();
            if let Some(cloud) = gaussian_cloud(&snap, Header::new(now_ns, "world")) {
                if let Err(e) = cloud_pub.publish(Wire(cloud)) {
                    tracing::debug!("point cloud not published: {e}");
                }
            }
        }
        if status_tick.due(turn.now) {
            let lat = live.latency();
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
                ingest_p50_ms: lat.ingest[0],
                ingest_p99_ms: lat.ingest[1],
                bridge_p50_ms: lat.bridge[0],
                bridge_p99_ms: lat.bridge[1],
                model_p50_ms: lat.model[0],
                model_p99_ms: lat.model[1],
                render_p50_ms: lat.render[0],
                render_p99_ms: lat.render[1],
                skipped_bridge_busy: live.skipped_bridge_busy.load(Ordering::Relaxed),
                skipped_bridge_warmup: live.skipped_bridge_warmup.load(Ordering::Relaxed),
                skipped_admission: live.skipped_admission.load(Ordering::Relaxed),
                skipped_recon_busy: live.skipped_recon_busy.load(Ordering::Relaxed),
                static_scene: live.static_scene.load(Ordering::Relaxed),
                static_age_s: live.static_age_s(),
                frames_trained: live.frames_trained.load(Ordering::Relaxed),
            };
            tracing::info!(
                "step {}, {} Gaussians, loss {:.4}, {} sets trained of {} received ({} in the window), {:.0} ms/step, {:.0} ms/set added, latency to the model p50/p99 {:.0}/{:.0} ms, skipped {} (bridge busy) {} (warm-up) {} (admission) {} (training busy), renders {} ok / {} refused",
                status.step,
                status.gaussians,
                status.loss,
                status.frames_trained,
                status.frames_received,
                status.frames_in_window,
                status.step_ms,
                live.add_ms(),
                status.model_p50_ms,
                status.model_p99_ms,
                status.skipped_bridge_busy,
                status.skipped_bridge_warmup,
                status.skipped_admission,
                status.skipped_recon_busy,
                status.renders_ok,
                status.renders_failed
            );
            let diag = diagnostics(
                &status,
                counts.malformed.load(Ordering::Relaxed),
                counts.lost.load(Ordering::Relaxed),
            );
            if let Err(e) = status_pub.publish(Wire(status)) {
                tracing::debug!("status not published: {e}");
            }
            if let Err(e) = diag_pub.publish(Wire(diag)) {
                tracing::debug!("diagnostics not published: {e}");
            }
        }
        Ok::<_, anyhow::Error>(work)
    })?;
    let engine = train
        .join()
        .map_err(|_| anyhow::anyhow!("the training thread panicked"))??;
    let served = render.join().map_err(anyhow::Error::msg)?;
    tracing::info!(
        "stopped after {} steps with {} frames in the model; renders: {} ok, {} refused, {} malformed requests, {} requests lost by the transport",
        engine.steps(),
        engine.frames(),
        served.ok,
        served.failed(),
        counts.malformed.load(Ordering::Relaxed),
        counts.lost.load(Ordering::Relaxed)
    );
    Ok(())
}

/// The node loop's idle sleep, and its ticks: status (and diagnostics), point cloud.
const IDLE: Duration = Duration::from_millis(50);
const STATUS_EVERY: Duration = Duration::from_secs(1);
const CLOUD_EVERY: Duration = Duration::from_secs(2);

/// How far a waiting frame set may lag behind the newest before it is skipped.
const SET_MAX_LAG: Duration = Duration::from_secs(2);

/// Where the training side's frame sets come from (one value per process: the size
/// difference of the variants costs nothing).
#[allow(clippy::large_enum_variant)]
enum Source {
    Bag(BagFeed),
    /// Frame sets from the graph, and the rig plan they were made in (latched).
    Graph(
        Trainer,
        crate::ros::shm::FrameSubscription,
        ros2_client::Subscription<crate::ros::wire::RawBody>,
    ),
}

/// The status as one `diagnostic_msgs/DiagnosticStatus` (`stitch4d/recon`): OK while
/// training, WARN before the first step.
fn diagnostics(s: &ReconStatus, malformed: u64, lost: u64) -> DiagnosticArray {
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
                kv("frames trained", s.frames_trained.to_string()),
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
                kv(
                    "latency p50/p99 ms: ingest, bridge, model, render",
                    format!(
                        "{:.0}/{:.0}, {:.0}/{:.0}, {:.0}/{:.0}, {:.0}/{:.0}",
                        s.ingest_p50_ms,
                        s.ingest_p99_ms,
                        s.bridge_p50_ms,
                        s.bridge_p99_ms,
                        s.model_p50_ms,
                        s.model_p99_ms,
                        s.render_p50_ms,
                        s.render_p99_ms
                    ),
                ),
                kv(
                    "sets skipped: bridge busy, bridge warm-up, admission, training busy",
                    format!(
                        "{}, {}, {}, {}",
                        s.skipped_bridge_busy,
                        s.skipped_bridge_warmup,
                        s.skipped_admission,
                        s.skipped_recon_busy
                    ),
                ),
                kv(
                    "depth",
                    if s.static_scene == 0 {
                        "per set".to_string()
                    } else {
                        format!(
                            "static scene {}, {:.1} s old",
                            s.static_scene, s.static_age_s
                        )
                    },
                ),
                kv("frames dropped", s.frames_dropped.to_string()),
                kv("renders ok", s.renders_ok.to_string()),
                kv("renders refused", s.renders_failed.to_string()),
                kv("malformed requests", malformed.to_string()),
                kv("requests lost by the transport", lost.to_string()),
            ],
        }],
    }
}

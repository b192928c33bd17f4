//! `stitch4d bridge` (also `stitch4d-bridge`): the bridge node.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::method::{MethodConfig, RigGeometry};
use crate::msgs::stitch4d::{
    CameraFrame as CameraFrameMsg, FrameSet as FrameSetMsg, RigPlan as RigPlanMsg,
};
use crate::nodes::bridge::{
    wall_ns, BridgeStageConfig, SetPreparer, SetSync, StageEvent, SyncEvent, SyncedSet, Synthesizer,
};
use crate::nodes::frame_msgs::{camera_frame_from_msg, frame_set_msg, rig_plan_msg};
use crate::nodes::latest::LatestQueue;
use crate::nodes::runtime::{Every, Flow, Runtime};
use crate::nodes::static_scene::StaticSceneConfig;
use crate::ros;
use crate::ros::wire::Wire;
use crate::settings::{BridgeNodeSettings, SynthesizerKind};
use crate::sync::SyncConfig;

/// The bridge node: synchronises the ingest nodes' frames (stitch4d/msg/CameraFrame on
/// /stitch4d/camera_frames) into frame sets with message_filters' ApproximateTime policy,
/// estimates each set's cross-location depth, synthesizes the bridge panoramas between
/// neighbouring cameras (MVBM), and publishes stitch4d/msg/FrameSet on
/// /stitch4d/frame_sets for `stitch4d recon`. A camera silent for --silence-timeout-ms
/// is named in a warning and the sets go on without it.
///
/// Live at camera rate: the cameras are fixed, so each camera's background depth (stereo
/// over a median of its first --static-frames frames) and each bridge's warp of the
/// backgrounds are computed once, on a thread of their own at a lowered priority, and
/// refreshed every --static-refresh-s seconds of stream and when a camera's frames
/// differ from its background for a while (bumped camera, light); each set then costs
/// only its moving things. Frames are read while a set is prepared; a set that
/// completes while the preparation is busy takes the place of the one waiting (latest
/// wins), and every skipped set is counted (log, and the FrameSet's counters, which the
/// reconstruction node reports on /stitch4d/status).
///
/// Bridges come from the depth warp on this host (--synthesizer warp) or from a view
/// model serving stitch4d/srv/SynthesizeView on another host (--synthesizer remote, e.g.
/// a generative model on a GPU server); a bridge the service does not deliver in time is
/// synthesized by the depth warp, with a warning naming the service and the reason.
///
///   stitch4d bridge --cameras cam0,cam1 --profile ci
///   stitch4d bridge --cameras cam0,cam1 --synthesizer remote --synth-timeout-s 20
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// Settings file (YAML with the keys of the flags below, nested as `bridge:`, `dds:`,
    /// `frames:`; `stitch4d launch` writes one per node); flags given as well win.
    #[arg(long, value_name = "FILE")]
    pub config: Option<std::path::PathBuf>,
    #[command(flatten)]
    pub node: BridgeNodeSettings,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let n = a.node;
    n.validate()?;
    let b = &n.bridge;
    let method = MethodConfig::profile(n.profile);
    let ctx = ros::context(&n.dds)?;
    let mut node = ros::node(&ctx, "bridge")?;
    let mut remote_counts = None;
    let synth: Option<Box<dyn crate::bridge::ViewSynthesizer>> = match b.synthesizer {
        SynthesizerKind::Warp => None,
        SynthesizerKind::Remote => {
            let remote = ros::synth_client::RemoteSynthesizer::new(
                &ctx,
                &mut node,
                ros::synth_client::RemoteSettings {
                    service: b.synth_service.clone(),
                    // both checked positive and finite by `BridgeSettings::validate`
                    timeout: Duration::from_secs_f64(b.synth_timeout_s),
                    retry_after: Duration::from_secs_f64(b.synth_retry_s),
                },
            )?;
            // Discovery takes a moment; a set that comes first falls back, not lost.
            let t = Instant::now();
            while !remote.server_matched(&node) && t.elapsed() < Duration::from_secs(5) {
                std::thread::sleep(Duration::from_millis(50));
            }
            if remote.server_matched(&node) {
                tracing::info!(
                    "bridges from {} (matched after {:.1} s)",
                    b.synth_service,
                    t.elapsed().as_secs_f64()
                );
            } else {
                tracing::warn!(
                    "no server of {} found yet; bridges fall back to the depth warp until it answers",
                    b.synth_service
                );
            }
            remote_counts = Some(remote.counts());
            Some(Box::new(remote))
        }
    };
    let stage_cfg = BridgeStageConfig {
        cameras: n.cameras.clone(),
        sync: SyncConfig {
            max_interval_ms: Some(b.max_interval_ms),
            inter_message_lower_bound_ms: b.lower_bound_ms,
            silence_timeout_ms: b.silence_timeout_ms,
            ..SyncConfig::default()
        },
        method,
        with_bridges: n.method.uses_bridges(),
        camera_height_m: b.camera_height_m,
        static_scene: StaticSceneConfig {
            enabled: b.static_scene,
            frames: b.static_frames,
            refresh_s: b.static_refresh_s,
            ..StaticSceneConfig::default()
        },
        warmup_bytes: b.warmup_mb << 20,
    };
    let mut sync = SetSync::new(n.cameras.clone(), stage_cfg.sync.clone())?;
    let synth = match synth {
        Some(remote) => Synthesizer::Other(remote),
        None => Synthesizer::Warp(stage_cfg.method.synthesizer()),
    };
    let mut prep = SetPreparer::new(
        stage_cfg,
        Arc::new(crate::depth::SphericalSweepStereo::default()),
        synth,
    );
    let rt = Runtime::new(IDLE, n.duration).with_signals();
    let stop = rt.stop_flag();
    let frames = ros::shm::FrameSubscription::new::<CameraFrameMsg>(
        &mut node,
        &n.frames,
        ros::CAMERA_FRAMES_TOPIC,
        64,
    )?;
    let out = ros::shm::FramePublisher::<FrameSetMsg>::new(
        &mut node,
        &n.frames,
        ros::FRAME_SETS_TOPIC,
        16,
    )?;
    tracing::info!(
        "synchronising {:?} from {} → {}",
        n.cameras,
        ros::shm::describe(&n.frames, ros::CAMERA_FRAMES_TOPIC),
        ros::shm::describe(&n.frames, ros::FRAME_SETS_TOPIC)
    );
    // The preparation runs on a thread of its own (at the training's lowered priority:
    // ingest and rendering come first), so that this loop keeps reading frames; sets
    // reach it through a queue bounded by age (MAX_LAG: a set older than that behind the
    // newest is skipped, counted) and by PENDING_SETS, so a burst gets through whole and a
    // preparation that cannot keep up (a remote view model) loses the oldest, never
    // falling further behind; prepared sets come back here to be published (the
    // publishers stay on this thread).
    let pending = Arc::new(LatestQueue::<SyncedSet>::new(PENDING_SETS));
    let (done_tx, done_rx) = std::sync::mpsc::channel::<Vec<StageEvent>>();
    let worker = {
        let (pending, stop) = (pending.clone(), stop.clone());
        std::thread::Builder::new()
            .name("prepare".into())
            .spawn(move || {
                crate::util::lower_thread_priority(10);
                let send = |ev: Vec<StageEvent>| ev.is_empty() || done_tx.send(ev).is_ok();
                loop {
                    prep.skipped_busy = pending.replaced();
                    let ev = match pending.pop_timeout(Duration::from_millis(20)) {
                        Some(set) => prep.push(set),
                        None if pending.is_closed() => break,
                        None => prep.poll(),
                    };
                    if !send(ev) {
                        return;
                    }
                    if stop.load(Ordering::Relaxed) && !pending.is_closed() {
                        // stopping: only what is already prepared goes out
                        return;
                    }
                }
                send(prep.poll());
            })?
    };
    let malformed = AtomicU64::new(0);
    let (mut published, mut refused) = (0u64, 0u64);
    let mut log = Every::after(LOG_EVERY, Instant::now());
    let mut unheard = ros::Unheard::new(Instant::now());
    let sets_lost = std::cell::Cell::new(0u64);
    // the rig plan goes out once (latched), before the first set made in it
    let plan_pub =
        ros::publisher::<RigPlanMsg>(&mut node, ros::RIG_PLAN_TOPIC, &ros::latched_qos())?;
    let mut plan_sent: Option<Arc<RigGeometry>> = None;
    let mut handle = |events: Vec<StageEvent>, published: &mut u64| {
        for ev in &events {
            match ev {
                StageEvent::Lost(_) => sets_lost.set(sets_lost.get() + 1),
                StageEvent::Set(s)
                    if !plan_sent.as_ref().is_some_and(|p| Arc::ptr_eq(p, &s.rig)) =>
                {
                    match plan_pub.publish(Wire(rig_plan_msg(&s.rig, s.stamp_ns))) {
                        Ok(()) => {
                            tracing::info!("rig plan published on {}", ros::RIG_PLAN_TOPIC);
                            plan_sent = Some(s.rig.clone());
                        }
                        Err(e) => tracing::warn!("rig plan not published: {e}"),
                    }
                }
                StageEvent::Set(_) => {}
            }
        }
        *published += publish_sets(events, &n.cameras, &out);
    };
    rt.run(|turn| {
        let mut batch = frames.take_all::<CameraFrameMsg>(ros::CAMERA_FRAMES_TOPIC, &malformed);
        let mut work = if batch.is_empty() {
            Flow::Idle
        } else {
            Flow::Busy
        };
        // in stamp order, as they were captured, so no camera's queue overflows with
        // frames the others have too
        batch.sort_by_key(|m| (m.header.stamp.to_nanos(), m.camera));
        for msg in batch {
            let frame = match camera_frame_from_msg(&msg) {
                Ok(f) => f,
                Err(e) => {
                    refused += 1;
                    tracing::warn!("camera frame refused: {e}");
                    continue;
                }
            };
            match n.cameras.get(frame.camera) {
                Some(n) if *n == msg.header.frame_id => {}
                other => {
                    refused += 1;
                    tracing::warn!(
                        "camera frame from {:?} with rig index {} refused: the rig's camera {} is {:?}",
                        msg.header.frame_id,
                        frame.camera,
                        frame.camera,
                        other
                    );
                    continue;
                }
            }
            for ev in sync.push(frame) {
                if let SyncEvent::Set(set) = ev {
                    let skipped =
                        pending.push_within(set, MAX_LAG.as_nanos() as i64, |s| s.stamp_ns);
                    for old in skipped {
                        tracing::debug!(
                            "set at {} ns skipped: newer sets took its place while the preparation was busy",
                            old.stamp_ns
                        );
                    }
                }
            }
        }
        while let Ok(ev) = done_rx.try_recv() {
            handle(ev, &mut published);
            work = Flow::Busy;
        }
        if unheard.due(turn.now, || out.subscribers(&node)) {
            tracing::warn!(
                "{}",
                ros::unheard_message(ros::FRAME_SETS_TOPIC, ros::UNHEARD_GRACE.as_secs_f64(), &n.dds)
            );
        }
        if log.due(turn.now) {
            let lost: u64 = sync.counts().iter().map(|c| c.dropped()).sum();
            tracing::info!(
                "{published} frame sets published; {refused} frames refused, {lost} not synchronised, {} sets not prepared, {} skipped while busy (latest wins), {} malformed samples",
                sets_lost.get(),
                pending.replaced(),
                malformed.load(Ordering::Relaxed)
            );
            if let Some(c) = &remote_counts {
                tracing::info!(
                    "bridges: {} from {}, {} from the depth warp, {} unreadable replies",
                    c.remote.load(Ordering::Relaxed),
                    b.synth_service,
                    c.fallback.load(Ordering::Relaxed),
                    c.malformed.load(Ordering::Relaxed)
                );
            }
        }
        Ok::<_, anyhow::Error>(work)
    })?;
    // Stopping ends this node's stream: the set the sync still holds goes out if the
    // preparation can make it at once (the static scene is ready); the preparation gets
    // at most STOP_GRACE to finish, so that the node stops promptly in any phase.
    for ev in sync.finish() {
        if let SyncEvent::Set(set) = ev {
            pending.push(set);
        }
    }
    pending.close();
    let deadline = Instant::now() + STOP_GRACE;
    while Instant::now() < deadline && !worker.is_finished() {
        while let Ok(ev) = done_rx.try_recv() {
            handle(ev, &mut published);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    while let Ok(ev) = done_rx.try_recv() {
        handle(ev, &mut published);
    }
    if !worker.is_finished() {
        tracing::info!("a set in preparation is left unfinished: stopping");
    }
    match &remote_counts {
        Some(c) => tracing::info!(
            "bridge stopped: {published} frame sets published, {} skipped while busy; bridges: {} from {}, {} from the depth warp",
            pending.replaced(),
            c.remote.load(Ordering::Relaxed),
            b.synth_service,
            c.fallback.load(Ordering::Relaxed)
        ),
        None => tracing::info!(
            "bridge stopped: {published} frame sets published, {} skipped while busy",
            pending.replaced()
        ),
    }
    Ok(())
}

/// Synchronised sets waiting for the preparation at most, and the most their stamps may
/// lag behind the newest (older ones are skipped, counted): at 10 fps and ≤ 50 ms a set
/// (256×128) the queue is empty but for bursts; a slower preparation (1024×512, a remote
/// view model) stays within MAX_LAG of the cameras.
const PENDING_SETS: usize = 32;
const MAX_LAG: Duration = Duration::from_secs(2);

/// The node loop's idle sleep and its log period.
const IDLE: Duration = Duration::from_millis(5);
const LOG_EVERY: Duration = Duration::from_secs(5);

/// How long a stopping bridge node waits for the set in preparation.
const STOP_GRACE: Duration = Duration::from_millis(1000);

/// Publishes the prepared sets among `events` (stamping their publication time);
/// returns how many went out.
fn publish_sets(
    events: Vec<StageEvent>,
    cameras: &[String],
    out: &ros::shm::FramePublisher<FrameSetMsg>,
) -> u64 {
    let mut published = 0;
    for ev in events {
        let StageEvent::Set(mut set) = ev else {
            continue;
        };
        set.timing.bridge_published_ns = wall_ns();
        match frame_set_msg(&set, cameras) {
            Ok(m) => match out.publish(m) {
                Ok(()) => published += 1,
                Err(e) => tracing::warn!("frame set {} not published: {e}", set.index),
            },
            Err(e) => tracing::warn!("frame set {} not encoded: {e}", set.index),
        }
    }
    published
}

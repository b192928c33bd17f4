//! `stitch4d bridge` (also `stitch4d-bridge`): the bridge node.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::recon::{install_stop_signals, DdsArgs};
use crate::method::{MethodConfig, MethodKind, Profile};
use crate::msgs::stitch4d::{CameraFrame as CameraFrameMsg, FrameSet as FrameSetMsg};
use crate::nodes::bridge::{BridgeStage, BridgeStageConfig, StageEvent};
use crate::nodes::frame_msgs::{camera_frame_from_msg, frame_set_msg};
use crate::ros;
use crate::sync::SyncConfig;

/// The bridge node: synchronises the ingest nodes' frames (stitch4d/msg/CameraFrame on
/// /stitch4d/camera_frames) into frame sets with message_filters' ApproximateTime policy,
/// estimates each set's cross-location depth, synthesizes the bridge panoramas between
/// neighbouring cameras (MVBM), and publishes stitch4d/msg/FrameSet on
/// /stitch4d/frame_sets for `stitch4d recon`. A camera silent for --silence-timeout-ms
/// is named in a warning and the sets go on without it.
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
    /// Camera names in rig order (comma-separated; each ingest node's --name / --index).
    #[arg(long, value_delimiter = ',', required = true)]
    pub cameras: Vec<String>,
    /// Size preset of the method's settings (bridges per segment, offsets).
    #[arg(long, value_enum, default_value = "ci")]
    pub profile: Profile,
    /// Method: bridges are synthesized only for methods that train on them.
    #[arg(long, value_enum, default_value = "stitch4d")]
    pub method: MethodKind,
    /// Camera height above the ground (m), for the depth's ground prior.
    #[arg(long)]
    pub camera_height: Option<f64>,
    /// Largest spread of stamps within one set (ms).
    #[arg(long, default_value_t = 50.0)]
    pub max_interval_ms: f64,
    /// Smallest gap between two frames of one camera (ms; 0: unknown): lets a set go out
    /// without waiting for the next frame.
    #[arg(long, default_value_t = 0.0)]
    pub lower_bound_ms: f64,
    /// A camera this far behind the newest frame (ms) is taken out of the sets.
    #[arg(long, default_value_t = 2000.0)]
    pub silence_timeout_ms: f64,
    /// Where bridge panoramas come from: `warp` (the depth warp, here) or `remote` (the
    /// service --synth-service, with the depth warp as fallback).
    #[arg(long, value_enum, default_value = "warp")]
    pub synthesizer: SynthesizerKind,
    /// The SynthesizeView service asked by `--synthesizer remote`.
    #[arg(long, default_value = ros::synth_client::SYNTHESIZE_VIEW_SERVICE)]
    pub synth_service: String,
    /// Longest wait for one bridge from the service (s).
    #[arg(long, default_value_t = 30.0)]
    pub synth_timeout_s: f64,
    /// After a bridge timed out, how long the depth warp makes every bridge before the
    /// service is asked again (s).
    #[arg(long, default_value_t = 10.0)]
    pub synth_retry_s: f64,
    /// Stop after this many seconds (default: run until SIGINT/SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
    #[command(flatten)]
    pub dds: DdsArgs,
    #[command(flatten)]
    pub frames: ros::shm::FramesArgs,
}

/// Where a bridge node's bridge panoramas come from.
#[derive(
    clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum SynthesizerKind {
    /// The depth warp (`bridge::DepthWarpSynthesizer`) on this host.
    Warp,
    /// A `stitch4d/srv/SynthesizeView` service, with the depth warp as fallback.
    Remote,
}

fn seconds(what: &str, v: f64) -> anyhow::Result<Duration> {
    if v.is_finite() && v > 0.0 && v < 1e6 {
        Ok(Duration::from_secs_f64(v))
    } else {
        anyhow::bail!("--{what} must be a positive number of seconds, got {v}")
    }
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let method = MethodConfig::profile(a.profile);
    let ctx = ros::context(&a.dds.config())?;
    let mut node = ros::node(&ctx, "bridge")?;
    let mut remote_counts = None;
    let synth: Box<dyn crate::bridge::ViewSynthesizer> = match a.synthesizer {
        SynthesizerKind::Warp => Box::new(method.synthesizer()),
        SynthesizerKind::Remote => {
            let remote = ros::synth_client::RemoteSynthesizer::new(
                &ctx,
                &mut node,
                ros::synth_client::RemoteSettings {
                    service: a.synth_service.clone(),
                    timeout: seconds("synth-timeout-s", a.synth_timeout_s)?,
                    retry_after: seconds("synth-retry-s", a.synth_retry_s)?,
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
                    a.synth_service,
                    t.elapsed().as_secs_f64()
                );
            } else {
                tracing::warn!(
                    "no server of {} found yet; bridges fall back to the depth warp until it answers",
                    a.synth_service
                );
            }
            remote_counts = Some(remote.counts());
            Box::new(remote)
        }
    };
    let mut stage = BridgeStage::with(
        BridgeStageConfig {
            cameras: a.cameras.clone(),
            sync: SyncConfig {
                max_interval_ms: Some(a.max_interval_ms),
                inter_message_lower_bound_ms: a.lower_bound_ms,
                silence_timeout_ms: a.silence_timeout_ms,
                ..SyncConfig::default()
            },
            method,
            with_bridges: a.method.uses_bridges(),
            camera_height_m: a.camera_height,
        },
        Box::new(crate::method::StereoDepth::default()),
        synth,
    )?;
    let stop = Arc::new(AtomicBool::new(false));
    install_stop_signals(&stop);
    let frames = ros::shm::FrameSubscription::new::<CameraFrameMsg>(
        &mut node,
        &a.frames,
        ros::CAMERA_FRAMES_TOPIC,
        64,
    )?;
    let out = ros::shm::FramePublisher::<FrameSetMsg>::new(
        &mut node,
        &a.frames,
        ros::FRAME_SETS_TOPIC,
        16,
    )?;
    tracing::info!(
        "synchronising {:?} from {} → {}",
        a.cameras,
        ros::shm::describe(&a.frames, ros::CAMERA_FRAMES_TOPIC),
        ros::shm::describe(&a.frames, ros::FRAME_SETS_TOPIC)
    );
    let malformed = AtomicU64::new(0);
    let (mut published, mut refused, t0) = (0u64, 0u64, Instant::now());
    let mut last_log = Instant::now();
    while !stop.load(Ordering::Relaxed) && a.duration.is_none_or(|d| t0.elapsed().as_secs_f64() < d)
    {
        // Frames that waited while a set was prepared come in a burst, camera by camera;
        // handed to the policy in stamp order, as they were captured, so no camera's
        // queue overflows with frames the others have too.
        let mut batch = frames.take_all::<CameraFrameMsg>(ros::CAMERA_FRAMES_TOPIC, &malformed);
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
            match a.cameras.get(frame.camera) {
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
            let events = stage.push(frame);
            published += publish_sets(events, &stage, &a.cameras, &out);
        }
        if last_log.elapsed() >= Duration::from_secs(5) {
            last_log = Instant::now();
            let lost: u64 = stage.counts().iter().map(|c| c.dropped()).sum();
            tracing::info!(
                "{published} frame sets published; {refused} frames refused, {lost} not synchronised, {} sets not prepared, {} malformed samples",
                stage.sets_lost(),
                malformed.load(Ordering::Relaxed)
            );
            if let Some(c) = &remote_counts {
                tracing::info!(
                    "bridges: {} from {}, {} from the depth warp, {} unreadable replies",
                    c.remote.load(Ordering::Relaxed),
                    a.synth_service,
                    c.fallback.load(Ordering::Relaxed),
                    c.malformed.load(Ordering::Relaxed)
                );
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    // stopping ends this node's stream: the set the sync still holds goes out now
    let events = stage.finish();
    published += publish_sets(events, &stage, &a.cameras, &out);
    match &remote_counts {
        Some(c) => tracing::info!(
            "bridge stopped: {published} frame sets published; bridges: {} from {}, {} from the depth warp",
            c.remote.load(Ordering::Relaxed),
            a.synth_service,
            c.fallback.load(Ordering::Relaxed)
        ),
        None => tracing::info!("bridge stopped: {published} frame sets published"),
    }
    Ok(())
}

/// Publishes the prepared sets among `events`; returns how many went out.
fn publish_sets(
    events: Vec<StageEvent>,
    stage: &BridgeStage,
    cameras: &[String],
    out: &ros::shm::FramePublisher<FrameSetMsg>,
) -> u64 {
    let mut published = 0;
    for ev in events {
        let StageEvent::Set(set) = ev else { continue };
        let plan = stage.plan().map_or(&[][..], |p| &p.bridges);
        match frame_set_msg(&set, cameras, plan) {
            Ok(m) => match out.publish(m) {
                Ok(()) => published += 1,
                Err(e) => tracing::warn!("frame set {} not published: {e}", set.index),
            },
            Err(e) => tracing::warn!("frame set {} not encoded: {e}", set.index),
        }
    }
    published
}

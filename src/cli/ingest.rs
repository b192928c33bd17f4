//! `stitch4d ingest` (also `stitch4d-ingest`): one camera's ingest node.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context as _;

use crate::geometry::Pose;
use crate::msgs::geometry_msgs::PoseStamped;
use crate::msgs::sensor_msgs::{CompressedImage, Image};
use crate::msgs::stitch4d::CameraFrame as CameraFrameMsg;
use crate::msgs::tf2_msgs::TFMessage;
use crate::nodes::frame_msgs::camera_frame_msg;
use crate::nodes::ingest::{CameraIngest, IngestConfig, IngestedFrame, PoseWait};
use crate::nodes::runtime::{Every, Flow, Runtime};
use crate::ros;
use crate::settings::{pose_of, IngestNodeSettings};
use crate::tf::StaticTree;

/// One camera's ingest node: subscribes to the camera's image stream (best effort, as
/// camera drivers publish), validates each panorama (equirectangular 2:1, fixed size,
/// finite, stamps increasing, a finite unit-quaternion pose), masks dynamic objects
/// causally (temporal mode over the newest 9 frames), and publishes
/// stitch4d/msg/CameraFrame on /stitch4d/camera_frames (reliable) for `stitch4d bridge`.
/// A refused frame is logged with the reason and counted; the node goes on.
///
/// The pose comes from --pose-topic (geometry_msgs/msg/PoseStamped, the newest one
/// received is used; its frame_id is not transformed), else from --tf-frame (the chain of
/// /tf_static transforms from --world-frame to that frame), else from --pose (fixed).
///
///   stitch4d ingest --name cam0 --index 0 --image-topic /cam0/image_raw \
///     --pose-topic /cam0/pose
///   stitch4d ingest --name cam1 --index 1 --image-topic /cam1/image/compressed \
///     --compressed --pose 10,0,2.5,0,0,0,1
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// Settings file (YAML with the keys of the flags below, nested as `camera:`, `dds:`,
    /// `frames:`; `stitch4d launch` writes one per node); flags given as well win.
    #[arg(long, value_name = "FILE")]
    pub config: Option<std::path::PathBuf>,
    #[command(flatten)]
    pub node: IngestNodeSettings,
}

/// A received image of either kind.
enum Frame {
    Raw(Image),
    Compressed(CompressedImage),
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let n = a.node;
    let index = n.validate()?;
    let fixed_pose = n
        .camera
        .pose
        .as_ref()
        .map(pose_of)
        .transpose()
        .map_err(anyhow::Error::msg)?;
    let a = &n.camera;
    let ctx = ros::context(&n.dds)?;
    let mut node = ros::node(&ctx, &format!("ingest_{}", a.name))
        .with_context(|| format!("camera name {:?} must be a valid ROS name", a.name))?;
    let rt = Runtime::new(IDLE, n.duration).with_signals();
    let cam_qos = ros::best_effort_qos(8);
    let images = if a.compressed {
        ros::subscription::<CompressedImage>(&mut node, &a.image_topic, &cam_qos)?
    } else {
        ros::subscription::<Image>(&mut node, &a.image_topic, &cam_qos)?
    };
    let poses = match &a.pose_topic {
        Some(t) => Some(ros::subscription::<PoseStamped>(
            &mut node,
            t,
            &ros::reliable_qos(4),
        )?),
        None => None,
    };
    let tf_sub = match &a.tf_frame {
        Some(_) => Some(ros::subscription::<TFMessage>(
            &mut node,
            "/tf_static",
            &ros::reliable_qos(16).durability(ros2_client::qos::Durability::TransientLocal),
        )?),
        None => None,
    };
    let mut tree = StaticTree::default();
    let out = ros::shm::FramePublisher::<CameraFrameMsg>::new(
        &mut node,
        &n.frames,
        ros::CAMERA_FRAMES_TOPIC,
        16,
    )?;
    let mut ingest = CameraIngest::new(IngestConfig {
        name: a.name.clone(),
        index,
        fixed_pose,
        masks: None,
        mask_max_width: a.mask_max_width,
        max_stamp_jump_s: a.max_stamp_jump_s,
    });
    tracing::info!(
        "camera {} (rig index {}): {} → {}",
        a.name,
        index,
        a.image_topic,
        ros::shm::describe(&n.frames, ros::CAMERA_FRAMES_TOPIC)
    );
    let malformed = AtomicU64::new(0);
    let mut published = 0u64;
    let mut log = Every::after(LOG_EVERY, Instant::now());
    let mut unheard = ros::Unheard::new(Instant::now());
    let mut image_gaps = ros::Gaps::default();
    let mut lost_by_transport = 0u64;
    let mut pose: Option<Pose> = None;
    let mut topic_pose = false;
    let mut waiting: PoseWait<Frame> = PoseWait::default();
    let publish = |frames: Vec<IngestedFrame>, published: &mut u64| {
        for f in frames {
            match camera_frame_msg(&f, &a.name) {
                Ok(m) => match out.publish(m) {
                    Ok(()) => *published += 1,
                    Err(e) => tracing::warn!("frame at {} ns not published: {e}", f.stamp_ns),
                },
                Err(e) => tracing::warn!("frame at {} ns not encoded: {e}", f.stamp_ns),
            }
        }
    };
    rt.run(|turn| {
        if unheard.due(turn.now, || out.subscribers(&node)) {
            tracing::warn!(
                "{}",
                ros::unheard_message(
                    ros::CAMERA_FRAMES_TOPIC,
                    ros::UNHEARD_GRACE.as_secs_f64(),
                    &n.dds
                )
            );
        }
        if let Some(sub) = &poses {
            for p in ros::take_all::<PoseStamped>(sub, "pose topic", &malformed) {
                let checked =
                    crate::nodes::ingest::check_pose_frame(&p.header.frame_id, &n.world_frame)
                        .and_then(|()| p.pose.to_pose().map_err(|e| e.to_string()));
                match checked {
                    Ok(q) => {
                        pose = Some(q);
                        topic_pose = true;
                    }
                    Err(e) => tracing::warn!("camera {}: pose refused: {e}", a.name),
                }
            }
        }
        if let (Some(sub), Some(frame)) = (&tf_sub, &a.tf_frame) {
            let msgs = ros::take_all::<TFMessage>(sub, "/tf_static", &malformed);
            for m in &msgs {
                for r in tree.insert(m) {
                    tracing::warn!("camera {}: /tf_static {r}", a.name);
                }
            }
            // a pose topic, once heard, wins over the static tree
            if !msgs.is_empty() && !topic_pose {
                match tree.lookup(&n.world_frame, frame) {
                    Ok(p) => {
                        if pose.is_none() {
                            tracing::info!(
                                "camera {}: pose from /tf_static frame {frame:?}",
                                a.name
                            );
                        }
                        pose = Some(p);
                    }
                    Err(e) => tracing::debug!("camera {}: {e}", a.name),
                }
            }
        }
        // frames the transport dropped before this node read them (a camera faster than
        // ingest: the best-effort reader's history overflows) are counted, not lost silently
        let (mut incoming, lost): (Vec<Frame>, u64) = if a.compressed {
            let (m, lost) = ros::take_all_counting_gaps::<CompressedImage>(
                &images,
                &a.image_topic,
                &malformed,
                &mut image_gaps,
            );
            (m.into_iter().map(Frame::Compressed).collect(), lost)
        } else {
            let (m, lost) =
                ros::take_all_counting_gaps::<Image>(&images, &a.image_topic, &malformed, &mut image_gaps);
            (m.into_iter().map(Frame::Raw).collect(), lost)
        };
        lost_by_transport += lost;
        let work = if incoming.is_empty() {
            Flow::Idle
        } else {
            Flow::Busy
        };
        // frames before the first pose wait for it (the pose-wait rule, `PoseWait`)
        if pose.is_none() && fixed_pose.is_none() {
            for f in incoming {
                if waiting.hold(f).is_some() {
                    tracing::warn!(
                        "camera {}: no pose yet; the oldest waiting frame is dropped",
                        a.name
                    );
                }
            }
            return Ok::<_, anyhow::Error>(work);
        }
        if !waiting.is_empty() {
            let mut all: Vec<Frame> = waiting.release().collect();
            all.append(&mut incoming);
            incoming = all;
        }
        let results: Vec<_> = incoming
            .into_iter()
            .map(|f| match f {
                Frame::Raw(m) => ingest
                    .check_frame_id(&m.header.frame_id)
                    .and_then(|()| ingest.stamp_of(&m.header.stamp))
                    .and_then(|t| ingest.push_image(t, &m, pose)),
                Frame::Compressed(m) => ingest
                    .check_frame_id(&m.header.frame_id)
                    .and_then(|()| ingest.stamp_of(&m.header.stamp))
                    .and_then(|t| ingest.push_compressed(t, &m, pose)),
            })
            .collect();
        for r in results {
            match r {
                Ok(frames) => publish(frames, &mut published),
                Err(e) => tracing::warn!("{e}"),
            }
        }
        if log.due(turn.now) {
            tracing::info!(
                "camera {}: {published} frames published, {} refused, {} malformed samples, {lost_by_transport} lost by the transport",
                a.name,
                ingest.refused(),
                malformed.load(Ordering::Relaxed)
            );
        }
        Ok(work)
    })?;
    tracing::info!(
        "camera {} stopped: {published} frames published, {} refused, {} malformed samples, {} dropped waiting for a pose, {lost_by_transport} lost by the transport",
        a.name,
        ingest.refused(),
        malformed.load(Ordering::Relaxed),
        waiting.dropped()
    );
    Ok(())
}

/// How long the loop sleeps after a turn without frames, and how often it logs.
const IDLE: Duration = Duration::from_millis(5);
const LOG_EVERY: Duration = Duration::from_secs(5);

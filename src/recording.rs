//! Owns reading recordings of real cameras: a bag made with `ros2 bag record` from camera
//! drivers (standard types only, no `/scene/info`, no ground truth), described by a launch
//! config's camera list (each camera's image topic and its pose source: a PoseStamped
//! topic, a `/tf_static` frame, or a fixed pose) — its sections as the nodes' own
//! settings types ([`RecordingRig`]; `cli::bag` reads the launch config file). [`import`] turns it into a scene bag
//! (training topics only) so `train`, `eval`, `inspect` and `replay` read it through the
//! one training reader.
//!
//! The frames go through what the live suite does with them: the ingest node's checks
//! (`ingest::FrameCheck`: 2:1 panorama, increasing stamps, finite unit-quaternion pose;
//! the stream's size adopted only once 3 frames in a row agree, `ingest::SizeGate`, so an
//! odd first frame cannot fix it), the pose rule of the ingest node (the newest pose
//! *received* before the image, in the bag's receive order; frames before a camera's first
//! pose wait for it, `nodes::ingest::PoseWait`), and the bridge node's ApproximateTime sync
//! (`sync::CameraSync`, settings from the config's `bridge` section). Each frame set is
//! written at its sync stamp (the mean of its members'), so the scene bag's sets share one
//! stamp as the training reader needs.
//!
//! Nothing is lost silently: every message not used is counted per camera by reason in
//! the [`ImportReport`] (refused by the checks, dropped waiting for a pose, not matched by
//! the sync, in a set that lacked a camera), and the first few of each are logged with
//! topic, index and stamp.
//!
//! Memory: the bag is streamed; frames are written to a temporary bag as sets complete
//! and copied behind the `/scene/info` (whose frame count and rate are known only at the
//! end) in a second streaming pass, so memory is a few frames per camera whatever the
//! recording's length.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::bag::scene_bag::{camera_name, SceneBagWriter};
use crate::bag::{BagError, BagReader, BagWriter, RawMessage, WriterOptions};
use crate::geometry::Pose;
use crate::img::ImageF32;
use crate::ingest::{FrameCheck, GateStep, SizeGate, CONFIRM_FRAMES};
use crate::msgs::convert::{compressed_to_rgb, image_to_rgb, rgb8_image};
use crate::msgs::geometry_msgs::PoseStamped;
use crate::msgs::sensor_msgs::{CompressedImage, Image};
use crate::msgs::std_msgs::Header;
use crate::msgs::stitch4d::SceneInfo;
use crate::msgs::tf2_msgs::TFMessage;
use crate::msgs::RosMessage;
use crate::nodes::ingest::PoseWait;
use crate::settings::{BridgeSettings, CameraSettings};
use crate::sync::{CameraEvent, CameraSync, SyncConfig};
use crate::tf::StaticTree;

/// Refusals of one kind logged per camera; the rest are only counted.
const LOGGED_PER_KIND: u64 = 3;

/// What an import did with each camera's messages.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct CameraImport {
    pub name: String,
    pub image_topic: String,
    /// Where the poses came from (`topic /x`, `tf_static frame f`, `fixed`).
    pub pose_source: String,
    pub images: u64,
    pub poses: u64,
    /// Images that did not decode (encoding, sizes).
    pub undecodable: u64,
    /// Images refused by the frame checks (size, aspect, stamps, pose).
    pub refused: u64,
    /// Images dropped while waiting for the camera's first pose.
    pub dropped_waiting_for_pose: u64,
    /// Images the sync did not put in any set (by reason).
    pub not_synchronised: BTreeMap<String, u64>,
    /// Images in sets that lacked another camera (not written).
    pub in_incomplete_sets: u64,
    /// Images still in the sync's queue when the recording ended.
    pub held_at_end: u64,
    /// Images written to the scene bag.
    pub written: u64,
}

/// The outcome of [`import`].
#[derive(Clone, Debug, Serialize)]
pub struct ImportReport {
    pub recording: String,
    pub scene_bag: String,
    pub sets: usize,
    pub incomplete_sets: usize,
    pub width: usize,
    pub height: usize,
    /// Frame rate of the sets (Hz), from the median gap between set stamps.
    pub fps: f64,
    /// Largest spread of stamps within a written set (ms).
    pub max_spread_ms: f64,
    pub cameras: Vec<CameraImport>,
    /// Reader warnings (a truncated recording, …).
    pub warnings: Vec<String>,
}

impl ImportReport {
    /// Messages of the recording's camera topics that did not reach the scene bag.
    pub fn lost(&self) -> u64 {
        self.cameras
            .iter()
            .map(|c| {
                c.undecodable
                    + c.refused
                    + c.dropped_waiting_for_pose
                    + c.not_synchronised.values().sum::<u64>()
                    + c.in_incomplete_sets
                    + c.held_at_end
            })
            .sum()
    }

    /// A table for terminals.
    pub fn to_table(&self) -> String {
        let mut s = format!(
            "{} → {}\n{} frame sets of {}x{} at {:.2} Hz (largest stamp spread in a set {:.1} ms), {} incomplete sets skipped\n",
            self.recording,
            self.scene_bag,
            self.sets,
            self.width,
            self.height,
            self.fps,
            self.max_spread_ms,
            self.incomplete_sets
        );
        s.push_str(&format!(
            "{:<10} {:>7} {:>7} {:>8} {:>8} {:>8} {:>8} {:>8}  pose source\n",
            "camera", "images", "written", "bad", "refused", "no pose", "unsync", "partial"
        ));
        for c in &self.cameras {
            s.push_str(&format!(
                "{:<10} {:>7} {:>7} {:>8} {:>8} {:>8} {:>8} {:>8}  {}\n",
                c.name,
                c.images,
                c.written,
                c.undecodable,
                c.refused,
                c.dropped_waiting_for_pose,
                c.not_synchronised.values().sum::<u64>() + c.held_at_end,
                c.in_incomplete_sets,
                c.pose_source
            ));
        }
        for w in &self.warnings {
            s.push_str(&format!("warning: {w}\n"));
        }
        s
    }
}

/// Why a recording cannot be imported.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    #[error("{0}")]
    Bag(#[from] BagError),
    #[error("recording {path}: {detail}")]
    Recording { path: String, detail: String },
}

/// How a camera's pose is found.
enum PoseSource {
    Topic(String),
    Tf(String),
    Fixed,
}

/// One camera's state during the import.
struct Cam {
    source: PoseSource,
    check: FrameCheck,
    /// The newest pose received (topic or tf), if any.
    pose: Option<Pose>,
    /// Frames before the first pose (the ingest node's rule).
    waiting: PoseWait<(i64, ImageF32, u64)>,
    /// Frames whose size is not confirmed yet (the ingest node's rule, `ingest::SizeGate`):
    /// (panorama, message index, pose).
    gate: SizeGate<(ImageF32, u64, Option<Pose>)>,
    report: CameraImport,
    logged: BTreeMap<&'static str, u64>,
}

impl Cam {
    fn log(&mut self, kind: &'static str, msg: String) {
        let n = self.logged.entry(kind).or_insert(0);
        *n += 1;
        if *n <= LOGGED_PER_KIND {
            tracing::warn!("{msg}");
        } else if *n == LOGGED_PER_KIND + 1 {
            tracing::warn!(
                "camera {}: further \"{kind}\" refusals are only counted",
                self.report.name
            );
        }
    }
}

/// A synchronised camera frame.
struct Synced {
    rgb: ImageF32,
    pose: Pose,
}

/// Frame topics of the temporary bag (one per camera).
fn tmp_topic(cam: usize) -> String {
    format!("/import/cam{cam}/image")
}
fn tmp_pose_topic(cam: usize) -> String {
    format!("/import/cam{cam}/pose")
}

/// What an import reads of a rig's description: its cameras (image topic, pose source),
/// the world frame their `/tf_static` poses are given in, and the bridge settings' sync
/// and camera height — a launch config's `cameras`, `world_frame` and `bridge` sections.
#[derive(Clone, Copy, Debug)]
pub struct RecordingRig<'a> {
    pub cameras: &'a [CameraSettings],
    pub world_frame: &'a str,
    pub bridge: &'a BridgeSettings,
}

impl RecordingRig<'_> {
    /// What the nodes would refuse of these sections, named by their config path.
    pub fn validate(&self) -> Result<(), String> {
        crate::settings::validate_cameras(self.cameras)?;
        if self.world_frame.is_empty() {
            return Err("world_frame: empty".into());
        }
        self.bridge.validate("bridge.").map_err(|e| e.to_string())
    }
}

/// Imports `recording` (an MCAP file or a rosbag2 directory) with the cameras of `cfg`
/// into the scene bag `out` (`.mcap`: one file; otherwise a rosbag2 directory).
pub fn import(
    recording: &Path,
    cfg: &RecordingRig<'_>,
    out: &Path,
) -> Result<ImportReport, ImportError> {
    let rec = recording.display().to_string();
    let fail = |detail: String| ImportError::Recording {
        path: rec.clone(),
        detail,
    };
    cfg.validate()
        .map_err(|e| fail(format!("camera config: {e}")))?;
    // Every configured topic must exist in the recording: name what it has instead.
    let info = crate::bag::info(recording)?;
    let has = |t: &str| info.topics.iter().any(|x| x.name == t && x.count > 0);
    let listing = || {
        info.topics
            .iter()
            .map(|t| format!("{} ({}, {})", t.name, t.type_name, t.count))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut cams = Vec::with_capacity(cfg.cameras.len());
    let mut wanted: Vec<String> = Vec::new();
    for c in cfg.cameras {
        if !has(&c.image_topic) {
            return Err(fail(format!(
                "camera {}: no messages on {}; the recording has: {}",
                c.name,
                c.image_topic,
                listing()
            )));
        }
        wanted.push(c.image_topic.clone());
        let fixed = c
            .pose
            .map(|p| Pose::try_from_parts([p[3], p[4], p[5], p[6]], [p[0], p[1], p[2]]))
            .transpose()
            .map_err(|e| fail(format!("camera {}: fixed pose: {e}", c.name)))?;
        let source = match (&c.pose_topic, &c.tf_frame) {
            (Some(t), _) if has(t) => {
                wanted.push(t.clone());
                PoseSource::Topic(t.clone())
            }
            (Some(t), _) if c.tf_frame.is_none() && fixed.is_none() => {
                return Err(fail(format!(
                    "camera {}: no messages on its pose topic {t}; the recording has: {}",
                    c.name,
                    listing()
                )))
            }
            (_, Some(f)) => {
                if !has("/tf_static") {
                    if fixed.is_none() {
                        return Err(fail(format!(
                            "camera {}: tf_frame {f:?} but the recording has no /tf_static",
                            c.name
                        )));
                    }
                    PoseSource::Fixed
                } else {
                    wanted.push("/tf_static".into());
                    PoseSource::Tf(f.clone())
                }
            }
            _ => PoseSource::Fixed,
        };
        let pose_source = match &source {
            PoseSource::Topic(t) => format!("topic {t}"),
            PoseSource::Tf(f) => format!("tf_static frame {f} in {}", cfg.world_frame),
            PoseSource::Fixed => "fixed (config)".into(),
        };
        cams.push(Cam {
            source,
            check: FrameCheck::new(fixed),
            pose: None,
            waiting: PoseWait::default(),
            gate: SizeGate::default(),
            report: CameraImport {
                name: c.name.clone(),
                image_topic: c.image_topic.clone(),
                pose_source,
                ..Default::default()
            },
            logged: BTreeMap::new(),
        });
    }
    let names: Vec<String> = cfg.cameras.iter().map(|c| c.name.clone()).collect();
    let sync_cfg = SyncConfig {
        max_interval_ms: Some(cfg.bridge.max_interval_ms),
        inter_message_lower_bound_ms: cfg.bridge.lower_bound_ms,
        silence_timeout_ms: cfg.bridge.silence_timeout_ms,
        ..SyncConfig::default()
    };
    let mut sync = CameraSync::<Synced>::new(names.clone(), sync_cfg)
        .map_err(|e| fail(format!("sync settings: {e}")))?;

    // pass 1: frames → sets → temporary bag
    let tmp_path = out.with_file_name(format!(
        ".{}.import.tmp.mcap",
        out.file_name()
            .map_or("scene".into(), |n| n.to_string_lossy())
    ));
    let mut tmp = BagWriter::create_with(&tmp_path, &WriterOptions::default())?;
    for c in 0..cams.len() {
        tmp.add_topic::<Image>(&tmp_topic(c), &crate::bag::Qos::DEFAULT)?;
        tmp.add_topic::<PoseStamped>(&tmp_pose_topic(c), &crate::bag::Qos::DEFAULT)?;
    }
    let topic_cam: BTreeMap<String, usize> = cfg
        .cameras
        .iter()
        .enumerate()
        .map(|(i, c)| (c.image_topic.clone(), i))
        .collect();
    let pose_cam: BTreeMap<String, Vec<usize>> = {
        let mut m: BTreeMap<String, Vec<usize>> = BTreeMap::new();
        for (i, c) in cams.iter().enumerate() {
            if let PoseSource::Topic(t) = &c.source {
                m.entry(t.clone()).or_default().push(i);
            }
        }
        m
    };
    let mut tree = StaticTree::default();
    let mut state = Pass {
        stamps: Vec::new(),
        first_poses: None,
        incomplete: 0,
        partial: vec![0; cams.len()],
        size: None,
        max_spread_ns: 0,
    };
    let mut reader = BagReader::open_filtered(recording, move |t| wanted.iter().any(|w| w == t))?;
    for m in reader.by_ref() {
        let m = m?;
        if &*m.topic == "/tf_static" {
            let tf: TFMessage = m.decode()?;
            for r in tree.insert(&tf) {
                tracing::warn!("/tf_static message {}: {r}", m.index);
            }
            for (c, cam) in cams.iter_mut().enumerate() {
                if let PoseSource::Tf(f) = &cam.source {
                    if let Ok(p) = tree.lookup(cfg.world_frame, f) {
                        cam.pose = Some(p);
                        cam.report.poses += 1;
                        flush_waiting(c, cam, &mut sync, &mut tmp, &mut state)?;
                    }
                }
            }
            continue;
        }
        if let Some(cs) = pose_cam.get(&*m.topic) {
            let ps: PoseStamped = decode_as(&m)?;
            for &c in cs {
                let cam = &mut cams[c];
                match ps.pose.to_pose() {
                    Ok(p) => {
                        cam.pose = Some(p);
                        cam.report.poses += 1;
                        flush_waiting(c, cam, &mut sync, &mut tmp, &mut state)?;
                    }
                    Err(e) => cam.log(
                        "bad pose",
                        format!("{} message {}: pose refused: {e}", m.topic, m.index),
                    ),
                }
            }
        }
        if let Some(&c) = topic_cam.get(&*m.topic) {
            let cam = &mut cams[c];
            cam.report.images += 1;
            let decoded = match &*m.type_name {
                Image::TYPE => m
                    .decode::<Image>()
                    .map_err(|e| e.to_string())
                    .and_then(|i| {
                        let stamp = i.header.stamp.to_nanos() as i64;
                        image_to_rgb(&i)
                            .map(|r| (stamp, r))
                            .map_err(|e| e.to_string())
                    }),
                CompressedImage::TYPE => m
                    .decode::<CompressedImage>()
                    .map_err(|e| e.to_string())
                    .and_then(|i| {
                        let stamp = i.header.stamp.to_nanos() as i64;
                        compressed_to_rgb(&i)
                            .map(|r| (stamp, r))
                            .map_err(|e| e.to_string())
                    }),
                other => {
                    return Err(fail(format!(
                        "camera {}: topic {} has type {other:?}; a camera topic must be \
                         sensor_msgs/msg/Image or sensor_msgs/msg/CompressedImage",
                        cam.report.name, m.topic
                    )))
                }
            };
            match decoded {
                Ok((stamp, rgb)) => {
                    if cam.waiting.hold((stamp, rgb, m.index)).is_some() {
                        cam.report.dropped_waiting_for_pose = cam.waiting.dropped();
                        let name = cam.report.name.clone();
                        cam.log(
                            "no pose yet",
                            format!(
                                "camera {name}: no pose yet; its oldest waiting frame is dropped"
                            ),
                        );
                    }
                    flush_waiting(c, cam, &mut sync, &mut tmp, &mut state)?;
                }
                Err(e) => {
                    cam.report.undecodable += 1;
                    cam.log(
                        "undecodable",
                        format!("{} message {}: {e}", m.topic, m.index),
                    );
                }
            }
        }
    }
    let warnings = reader.warnings().to_vec();
    // the recording has ended: the sync publishes the set it still holds instead of
    // waiting for a later frame that will never come
    for ev in sync.finish() {
        on_event(ev, &names, &mut tmp, &mut state)?;
    }
    for (c, cam) in cams.iter_mut().enumerate() {
        // frames of a size that the recording ended before confirming
        for (stamp, (_, index, _)) in cam.gate.release() {
            refuse(
                cam,
                stamp,
                index,
                &format!("the recording ended before {CONFIRM_FRAMES} frames in a row confirmed its size"),
            );
        }
        if !cam.waiting.is_empty() {
            let n = cam.waiting.give_up();
            cam.report.dropped_waiting_for_pose = cam.waiting.dropped();
            tracing::warn!(
                "camera {}: {n} frame(s) never got a pose ({})",
                cam.report.name,
                cam.report.pose_source
            );
        }
        let counts = &sync.counts()[c];
        let r = &mut cam.report;
        for (k, v) in [
            ("queue_full", counts.dropped_queue_full),
            ("no_match", counts.dropped_no_match),
            ("superseded", counts.dropped_superseded),
            ("duplicate", counts.dropped_duplicate),
            ("out_of_order", counts.dropped_out_of_order),
        ] {
            if v > 0 {
                r.not_synchronised.insert(k.into(), v);
            }
        }
        let used = counts.in_sets;
        let dropped = counts.dropped();
        r.held_at_end = counts.received.saturating_sub(used + dropped);
    }
    for (cam, &n) in cams.iter_mut().zip(&state.partial) {
        cam.report.in_incomplete_sets = n;
    }
    tmp.finish()?;
    let result = write_scene(&tmp_path, out, cfg, &names, &state, &mut cams);
    let _ = std::fs::remove_file(&tmp_path);
    let (info, scene_bag) = result?;
    Ok(ImportReport {
        recording: rec,
        scene_bag: scene_bag.display().to_string(),
        sets: info.frames as usize,
        incomplete_sets: state.incomplete,
        width: info.erp_width as usize,
        height: info.erp_height as usize,
        fps: info.fps,
        max_spread_ms: state.max_spread_ns as f64 * 1e-6,
        cameras: cams.into_iter().map(|c| c.report).collect(),
        warnings,
    })
}

/// What pass 1 leaves for pass 2.
struct Pass {
    /// Stamp of every written set.
    stamps: Vec<i64>,
    /// The poses of the first written set (the rig's, for `/scene/info`).
    first_poses: Option<Vec<Pose>>,
    incomplete: usize,
    /// Per camera: its frames in sets that lacked another camera.
    partial: Vec<u64>,
    size: Option<(usize, usize)>,
    max_spread_ns: i64,
}

/// Decodes `m` as `T`, refusing a message of another type by name.
fn decode_as<T: RosMessage>(m: &RawMessage) -> Result<T, ImportError> {
    if !m.type_name.is_empty() && &*m.type_name != T::TYPE {
        return Err(ImportError::Recording {
            path: m.topic.to_string(),
            detail: format!("type {:?}, expected {}", m.type_name, T::TYPE),
        });
    }
    Ok(m.decode()?)
}

/// Checks and synchronises camera `c`'s waiting frames once its pose is known.
fn flush_waiting(
    c: usize,
    cam: &mut Cam,
    sync: &mut CameraSync<Synced>,
    tmp: &mut BagWriter,
    state: &mut Pass,
) -> Result<(), ImportError> {
    if cam.pose.is_none() && cam.check.fixed_pose.is_none() {
        return Ok(());
    }
    let frames: Vec<_> = cam.waiting.release().collect();
    for (stamp, rgb, index) in frames {
        let (w, h) = (rgb.width, rgb.height);
        match cam.gate.step(&mut cam.check, w, h) {
            GateStep::Pass => admit(c, cam, sync, tmp, state, (stamp, rgb, index, cam.pose))?,
            GateStep::Hold { dropped } => {
                for s in dropped {
                    cam.report.refused += 1;
                    let msg = format!(
                        "{} frame at {s} ns refused: its size was not confirmed by the next frame ({w}x{h})",
                        cam.report.image_topic
                    );
                    cam.log("refused", msg);
                }
                let pose = cam.pose;
                cam.gate.hold(stamp, (rgb, index, pose));
            }
            GateStep::Refuse(e) => refuse(cam, stamp, index, &e),
            GateStep::Release { from } => {
                if let Some((fw, fh)) = from {
                    tracing::warn!(
                        "camera {}: its panoramas changed size from {fw}x{fh} to {w}x{h} ({CONFIRM_FRAMES} frames in a row); adopted, and resampled to the stream's size",
                        cam.report.name
                    );
                }
                let pose = cam.pose;
                let held = cam.gate.release();
                for (s, (rgb, i, p)) in held
                    .into_iter()
                    .chain(std::iter::once((stamp, (rgb, index, pose))))
                {
                    admit(c, cam, sync, tmp, state, (s, rgb, i, p))?;
                }
            }
        }
    }
    Ok(())
}

/// Counts and logs a refused frame.
fn refuse(cam: &mut Cam, stamp: i64, index: u64, why: &str) {
    cam.report.refused += 1;
    let msg = format!(
        "{} message {index} (stamp {stamp} ns): {why}",
        cam.report.image_topic
    );
    cam.log("refused", msg);
}

/// A frame of the stream's (confirmed) size: brought to the stream's output size (a
/// camera that changed resolution), checked, and synchronised.
fn admit(
    c: usize,
    cam: &mut Cam,
    sync: &mut CameraSync<Synced>,
    tmp: &mut BagWriter,
    state: &mut Pass,
    (stamp, rgb, index, pose): (i64, ImageF32, u64, Option<Pose>),
) -> Result<(), ImportError> {
    let rgb = match cam.check.stream_size() {
        Some((sw, sh)) if (rgb.width, rgb.height) != (sw, sh) => rgb.resample_box(sw, sh),
        _ => rgb,
    };
    let pose = match cam.check.accept(stamp, &rgb, pose) {
        Ok(p) => p,
        Err(e) => {
            refuse(cam, stamp, index, &e);
            return Ok(());
        }
    };
    let events = sync
        .add(c, stamp, Synced { rgb, pose })
        .map_err(|e| ImportError::Recording {
            path: cam.report.image_topic.clone(),
            detail: format!("sync: {e}"),
        })?;
    for ev in events {
        on_event(ev, sync.names(), tmp, state)?;
    }
    Ok(())
}

fn on_event(
    ev: CameraEvent<Synced>,
    names: &[String],
    tmp: &mut BagWriter,
    state: &mut Pass,
) -> Result<(), ImportError> {
    match ev {
        CameraEvent::Set(set) => {
            let spread = set.spread_ns();
            if set.members.iter().any(Option::is_none) {
                state.incomplete += 1;
                for (c, m) in set.members.iter().enumerate() {
                    if m.is_some() {
                        state.partial[c] += 1;
                    }
                }
                let lacking: Vec<&str> = set
                    .members
                    .iter()
                    .enumerate()
                    .filter(|(_, m)| m.is_none())
                    .map(|(i, _)| names[i].as_str())
                    .collect();
                tracing::warn!(
                    "frame set at {} ns lacks {}: not written",
                    set.stamp,
                    lacking.join(", ")
                );
                return Ok(());
            }
            let stamp = set.stamp.max(0) as u64;
            let first = state.first_poses.is_none();
            let mut poses = Vec::with_capacity(if first { set.members.len() } else { 0 });
            for (c, m) in set.members.into_iter().enumerate() {
                let Some((_, s)) = m else { continue };
                if let Some((w, h)) = state.size {
                    if (s.rgb.width, s.rgb.height) != (w, h) {
                        return Err(ImportError::Recording {
                            path: names[c].clone(),
                            detail: format!(
                                "camera {} streams {}x{} panoramas, another camera {w}x{h}: \
                                 every camera of a rig must have one size",
                                names[c], s.rgb.width, s.rgb.height
                            ),
                        });
                    }
                }
                state.size = Some((s.rgb.width, s.rgb.height));
                let img = rgb8_image(Header::new(stamp, camera_name(c)), &s.rgb).map_err(|e| {
                    ImportError::Recording {
                        path: names[c].clone(),
                        detail: e.to_string(),
                    }
                })?;
                tmp.write(&tmp_topic(c), stamp, &img)?;
                tmp.write(
                    &tmp_pose_topic(c),
                    stamp,
                    &PoseStamped {
                        header: Header::new(stamp, crate::bag::scene_bag::WORLD_FRAME),
                        pose: (&s.pose).into(),
                    },
                )?;
                if first {
                    poses.push(s.pose);
                }
            }
            state.max_spread_ns = state.max_spread_ns.max(spread);
            state.stamps.push(set.stamp);
            if first {
                state.first_poses = Some(poses);
            }
        }
        CameraEvent::Dropped {
            camera,
            stamp,
            reason,
            ..
        } => {
            tracing::debug!(
                "frame of {} at {stamp} ns not synchronised: {reason:?}",
                names[camera]
            );
        }
        CameraEvent::Silent { camera, .. } => {
            tracing::warn!("camera {} is silent; sets go on without it", names[camera]);
        }
        CameraEvent::Resumed { camera } => {
            tracing::info!("camera {} is back", names[camera]);
        }
    }
    Ok(())
}

/// Pass 2: `/scene/info` first, then the sets of the temporary bag.
fn write_scene(
    tmp_path: &Path,
    out: &Path,
    cfg: &RecordingRig<'_>,
    names: &[String],
    state: &Pass,
    cams: &mut [Cam],
) -> Result<(SceneInfo, PathBuf), ImportError> {
    let fail = |detail: String| ImportError::Recording {
        path: out.display().to_string(),
        detail,
    };
    let (Some((w, h)), Some(first_poses)) = (state.size, state.first_poses.as_ref()) else {
        let why: Vec<String> = cams
            .iter()
            .map(|c| {
                format!(
                    "{}: {} images, {} undecodable, {} refused, {} without pose",
                    c.report.name,
                    c.report.images,
                    c.report.undecodable,
                    c.report.refused,
                    c.report.dropped_waiting_for_pose
                )
            })
            .collect();
        return Err(fail(format!(
            "no complete frame set: {} ({} incomplete sets; check the cameras' stamps against bridge.max_interval_ms)",
            why.join("; "),
            state.incomplete
        )));
    };
    let mut gaps: Vec<i64> = state.stamps.windows(2).map(|s| s[1] - s[0]).collect();
    gaps.sort_unstable();
    let fps = match gaps.get(gaps.len() / 2) {
        Some(&g) if g > 0 => 1e9 / g as f64,
        _ => 1.0,
    };
    let spacing = first_poses
        .windows(2)
        .map(|p| p[0].translation.distance(p[1].translation))
        .fold(0.0, f64::max);
    let info = SceneInfo {
        area: "recording".into(),
        seed: 0,
        num_cameras: names.len() as u32,
        camera_names: names.to_vec(),
        spacing_m: spacing,
        camera_height_m: cfg.bridge.camera_height_m.unwrap_or(0.0),
        fps,
        frames: state.stamps.len() as u32,
        erp_width: w as u32,
        erp_height: h as u32,
        camera_poses: first_poses.iter().map(Into::into).collect(),
    };
    let mut scene = SceneBagWriter::create(out, &info)?;
    let reader = BagReader::open(tmp_path)?;
    // The temporary bag holds image, pose, image, pose, … per camera and set, in order.
    let mut image: Option<(usize, Image)> = None;
    for m in reader {
        let m = m?;
        let cam = |prefix: &str, suffix: &str| {
            m.topic
                .strip_prefix(prefix)
                .and_then(|r| r.strip_suffix(suffix))
                .and_then(|n| n.parse::<usize>().ok())
        };
        if let Some(c) = cam("/import/cam", "/image") {
            image = Some((c, m.decode()?));
        } else if let Some(c) = cam("/import/cam", "/pose") {
            let ps: PoseStamped = m.decode()?;
            let Some((ci, img)) = image.take().filter(|(ci, _)| *ci == c) else {
                return Err(fail(format!("temporary bag out of order at {}", m.topic)));
            };
            let pose = ps
                .pose
                .to_pose()
                .map_err(|e| fail(format!("camera {ci}: {e}")))?;
            scene.write_camera_image(ci, ps.header.stamp.to_nanos(), img, &pose)?;
            cams[ci].report.written += 1;
        }
    }
    let path = scene.finish()?;
    Ok((info, path))
}

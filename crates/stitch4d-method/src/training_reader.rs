//! The training side's reader of scene bags: [`TrainingReader`] streams [`FrameSet`]s,
//! reading only `/scene/info`, `/cam*` and `/tf_static` (the filter of
//! `bag::scene_bag::training_topic`, never ground truth). It is processing above the
//! storage layer: each camera's frames pass the ingest node's checks
//! (`ingest::FrameCheck`) and the cameras are grouped by the approximate-time policy
//! (`sync::CameraSync`), which is why it lives here and not in `stitch4d-bag`.

use crate::bag::scene_bag::{
    camera_name, check_scene_info, img_err, parse_cam, parse_cam_topic, pose_err, training_topic,
    CamTopic, MAX_BEFORE_INFO, SCENE_INFO_TOPIC, TF_STATIC_TOPIC,
};
use crate::bag::{BagError, BagReader, RawMessage};
use crate::geometry::Pose;
use crate::img::ImageF32;
use crate::ingest::FrameCheck;
use crate::msgs::convert::{compressed_to_rgb, image_to_rgb};
use crate::msgs::geometry_msgs::PoseStamped;
use crate::msgs::sensor_msgs::{CompressedImage, Image};
use crate::msgs::stitch4d::SceneInfo;
use crate::msgs::tf2_msgs::TFMessage;
use crate::sync::{CameraEvent, CameraSync, SyncConfig};
use std::collections::BTreeMap;
use std::path::Path;

/// One camera's data in a frame set.
#[derive(Clone, Debug)]
pub struct CameraFrame {
    pub camera: usize,
    /// ERP panorama, 3 channels in [0, 1].
    pub rgb: ImageF32,
    /// Camera body pose, camera-to-world (validated).
    pub pose: Pose,
}

/// All cameras at one stamp.
#[derive(Clone, Debug)]
pub struct FrameSet {
    pub stamp_ns: u64,
    /// 0-based index of this set in the bag.
    pub frame_index: usize,
    /// One entry per camera, sorted by camera index.
    pub cameras: Vec<CameraFrame>,
}

/// Frames of one camera held to put it in stamp order before synchronisation: a frame may
/// arrive up to this many frames of its camera late (rosbag2 logs in receive order).
pub const REORDER_WINDOW: usize = 3;

/// Examples of one kind of dropped message that are logged; the rest are only counted.
const LOGGED_PER_KIND: u64 = 3;

/// One camera's frame being assembled from its image and pose messages.
#[derive(Default)]
struct PendingFrame {
    /// The image and the index of its message on its topic.
    rgb: Option<(ImageF32, String, u64)>,
    pose: Option<Pose>,
}

/// A decoded training-topic message.
enum TrainMsg {
    Rgb(ImageF32),
    Pose(Pose),
}

/// Counts of messages not used, by reason, with the first few named (topic, index, stamp).
#[derive(Default)]
struct DropLog {
    kinds: BTreeMap<&'static str, (u64, Vec<String>)>,
}

impl DropLog {
    fn note(&mut self, kind: &'static str, detail: String) {
        self.note_n(kind, 1, detail);
    }

    /// `n` messages of one kind that share `detail` (logged once at most).
    fn note_n(&mut self, kind: &'static str, n: u64, detail: String) {
        let e = self.kinds.entry(kind).or_default();
        let logged = e.0 < LOGGED_PER_KIND;
        e.0 += n;
        if logged && n > 0 {
            tracing::warn!("{detail}");
            e.1.push(detail);
        }
    }

    /// One line per kind: the count and the first examples.
    fn summary(&self) -> Vec<String> {
        self.kinds
            .iter()
            .map(|(kind, (n, ex))| {
                format!("{n} message(s) not used: {kind} (first: {})", ex.join("; "))
            })
            .collect()
    }
}

/// Streams [`FrameSet`]s of a scene bag; reads only `/scene/info`, `/cam*` and
/// `/tf_static` (never ground truth).
///
/// Each camera's image and pose messages are paired by stamp, put in stamp order within
/// [`REORDER_WINDOW`] frames, checked ([`FrameCheck`]: the size `/scene/info` declares,
/// increasing stamps, finite pixels and poses) and synchronised across cameras by the
/// approximate-time policy ([`CameraSync`], default [`SyncConfig`]: cameras of one set
/// may be stamped up to 50 ms apart; a set's stamp is its members' mean). Nothing is lost
/// silently: a message that is not used (a duplicate, an image without a pose, a frame the
/// sync could not match, a set missing a camera) is counted with its reason and named in
/// [`warnings`](Self::warnings) (so a bag whose stamps are all equal yields one set and
/// says why); a frame out of order by more than the window, a bad image or pose, or more sets than `/scene/info` declares is an error
/// naming topic, message index and stamp.
pub struct TrainingReader {
    reader: BagReader,
    info: SceneInfo,
    /// tf_static poses per camera (fallback when a camera has no `/cam{i}/pose`).
    static_poses: Vec<Option<Pose>>,
    /// Whether camera i has had a `/cam{i}/pose` message (then every frame needs one).
    pose_topic: Vec<bool>,
    /// Per camera: frames by stamp not yet handed to the sync (≤ `REORDER_WINDOW + 1`).
    pending: Vec<BTreeMap<u64, PendingFrame>>,
    /// Per camera: the newest stamp handed to the sync.
    released: Vec<Option<u64>>,
    checks: Vec<FrameCheck>,
    sync: CameraSync<CameraFrame>,
    ready: std::collections::VecDeque<FrameSet>,
    frame_index: usize,
    failed: bool,
    /// Set once the underlying reader has no more messages (and the sync is finished).
    exhausted: bool,
    drops: DropLog,
    own_warnings: Vec<String>,
}

impl TrainingReader {
    /// Opens the bag and reads up to `/scene/info` (which must come before any frame).
    pub fn open(path: impl AsRef<Path>) -> Result<Self, BagError> {
        let mut reader = BagReader::open_filtered(path, training_topic)?;
        let mut info = None;
        let mut early = Vec::new();
        for m in reader.by_ref() {
            let m = m?;
            if &*m.topic == SCENE_INFO_TOPIC {
                let i = m.decode::<SceneInfo>()?;
                check_scene_info(&i).map_err(|e| {
                    BagError::Layout(format!("{SCENE_INFO_TOPIC} message {}: {e}", m.index))
                })?;
                info = Some(i);
                break;
            }
            // Scene info must lead the bag; do not buffer a whole bag looking for it.
            if early.len() >= MAX_BEFORE_INFO {
                break;
            }
            early.push(m);
        }
        let info = info.ok_or_else(|| {
            BagError::Layout(format!(
                "bag has no {SCENE_INFO_TOPIC} message (not a scene bag)"
            ))
        })?;
        let n = info.num_cameras as usize;
        let names: Vec<String> = (0..n).map(camera_name).collect();
        let sync = CameraSync::new(names, SyncConfig::default())
            .map_err(|e| BagError::Layout(format!("frame-set sync: {e}")))?;
        let size = (info.erp_width as usize, info.erp_height as usize);
        let mut tr = Self {
            reader,
            static_poses: vec![None; n],
            pose_topic: vec![false; n],
            pending: (0..n).map(|_| BTreeMap::new()).collect(),
            released: vec![None; n],
            checks: (0..n)
                .map(|_| FrameCheck::new(None).declared_size(size.0, size.1, SCENE_INFO_TOPIC))
                .collect(),
            sync,
            ready: Default::default(),
            frame_index: 0,
            failed: false,
            exhausted: false,
            drops: DropLog::default(),
            own_warnings: Vec::new(),
            info,
        };
        for m in early {
            tr.accept(&m)?;
        }
        Ok(tr)
    }

    pub fn info(&self) -> &SceneInfo {
        &self.info
    }

    /// Reader warnings (truncation, damage), then one line per kind of message not used
    /// (count and first examples), then the reader's own (a short bag, silent cameras).
    pub fn warnings(&self) -> Vec<String> {
        let mut w = self.reader.warnings().to_vec();
        w.extend(self.drops.summary());
        w.extend(self.own_warnings.iter().cloned());
        w
    }

    /// Peak bytes the underlying reader buffered.
    pub fn buffered_high_water(&self) -> usize {
        self.reader.buffered_high_water()
    }

    fn cam_checked(&self, m: &RawMessage, cam: usize) -> Result<usize, BagError> {
        if cam >= self.info.num_cameras as usize {
            return Err(BagError::Layout(format!(
                "topic {} message {}: camera {cam} but the scene has {} cameras",
                m.topic, m.index, self.info.num_cameras
            )));
        }
        Ok(cam)
    }

    /// Decodes one message into its camera's pending frames (or `static_poses`).
    fn accept(&mut self, m: &RawMessage) -> Result<(), BagError> {
        if &*m.topic == TF_STATIC_TOPIC {
            let tf: TFMessage = m.decode()?;
            for t in &tf.transforms {
                if let Some(cam) = parse_cam(&t.child_frame_id) {
                    let cam = self.cam_checked(m, cam)?;
                    self.static_poses[cam] = Some(t.transform.to_pose().map_err(pose_err(m))?);
                }
            }
            return Ok(());
        }
        let Some(ct) = parse_cam_topic(&m.topic) else {
            return Ok(()); // a second /scene/info: ignored
        };
        let (cam, stamp, msg) = match ct {
            CamTopic::Image(c) => {
                let cam = self.cam_checked(m, c)?;
                let i: Image = m.decode()?;
                let rgb = image_to_rgb(&i).map_err(img_err(m))?;
                (cam, i.header.stamp.to_nanos(), TrainMsg::Rgb(rgb))
            }
            CamTopic::Compressed(c) => {
                let cam = self.cam_checked(m, c)?;
                let ci: CompressedImage = m.decode()?;
                let rgb = compressed_to_rgb(&ci).map_err(img_err(m))?;
                (cam, ci.header.stamp.to_nanos(), TrainMsg::Rgb(rgb))
            }
            CamTopic::Pose(c) => {
                let cam = self.cam_checked(m, c)?;
                let ps: PoseStamped = m.decode()?;
                let pose = ps.pose.to_pose().map_err(pose_err(m))?;
                (cam, ps.header.stamp.to_nanos(), TrainMsg::Pose(pose))
            }
        };
        let at = || format!("topic {} message {} (stamp {stamp} ns)", m.topic, m.index);
        if let Some(last) = self.released[cam] {
            if stamp == last {
                self.drops.note(
                    "duplicate stamp",
                    format!("{}: its camera already had a frame at this stamp", at()),
                );
                return Ok(());
            }
            if stamp < last {
                return Err(BagError::Layout(format!(
                    "{}: out of order: camera {} already had frames up to stamp {last} ns; a \
                     frame may be at most {REORDER_WINDOW} frames late",
                    at(),
                    camera_name(cam)
                )));
            }
        }
        let frame = self.pending[cam].entry(stamp).or_default();
        match msg {
            TrainMsg::Rgb(rgb) => {
                if frame.rgb.is_some() {
                    self.drops.note(
                        "duplicate stamp",
                        format!(
                            "{}: a second image of its camera at this stamp (the first is kept)",
                            at()
                        ),
                    );
                } else {
                    frame.rgb = Some((rgb, m.topic.to_string(), m.index));
                }
            }
            TrainMsg::Pose(p) => {
                self.pose_topic[cam] = true;
                if frame.pose.is_some() {
                    self.drops.note(
                        "duplicate stamp",
                        format!(
                            "{}: a second pose of its camera at this stamp (the first is kept)",
                            at()
                        ),
                    );
                } else {
                    frame.pose = Some(p);
                }
            }
        }
        while self.pending[cam].len() > REORDER_WINDOW {
            self.release_oldest(cam, false)?;
        }
        Ok(())
    }

    /// Hands camera `cam`'s oldest pending frame to the checks and the sync. At the end of
    /// the bag (`at_end`) a frame whose pose never came is dropped and counted (a cut
    /// bag); before, a camera with no pose source at all is an error.
    fn release_oldest(&mut self, cam: usize, at_end: bool) -> Result<(), BagError> {
        let Some((stamp, frame)) = self.pending[cam].pop_first() else {
            return Ok(());
        };
        self.released[cam] = Some(stamp);
        let Some((rgb, topic, index)) = frame.rgb else {
            self.drops.note(
                "pose without image",
                format!(
                    "{} pose at stamp {stamp} ns: no image of that camera at that stamp",
                    camera_name(cam)
                ),
            );
            return Ok(());
        };
        let at = format!("topic {topic} message {index} (stamp {stamp} ns)");
        let pose = match frame.pose {
            Some(p) => p,
            None if !self.pose_topic[cam] => match self.static_poses[cam] {
                Some(p) => p,
                None if at_end => {
                    self.drops.note(
                        "image without pose",
                        format!("{at}: no pose of its camera before the bag ends"),
                    );
                    return Ok(());
                }
                None => {
                    return Err(BagError::Layout(format!(
                        "{at}: camera {} has neither a pose topic nor a /tf_static pose",
                        camera_name(cam)
                    )))
                }
            },
            None => {
                self.drops.note(
                    "image without pose",
                    format!("{at}: no pose of its camera at this stamp"),
                );
                return Ok(());
            }
        };
        let pose = self.checks[cam]
            .accept(stamp as i64, &rgb, Some(pose))
            .map_err(|e| BagError::Layout(format!("{at}: {e}")))?;
        let item = CameraFrame {
            camera: cam,
            rgb,
            pose,
        };
        let events = self
            .sync
            .add(cam, stamp as i64, item)
            .map_err(|e| BagError::Layout(format!("{at}: frame-set sync: {e}")))?;
        self.on_sync(events)
    }

    /// Turns sync events into frame sets and counted drops.
    fn on_sync(&mut self, events: Vec<CameraEvent<CameraFrame>>) -> Result<(), BagError> {
        for e in events {
            match e {
                CameraEvent::Set(set) => {
                    if set.members.iter().any(Option::is_none) {
                        let missing: Vec<String> = set
                            .members
                            .iter()
                            .enumerate()
                            .filter(|(_, m)| m.is_none())
                            .map(|(c, _)| camera_name(c))
                            .collect();
                        let n = set.members.iter().flatten().count() as u64;
                        self.drops.note_n(
                            "frame set missing a camera",
                            n,
                            format!(
                                "frame set at stamp {} ns has no frame of {}",
                                set.stamp,
                                missing.join(", ")
                            ),
                        );
                        continue;
                    }
                    if self.frame_index >= self.info.frames as usize {
                        return Err(BagError::Layout(format!(
                            "frame set at stamp {} ns is frame {}, but {SCENE_INFO_TOPIC} declares {} frames",
                            set.stamp,
                            self.frame_index + 1,
                            self.info.frames
                        )));
                    }
                    let cameras = set.members.into_iter().flatten().map(|(_, f)| f).collect();
                    self.ready.push_back(FrameSet {
                        stamp_ns: set.stamp.max(0) as u64,
                        frame_index: self.frame_index,
                        cameras,
                    });
                    self.frame_index += 1;
                }
                CameraEvent::Dropped {
                    camera,
                    stamp,
                    reason,
                    ..
                } => self.drops.note(
                    "not synchronised",
                    format!(
                        "{} frame at stamp {stamp} ns: {} (no frame set of every camera within {} ms)",
                        camera_name(camera),
                        reason.as_str(),
                        SyncConfig::default().max_interval_ms.unwrap_or(f64::INFINITY)
                    ),
                ),
                CameraEvent::Silent { camera, last_stamp } => self.own_warnings.push(format!(
                    "camera {} went silent after stamp {} ns; frame sets without it are not used",
                    camera_name(camera),
                    last_stamp.map_or("none".into(), |s| s.to_string())
                )),
                CameraEvent::Resumed { camera } => {
                    tracing::info!("camera {} sends again", camera_name(camera))
                }
            }
        }
        Ok(())
    }

    /// At the end of the bag: every pending frame to the sync, then the sync's last sets.
    fn finish(&mut self) -> Result<(), BagError> {
        for cam in 0..self.pending.len() {
            while !self.pending[cam].is_empty() {
                self.release_oldest(cam, true)?;
            }
        }
        let events = self.sync.finish();
        self.on_sync(events)?;
        let declared = self.info.frames as usize;
        if self.frame_index < declared {
            let w = format!(
                "{} of the {declared} frame sets {SCENE_INFO_TOPIC} declares were read",
                self.frame_index
            );
            tracing::warn!("{w}");
            self.own_warnings.push(w);
        }
        Ok(())
    }

    fn next_set(&mut self) -> Result<Option<FrameSet>, BagError> {
        loop {
            if let Some(s) = self.ready.pop_front() {
                return Ok(Some(s));
            }
            if self.exhausted {
                return Ok(None);
            }
            match self.reader.next() {
                Some(m) => self.accept(&m?)?,
                None => {
                    self.exhausted = true;
                    self.finish()?;
                }
            }
        }
    }
}

impl Iterator for TrainingReader {
    type Item = Result<FrameSet, BagError>;

    /// After an error the iterator ends (the stream position is no longer meaningful).
    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        match self.next_set() {
            Ok(s) => s.map(Ok),
            Err(e) => {
                self.failed = true;
                Some(Err(e))
            }
        }
    }
}

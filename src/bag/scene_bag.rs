//! Owns the stitch4d scene-bag topic layout: [`SceneBagWriter`] and the training-side
//! reader [`TrainingReader`]. Ground truth and evaluation views are read only through
//! [`ground_truth`](super::ground_truth) (re-exported here), so the training path cannot
//! open them by accident: [`TrainingReader`]'s topic filter never admits `/gt/*` or
//! `/eval/*`.
//!
//! Topics (`N` = `SceneInfo::num_cameras`, cameras `cam0` … `cam{N-1}`):
//!
//! | topic | type | contents |
//! |---|---|---|
//! | `/scene/info` | `stitch4d/msg/SceneInfo` | one message, first in the bag, transient-local QoS |
//! | `/cam{i}/image_raw` | `sensor_msgs/msg/Image` | ERP panorama, `rgb8` (readers also accept `bgr8`, `mono8`, `rgba8`, `bgra8`), `frame_id` `cam{i}` |
//! | `/cam{i}/image_raw/compressed` | `sensor_msgs/msg/CompressedImage` | alternative to `image_raw`: png or jpeg (read only) |
//! | `/cam{i}/pose` | `geometry_msgs/msg/PoseStamped` | camera body pose, camera-to-world, `frame_id` `world`, same stamp as the image |
//! | `/tf_static` | `tf2_msgs/msg/TFMessage` | alternative to `/cam{i}/pose` for fixed cameras: transform `world` → `cam{i}` (read only) |
//! | `/gt/cam{i}/depth` | `sensor_msgs/msg/Image` | ground-truth ERP range along the ray, `32FC1`, metres (evaluation only) |
//! | `/gt/cam{i}/dynamic_mask` | `sensor_msgs/msg/Image` | ground-truth dynamic-object mask, `mono8` 0 / 255 (evaluation only) |
//! | `/eval/views` | `stitch4d/msg/EvalView` | held-out evaluation views with ground-truth images (evaluation only) |
//! | `/gt/eval/dynamic_mask` | `sensor_msgs/msg/Image` | ground-truth dynamic mask of each evaluation view, `mono8` 0 / 255, `frame_id` `eval_view/{n}` for the n-th (0-based) message of `/eval/views`, logged right after it (evaluation only; optional) |
//!
//! Timing: `log_time = publish_time = header.stamp` (ns). All topics of one frame share a
//! stamp; messages are written in time order (the writer rejects a stamp older than the
//! previous frame's). The training reader pairs each camera's image and pose by stamp,
//! reorders each camera's frames within [`REORDER_WINDOW`] frames (recorded bags log in
//! receive order) and groups cameras by the approximate-time policy (`sync::CameraSync`),
//! so cameras need not be stamped identically. `/scene/info` is written at the first frame's stamp; eval views are
//! logged at `max(view stamp, last log time)` so the file stays ordered.

pub use super::ground_truth::{EvalViewReader, GroundTruthFrame, GroundTruthReader};

use super::{BagError, BagReader, BagWriter, Qos, RawMessage, WriterOptions};
use crate::geometry::Pose;
use crate::img::ImageF32;
use crate::ingest::FrameCheck;
use crate::msgs::convert::{compressed_to_rgb, float_image, image_to_rgb, mask_image, rgb8_image};
use crate::msgs::geometry_msgs::{self, PoseStamped};
use crate::msgs::sensor_msgs::{CompressedImage, Image};
use crate::msgs::std_msgs::Header;
use crate::msgs::stitch4d::{EvalView, SceneInfo};
use crate::msgs::tf2_msgs::TFMessage;
use crate::sync::{CameraEvent, CameraSync, SyncConfig};
use std::collections::BTreeMap;
use std::path::Path;

pub const SCENE_INFO_TOPIC: &str = "/scene/info";
pub const TF_STATIC_TOPIC: &str = "/tf_static";
pub const EVAL_VIEWS_TOPIC: &str = "/eval/views";
/// Dynamic masks of the evaluation views (see the table above).
pub const EVAL_MASK_TOPIC: &str = "/gt/eval/dynamic_mask";
/// Prefix of an evaluation mask's `frame_id`, followed by the view's index.
pub const EVAL_MASK_FRAME_PREFIX: &str = "eval_view/";
/// Frame id of poses and of the scene's world frame.
pub const WORLD_FRAME: &str = "world";

/// `cam{i}`, the frame id and topic prefix of camera `i`.
pub fn camera_name(i: usize) -> String {
    format!("cam{i}")
}
pub fn image_topic(i: usize) -> String {
    format!("/cam{i}/image_raw")
}
pub fn compressed_topic(i: usize) -> String {
    format!("/cam{i}/image_raw/compressed")
}
pub fn pose_topic(i: usize) -> String {
    format!("/cam{i}/pose")
}
pub fn depth_topic(i: usize) -> String {
    format!("/gt/cam{i}/depth")
}
pub fn mask_topic(i: usize) -> String {
    format!("/gt/cam{i}/dynamic_mask")
}

/// What a `/cam{i}/…` topic carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum CamTopic {
    Image(usize),
    Compressed(usize),
    Pose(usize),
}

/// Parses `cam{i}` (no leading zeros beyond `cam0`).
pub(crate) fn parse_cam(s: &str) -> Option<usize> {
    let d = s.strip_prefix("cam")?;
    if d.is_empty() || !d.bytes().all(|b| b.is_ascii_digit()) || (d.len() > 1 && d.starts_with('0'))
    {
        return None;
    }
    d.parse().ok()
}

pub(crate) fn parse_cam_topic(topic: &str) -> Option<CamTopic> {
    let rest = topic.strip_prefix('/')?;
    let (cam, tail) = rest.split_once('/')?;
    let i = parse_cam(cam)?;
    match tail {
        "image_raw" => Some(CamTopic::Image(i)),
        "image_raw/compressed" => Some(CamTopic::Compressed(i)),
        "pose" => Some(CamTopic::Pose(i)),
        _ => None,
    }
}

/// The training side's topic filter: scene info, camera topics, static transforms.
fn training_topic(topic: &str) -> bool {
    topic == SCENE_INFO_TOPIC || topic == TF_STATIC_TOPIC || parse_cam_topic(topic).is_some()
}

/// Training messages allowed before `/scene/info` (e.g. a `/tf_static` written first).
const MAX_BEFORE_INFO: usize = 64;

/// Writes a scene bag in the layout above.
pub struct SceneBagWriter {
    bag: BagWriter,
    info: SceneInfo,
    info_written: bool,
    last_ns: u64,
}

impl SceneBagWriter {
    /// Creates the bag and registers every topic for `info.num_cameras` cameras.
    pub fn create(path: impl AsRef<Path>, info: &SceneInfo) -> Result<Self, BagError> {
        Self::create_with(path, info, &WriterOptions::default())
    }

    pub fn create_with(
        path: impl AsRef<Path>,
        info: &SceneInfo,
        opts: &WriterOptions,
    ) -> Result<Self, BagError> {
        let mut bag = if crate::bag::writes_directory(path.as_ref()) {
            BagWriter::create_rosbag2_dir(path, opts)?
        } else {
            BagWriter::create_with(path, opts)?
        };
        bag.add_topic::<SceneInfo>(SCENE_INFO_TOPIC, &Qos::LATCHED)?;
        for i in 0..info.num_cameras as usize {
            bag.add_topic::<Image>(&image_topic(i), &Qos::DEFAULT)?;
            bag.add_topic::<PoseStamped>(&pose_topic(i), &Qos::DEFAULT)?;
            bag.add_topic::<Image>(&depth_topic(i), &Qos::DEFAULT)?;
            bag.add_topic::<Image>(&mask_topic(i), &Qos::DEFAULT)?;
        }
        bag.add_topic::<EvalView>(EVAL_VIEWS_TOPIC, &Qos::DEFAULT)?;
        bag.add_topic::<Image>(EVAL_MASK_TOPIC, &Qos::DEFAULT)?;
        Ok(Self {
            bag,
            info: info.clone(),
            info_written: false,
            last_ns: 0,
        })
    }

    fn advance(&mut self, stamp_ns: u64) -> Result<(), BagError> {
        if stamp_ns < self.last_ns {
            return Err(BagError::Layout(format!(
                "scene bag messages must be written in time order: stamp {stamp_ns} ns after {} ns",
                self.last_ns
            )));
        }
        if !self.info_written {
            self.bag.write(SCENE_INFO_TOPIC, stamp_ns, &self.info)?;
            self.info_written = true;
        }
        self.last_ns = stamp_ns;
        Ok(())
    }

    fn check_cam(&self, cam: usize) -> Result<(), BagError> {
        if cam >= self.info.num_cameras as usize {
            return Err(BagError::Layout(format!(
                "camera {cam} out of range (scene has {} cameras)",
                self.info.num_cameras
            )));
        }
        Ok(())
    }

    /// Writes camera `cam`'s rgb panorama (3 channels, [0, 1]) and body pose at `stamp_ns`.
    pub fn write_camera(
        &mut self,
        cam: usize,
        stamp_ns: u64,
        rgb: &ImageF32,
        pose: &Pose,
    ) -> Result<(), BagError> {
        self.check_cam(cam)?;
        let img = rgb8_image(Header::new(stamp_ns, camera_name(cam)), rgb).map_err(|source| {
            BagError::Image {
                topic: image_topic(cam),
                index: 0,
                source,
            }
        })?;
        self.write_camera_image(cam, stamp_ns, img, pose)
    }

    /// [`Self::write_camera`] with an encoded image (its header is set to the camera's
    /// frame and `stamp_ns`).
    pub fn write_camera_image(
        &mut self,
        cam: usize,
        stamp_ns: u64,
        mut img: Image,
        pose: &Pose,
    ) -> Result<(), BagError> {
        self.check_cam(cam)?;
        img.header = Header::new(stamp_ns, camera_name(cam));
        self.advance(stamp_ns)?;
        self.bag.write(&image_topic(cam), stamp_ns, &img)?;
        let ps = PoseStamped {
            header: Header::new(stamp_ns, WORLD_FRAME),
            pose: geometry_msgs::Pose::from(pose),
        };
        self.bag.write(&pose_topic(cam), stamp_ns, &ps)
    }

    /// Writes camera `cam`'s ground truth: range (1 channel, m) and dynamic mask ({0, 1}).
    pub fn write_ground_truth(
        &mut self,
        cam: usize,
        stamp_ns: u64,
        depth: &ImageF32,
        mask: &ImageF32,
    ) -> Result<(), BagError> {
        self.check_cam(cam)?;
        let h = Header::new(stamp_ns, camera_name(cam));
        let d = float_image(h.clone(), depth).map_err(|source| BagError::Image {
            topic: depth_topic(cam),
            index: 0,
            source,
        })?;
        let m = mask_image(h, mask).map_err(|source| BagError::Image {
            topic: mask_topic(cam),
            index: 0,
            source,
        })?;
        self.advance(stamp_ns)?;
        self.bag.write(&depth_topic(cam), stamp_ns, &d)?;
        self.bag.write(&mask_topic(cam), stamp_ns, &m)
    }

    /// Writes one evaluation view, logged at `max(view stamp, last log time)`.
    pub fn write_eval_view(&mut self, view: &EvalView) -> Result<(), BagError> {
        let t = view.header.stamp.to_nanos().max(self.last_ns);
        self.advance(t)?;
        self.bag.write(EVAL_VIEWS_TOPIC, t, view)
    }

    /// Writes the dynamic mask ({0, 1}, 1 channel) of evaluation view number `index` (its
    /// position among the `/eval/views` messages written), right after that view.
    pub fn write_eval_mask(
        &mut self,
        index: usize,
        stamp_ns: u64,
        mask: &ImageF32,
    ) -> Result<(), BagError> {
        let h = Header::new(stamp_ns, format!("{EVAL_MASK_FRAME_PREFIX}{index}"));
        let m = mask_image(h, mask).map_err(|source| BagError::Image {
            topic: EVAL_MASK_TOPIC.into(),
            index: index as u64,
            source,
        })?;
        let t = stamp_ns.max(self.last_ns);
        self.advance(t)?;
        self.bag.write(EVAL_MASK_TOPIC, t, &m)
    }

    /// Finishes the bag (writes `/scene/info` at 0 if nothing else was written).
    pub fn finish(mut self) -> Result<std::path::PathBuf, BagError> {
        if !self.info_written {
            self.advance(0)?;
        }
        self.bag.finish()
    }
}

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

/// Maps an image conversion error to one naming the message.
pub(crate) fn img_err(
    m: &RawMessage,
) -> impl FnOnce(crate::msgs::ImageDecodeError) -> BagError + '_ {
    move |source| BagError::Image {
        topic: m.topic.to_string(),
        index: m.index,
        source,
    }
}

/// Maps a pose validation error to one naming the message.
pub(crate) fn pose_err(
    m: &RawMessage,
) -> impl FnOnce(crate::geometry::GeometryError) -> BagError + '_ {
    move |source| BagError::Pose {
        topic: m.topic.to_string(),
        index: m.index,
        source,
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

/// Checks `/scene/info` for range and consistency before anything is sized by it.
pub fn check_scene_info(info: &SceneInfo) -> Result<(), String> {
    let l = crate::limits::get();
    let n = info.num_cameras;
    if n == 0 || n > l.max_cameras {
        return Err(format!(
            "num_cameras is {n}; must be 1..={} ({})",
            l.max_cameras,
            crate::limits::RAISE_HINT
        ));
    }
    if info.camera_names.len() != n as usize || info.camera_poses.len() != n as usize {
        return Err(format!(
            "num_cameras is {n} but there are {} camera names and {} camera poses",
            info.camera_names.len(),
            info.camera_poses.len()
        ));
    }
    let (w, h) = (info.erp_width, info.erp_height);
    l.check_image(u64::from(w), u64::from(h))
        .map_err(|e| format!("panorama size: {e}"))?;
    if u64::from(w) != 2 * u64::from(h) {
        return Err(format!(
            "panorama {w}x{h} is not equirectangular (width must be twice the height)"
        ));
    }
    if !(info.fps.is_finite() && info.fps > 0.0) {
        return Err(format!("fps is {}; must be a finite number > 0", info.fps));
    }
    if info.frames == 0 || info.frames > l.max_frames {
        return Err(format!(
            "frames is {}; must be 1..={} ({})",
            info.frames,
            l.max_frames,
            crate::limits::RAISE_HINT
        ));
    }
    for (what, v) in [
        ("spacing_m", info.spacing_m),
        ("camera_height_m", info.camera_height_m),
    ] {
        if !v.is_finite() {
            return Err(format!("{what} is {v}; must be finite"));
        }
    }
    Ok(())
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topic_parsing() {
        assert_eq!(parse_cam_topic("/cam3/image_raw"), Some(CamTopic::Image(3)));
        assert_eq!(parse_cam_topic("/cam12/pose"), Some(CamTopic::Pose(12)));
        assert_eq!(
            parse_cam_topic("/cam0/image_raw/compressed"),
            Some(CamTopic::Compressed(0))
        );
        assert_eq!(parse_cam_topic("/gt/cam0/depth"), None);
        assert_eq!(parse_cam_topic("/cam01/pose"), None);
        assert_eq!(parse_cam_topic("/camx/pose"), None);
        assert!(!training_topic("/gt/cam0/depth"));
        assert!(!training_topic("/eval/views"));
        assert!(training_topic("/scene/info"));
    }
}

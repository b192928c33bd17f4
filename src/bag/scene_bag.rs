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
//!
//! Timing: `log_time = publish_time = header.stamp` (ns). All topics of one frame share a
//! stamp; messages are written in time order (the writer rejects a stamp older than the
//! previous frame's). The training reader groups by `header.stamp`, not file order, and
//! tolerates cameras of up to 3 neighbouring stamps interleaving (recorded bags log in
//! receive order); it holds at most 4 partial frame sets. `/scene/info` is written at the first frame's stamp; eval views are
//! logged at `max(view stamp, last log time)` so the file stays ordered.

pub use super::ground_truth::{EvalViewReader, GroundTruthFrame, GroundTruthReader};

use super::{BagError, BagReader, BagWriter, Qos, RawMessage, WriterOptions};
use crate::geometry::Pose;
use crate::img::ImageF32;
use crate::msgs::convert::{compressed_to_rgb, float_image, image_to_rgb, mask_image, rgb8_image};
use crate::msgs::geometry_msgs::{self, PoseStamped};
use crate::msgs::sensor_msgs::{CompressedImage, Image};
use crate::msgs::std_msgs::Header;
use crate::msgs::stitch4d::{EvalView, SceneInfo};
use crate::msgs::tf2_msgs::TFMessage;
use std::collections::BTreeMap;
use std::path::Path;

pub const SCENE_INFO_TOPIC: &str = "/scene/info";
pub const TF_STATIC_TOPIC: &str = "/tf_static";
pub const EVAL_VIEWS_TOPIC: &str = "/eval/views";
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

/// Newer stamps that may be pending before the oldest incomplete set is an error.
const REORDER_WINDOW: usize = 3;

/// A frame set being assembled.
struct Partial {
    rgb: Vec<Option<ImageF32>>,
    pose: Vec<Option<Pose>>,
}

/// A decoded training-topic message.
enum TrainMsg {
    Rgb(usize, ImageF32),
    Pose(usize, Pose),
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
pub struct TrainingReader {
    reader: BagReader,
    info: SceneInfo,
    /// tf_static poses per camera (fallback when a set has no `/cam{i}/pose`).
    static_poses: Vec<Option<Pose>>,
    /// Partial frame sets by stamp (at most `REORDER_WINDOW + 1`).
    pending: BTreeMap<u64, Partial>,
    /// Whether camera i has had a `/cam{i}/pose` message (then every set needs one).
    pose_topic: Vec<bool>,
    last_emitted: Option<u64>,
    frame_index: usize,
    failed: bool,
    /// Set once the underlying reader has no more messages.
    exhausted: bool,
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
                info = Some(m.decode::<SceneInfo>()?);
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
        let mut tr = Self {
            reader,
            info,
            static_poses: vec![None; n],
            pending: BTreeMap::new(),
            pose_topic: vec![false; n],
            last_emitted: None,
            frame_index: 0,
            failed: false,
            exhausted: false,
            own_warnings: Vec::new(),
        };
        for m in early {
            tr.accept(&m)?;
        }
        Ok(tr)
    }

    pub fn info(&self) -> &SceneInfo {
        &self.info
    }

    /// Reader warnings (e.g. truncation).
    /// Reader warnings (e.g. truncation) and the reader's own (a dropped partial last set).
    pub fn warnings(&self) -> Vec<String> {
        let mut w = self.reader.warnings().to_vec();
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

    /// Decodes one message into `pending` (or `static_poses`).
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
        let (stamp, msg) = match ct {
            CamTopic::Image(c) => {
                let cam = self.cam_checked(m, c)?;
                let i: Image = m.decode()?;
                let rgb = image_to_rgb(&i).map_err(img_err(m))?;
                (i.header.stamp.to_nanos(), TrainMsg::Rgb(cam, rgb))
            }
            CamTopic::Compressed(c) => {
                let cam = self.cam_checked(m, c)?;
                let ci: CompressedImage = m.decode()?;
                let rgb = compressed_to_rgb(&ci).map_err(img_err(m))?;
                (ci.header.stamp.to_nanos(), TrainMsg::Rgb(cam, rgb))
            }
            CamTopic::Pose(c) => {
                let cam = self.cam_checked(m, c)?;
                let ps: PoseStamped = m.decode()?;
                let pose = ps.pose.to_pose().map_err(pose_err(m))?;
                (ps.header.stamp.to_nanos(), TrainMsg::Pose(cam, pose))
            }
        };
        if self.last_emitted.is_some_and(|l| stamp <= l) {
            // Only a duplicate image or a pose that came after its set was completed (by a
            // static pose) can land here; the set is already out, so the message is moot.
            tracing::debug!(
                "{} message {}: late for stamp {stamp} ns, ignored",
                m.topic,
                m.index
            );
            return Ok(());
        }
        let n = self.info.num_cameras as usize;
        let set = self.pending.entry(stamp).or_insert_with(|| Partial {
            rgb: vec![None; n],
            pose: vec![None; n],
        });
        match msg {
            TrainMsg::Rgb(c, i) => set.rgb[c] = Some(i),
            TrainMsg::Pose(c, p) => {
                self.pose_topic[c] = true;
                set.pose[c] = Some(p);
            }
        }
        Ok(())
    }

    /// Whether the partial set holds everything: each camera's image, and its pose at this
    /// stamp (or, for a camera that never had a `/cam{i}/pose` message, its static pose).
    fn complete(&self, set: &Partial) -> bool {
        (0..set.rgb.len()).all(|c| {
            set.rgb[c].is_some()
                && (set.pose[c].is_some()
                    || (!self.pose_topic[c] && self.static_poses[c].is_some()))
        })
    }

    /// Emits the oldest pending set once it is complete, or once `REORDER_WINDOW` newer
    /// stamps are pending (rosbag2 logs in receive order, so cameras of neighbouring
    /// stamps may interleave), or at the end of the bag.
    fn next_set(&mut self) -> Result<Option<FrameSet>, BagError> {
        loop {
            let ready = match self.pending.first_key_value() {
                Some((_, set)) => {
                    self.complete(set) || self.pending.len() > REORDER_WINDOW || self.exhausted
                }
                None if self.exhausted => return Ok(None),
                None => false,
            };
            if !ready {
                match self.reader.next() {
                    Some(m) => self.accept(&m?)?,
                    None => self.exhausted = true,
                }
                continue;
            }
            let Some((stamp, set)) = self.pending.pop_first() else {
                continue;
            };
            self.last_emitted = Some(stamp);
            let frame_index = self.frame_index;
            self.frame_index += 1;
            // The last set of a truncated bag is usually incomplete: drop it with a warning
            // instead of failing (the bag's complete prefix stays usable).
            if !self.complete(&set)
                && self.exhausted
                && self.pending.is_empty()
                && !self.reader.warnings().is_empty()
            {
                let w = format!(
                    "dropped incomplete last frame set at stamp {stamp} ns (frame {frame_index}) of a damaged bag"
                );
                tracing::warn!("{w}");
                self.own_warnings.push(w);
                return Ok(None);
            }
            let mut cameras = Vec::with_capacity(set.rgb.len());
            for (c, (r, p)) in set.rgb.into_iter().zip(set.pose).enumerate() {
                let missing = |what| BagError::MissingCamera {
                    camera: c,
                    stamp_ns: stamp,
                    frame_index,
                    what,
                };
                let rgb = r.ok_or_else(|| missing("image"))?;
                let pose = match p {
                    Some(p) => p,
                    None if !self.pose_topic[c] => {
                        self.static_poses[c].ok_or_else(|| missing("pose"))?
                    }
                    None => return Err(missing("pose")),
                };
                cameras.push(CameraFrame {
                    camera: c,
                    rgb,
                    pose,
                });
            }
            return Ok(Some(FrameSet {
                stamp_ns: stamp,
                frame_index,
                cameras,
            }));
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

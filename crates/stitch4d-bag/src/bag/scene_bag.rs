//! Owns the stitch4d scene-bag topic layout: [`SceneBagWriter`], the training side's topic
//! filter ([`training_topic`]) and the check of `/scene/info`. The training-side reader
//! (`TrainingReader`, which pairs, orders, checks and synchronises the camera frames) is
//! processing and lives above this crate (`stitch4d::training_reader`); ground truth and
//! evaluation views are read only through [`ground_truth`](super::ground_truth)
//! (re-exported here), so the training path cannot open them by accident: the training
//! filter never admits `/gt/*` or `/eval/*`.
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

use super::{BagError, BagWriter, Qos, RawMessage, WriterOptions};
use crate::geometry::Pose;
use crate::img::ImageF32;
use crate::msgs::convert::{float_image, mask_image, rgb8_image};
use crate::msgs::geometry_msgs::{self, PoseStamped};
use crate::msgs::sensor_msgs::Image;
use crate::msgs::std_msgs::Header;
use crate::msgs::stitch4d::{EvalView, SceneInfo};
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
pub enum CamTopic {
    Image(usize),
    Compressed(usize),
    Pose(usize),
}

/// Parses `cam{i}` (no leading zeros beyond `cam0`).
pub fn parse_cam(s: &str) -> Option<usize> {
    let d = s.strip_prefix("cam")?;
    if d.is_empty() || !d.bytes().all(|b| b.is_ascii_digit()) || (d.len() > 1 && d.starts_with('0'))
    {
        return None;
    }
    d.parse().ok()
}

/// Which camera topic `topic` is, if any.
pub fn parse_cam_topic(topic: &str) -> Option<CamTopic> {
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
pub fn training_topic(topic: &str) -> bool {
    topic == SCENE_INFO_TOPIC || topic == TF_STATIC_TOPIC || parse_cam_topic(topic).is_some()
}

/// Training messages allowed before `/scene/info` (e.g. a `/tf_static` written first).
pub const MAX_BEFORE_INFO: usize = 64;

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

/// Maps an image conversion error to one naming the message.
pub fn img_err(m: &RawMessage) -> impl FnOnce(crate::msgs::ImageDecodeError) -> BagError + '_ {
    move |source| BagError::Image {
        topic: m.topic.to_string(),
        index: m.index,
        source,
    }
}

/// Maps a pose validation error to one naming the message.
pub fn pose_err(m: &RawMessage) -> impl FnOnce(crate::geometry::GeometryError) -> BagError + '_ {
    move |source| BagError::Pose {
        topic: m.topic.to_string(),
        index: m.index,
        source,
    }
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

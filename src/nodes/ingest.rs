//! The ingest node's logic, one instance per camera: a camera's frames in (decoded
//! `sensor_msgs/Image` or `CompressedImage`, a stamp, the camera's pose), validated and
//! given their dynamic mask ([`CausalMasks`]), out as [`IngestedFrame`]s for the frame-set
//! stage ([`super::bridge`]). Nothing here knows about DDS or bags.
//!
//! Every refusal names the camera and what was wrong, and leaves the stream as it was: a
//! bad frame is lost on its own, never the frames around it.

use std::borrow::Cow;
use std::collections::VecDeque;

use crate::geometry::Pose;
use crate::img::ImageF32;
use crate::ingest::{
    CausalMasks, DynamicMaskParams, FrameCheck, GateStep, IngestError, SizeGate, CONFIRM_FRAMES,
};
use crate::msgs::convert::{compressed_dimensions, compressed_to_rgb, image_to_rgb};
use crate::msgs::sensor_msgs::{CompressedImage, Image};

/// A pose message's `frame_id` against the world frame poses must be in (empty: not
/// said, taken as the world frame): a pose in `map` or `odom` is another frame, refused
/// with the reason rather than used as if it were the world's.
pub fn check_pose_frame(frame_id: &str, world: &str) -> Result<(), String> {
    if frame_id.is_empty() || frame_id.trim_start_matches('/') == world.trim_start_matches('/') {
        Ok(())
    } else {
        Err(format!(
            "pose in frame {frame_id:?}, not the world frame {world:?} (--world-frame)"
        ))
    }
}

/// Frames of one camera held while its pose is not yet known, at most ([`PoseWait`]).
pub const MAX_WAITING_FOR_POSE: usize = 16;

/// The pose-wait rule of a camera whose pose comes in messages of its own: frames before
/// the first pose wait for it (a recorder or a driver may send the image first), at most
/// [`MAX_WAITING_FOR_POSE`] of them, the oldest dropped and counted; once the pose is
/// known they go on in order, before the newer ones. One rule for the ingest node and the
/// recording import.
#[derive(Debug)]
pub struct PoseWait<T> {
    waiting: std::collections::VecDeque<T>,
    dropped: u64,
}

impl<T> Default for PoseWait<T> {
    fn default() -> Self {
        Self {
            waiting: std::collections::VecDeque::new(),
            dropped: 0,
        }
    }
}

impl<T> PoseWait<T> {
    /// Holds `frame`; returns the oldest waiting frame if it had to make room (counted).
    pub fn hold(&mut self, frame: T) -> Option<T> {
        self.waiting.push_back(frame);
        if self.waiting.len() > MAX_WAITING_FOR_POSE {
            self.dropped += 1;
            return self.waiting.pop_front();
        }
        None
    }

    /// The waiting frames, oldest first (the pose is known now).
    pub fn release(&mut self) -> std::collections::vec_deque::Drain<'_, T> {
        self.waiting.drain(..)
    }

    /// Gives up the waiting frames (the stream ended without a pose): they are counted as
    /// dropped; returns how many.
    pub fn give_up(&mut self) -> usize {
        let n = self.waiting.len();
        self.dropped += n as u64;
        self.waiting.clear();
        n
    }

    pub fn len(&self) -> usize {
        self.waiting.len()
    }

    pub fn is_empty(&self) -> bool {
        self.waiting.is_empty()
    }

    /// Frames dropped waiting, so far.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// Default widest panorama the dynamic masks are estimated at: wider frames are box
/// averaged by an integer factor first and the mask is repeated back to full size. At
/// 1024×512 (factor 4) the mask is ~10× cheaper (`stitch4d bench-ingest`) and its IoU with
/// the generator's dynamic masks is higher, not lower, than at full width — the 2×2…4×4
/// means suppress the sensor noise the τ test reacts to, and the mask settings
/// (`DynamicMaskParams::for_width`) were tuned at 256. Measured at 1024×512, camera 0, 12
/// frames, full width → 256: intersection seed 0 0.354 → 0.426, residential seed 0 0.163 →
/// 0.302 (chosen on these two), then checked on arterial seed 1 0.307 → 0.311, intersection
/// seed 2 0.336 → 0.443, residential seed 2 0.358 → 0.416, arterial seed 2 0.326 → 0.379
/// (512 wide: within ±0.03 of full; 128: worse than 256 on all four).
pub const DEFAULT_MASK_MAX_WIDTH: usize = 256;

/// The integer factor that brings `w`×`h` to at most `max_width` wide, lowered until it
/// divides both sides (1: full resolution; `max_width` 0 means no limit).
pub fn mask_factor(w: usize, h: usize, max_width: usize) -> usize {
    if max_width == 0 || w <= max_width {
        return 1;
    }
    let mut f = w.div_ceil(max_width);
    while f > 1 && !(w.is_multiple_of(f) && h.is_multiple_of(f)) {
        f -= 1;
    }
    f
}

/// One camera's validated frame with its dynamic mask (1 = dynamic).
#[derive(Clone, Debug)]
pub struct IngestedFrame {
    /// Rig index of the camera (launch-config order).
    pub camera: usize,
    pub stamp_ns: i64,
    pub pose: Pose,
    /// ERP RGB in [0, 1].
    pub rgb: ImageF32,
    /// Dynamic mask, 1 channel, the panorama's size.
    pub mask: ImageF32,
    /// Wall clock (ns since the Unix epoch) when ingest received the image, and when it
    /// published the frame (0: not yet / unknown): the start of the suite's latency.
    pub received_ns: i64,
    pub published_ns: i64,
}

/// What ingest refused, naming the camera.
#[derive(Debug, thiserror::Error)]
pub enum IngestNodeError {
    #[error("camera {camera}: {detail}")]
    BadFrame { camera: String, detail: String },
    #[error("camera {camera}: {source}")]
    Mask { camera: String, source: IngestError },
}

/// Settings of one camera's ingest.
#[derive(Clone, Debug)]
pub struct IngestConfig {
    /// Camera name (for messages and the sync's reports).
    pub name: String,
    /// Rig index.
    pub index: usize,
    /// The camera's pose when frames bring none (a fixed pose from the launch config).
    pub fixed_pose: Option<Pose>,
    /// Dynamic-mask settings at the mask resolution (`None`: `DynamicMaskParams::for_width`
    /// of that resolution, with a causal window of 9 frames).
    pub masks: Option<DynamicMaskParams>,
    /// Widest panorama the masks are estimated at ([`DEFAULT_MASK_MAX_WIDTH`]; 0: the
    /// camera's full resolution).
    pub mask_max_width: usize,
    /// Largest step (s) a stamp may take ahead of the stream's newest frame or of this
    /// node's clock (`FrameCheck::max_stamp_jump_s`).
    pub max_stamp_jump_s: f64,
}

/// A frame as it arrives (a borrowed message), and as it is held, undecoded where it can
/// be, while its stream's size is not yet confirmed (the message owned).
enum Pending<'a> {
    Decoded(ImageF32),
    Raw(Cow<'a, Image>),
    Compressed(Cow<'a, CompressedImage>),
}

impl Pending<'_> {
    /// The frame, owned (a copy of a borrowed message).
    fn held(self) -> Pending<'static> {
        match self {
            Pending::Decoded(i) => Pending::Decoded(i),
            Pending::Raw(m) => Pending::Raw(Cow::Owned(m.into_owned())),
            Pending::Compressed(m) => Pending::Compressed(Cow::Owned(m.into_owned())),
        }
    }
}

/// One camera's ingest: validation, order, masks.
pub struct CameraIngest {
    cfg: IngestConfig,
    /// The stream's masks and the factor its frames are reduced by for them.
    masks: Option<(CausalMasks, usize)>,
    check: FrameCheck,
    /// Frames of a size not yet confirmed as the stream's (its first frames), oldest first:
    /// released in order once [`CONFIRM_FRAMES`] in a row agree, refused if another size
    /// comes first (`ingest::SizeGate`, the rule the recording import uses too).
    unconfirmed: SizeGate<(Pending<'static>, Option<Pose>)>,
    /// Frames waiting for their mask (the first two), oldest first.
    /// (stamp, pose, panorama, wall clock of receipt) of frames whose mask is not out yet.
    waiting: VecDeque<(i64, Pose, ImageF32, i64)>,
    refused: u64,
    /// The camera's image `frame_id`, from its first image that names one.
    frame_id: Option<String>,
}

impl CameraIngest {
    pub fn new(cfg: IngestConfig) -> Self {
        let mut check = FrameCheck::new(cfg.fixed_pose);
        check.max_stamp_jump_s = cfg.max_stamp_jump_s;
        Self {
            check,
            cfg,
            masks: None,
            unconfirmed: SizeGate::default(),
            waiting: VecDeque::new(),
            refused: 0,
            frame_id: None,
        }
    }

    pub fn name(&self) -> &str {
        &self.cfg.name
    }

    /// Frames refused so far.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// An image's `frame_id`, checked against the stream's: the first non-empty one is the
    /// camera's, and a frame naming another is refused, counted (two publishers on one
    /// topic, or a topic remapped to the wrong camera). An empty `frame_id` says nothing.
    pub fn check_frame_id(&mut self, frame_id: &str) -> Result<(), IngestNodeError> {
        if frame_id.is_empty() {
            return Ok(());
        }
        match &self.frame_id {
            None => {
                self.frame_id = Some(frame_id.to_string());
                Ok(())
            }
            Some(f) if f == frame_id => Ok(()),
            Some(f) => {
                let msg = format!(
                    "image frame_id {frame_id:?}, this camera's images are {f:?} (another publisher on the topic?)"
                );
                self.check(Err(msg))
            }
        }
    }

    /// A message's stamp in ns, checked (`Time::checked_nanos`: nanosec below 1e9, not
    /// before the epoch); a broken stamp refuses the frame, counted.
    pub fn stamp_of(
        &mut self,
        stamp: &crate::msgs::builtin_interfaces::Time,
    ) -> Result<i64, IngestNodeError> {
        let checked = stamp.checked_nanos();
        self.check(checked)
    }

    /// A raw `sensor_msgs/Image` (rgb8, bgr8, rgba8, bgra8, mono8).
    pub fn push_image(
        &mut self,
        stamp_ns: i64,
        msg: &Image,
        pose: Option<Pose>,
    ) -> Result<Vec<IngestedFrame>, IngestNodeError> {
        // the size the message declares, against the stream's, before any conversion; the
        // message is copied only while the stream's size is not yet confirmed
        self.take(
            stamp_ns,
            (msg.width as usize, msg.height as usize),
            Pending::Raw(Cow::Borrowed(msg)),
            pose,
        )
    }

    /// A `sensor_msgs/CompressedImage` (png or jpeg).
    pub fn push_compressed(
        &mut self,
        stamp_ns: i64,
        msg: &CompressedImage,
        pose: Option<Pose>,
    ) -> Result<Vec<IngestedFrame>, IngestNodeError> {
        // a cut file and the header's size are refused before any pixel is decoded
        let dims = compressed_dimensions(msg).map_err(|e| e.to_string());
        let size = self.check(dims)?;
        self.take(
            stamp_ns,
            size,
            Pending::Compressed(Cow::Borrowed(msg)),
            pose,
        )
    }

    /// A decoded panorama. Returns the frames now ready: none for the first two, which
    /// wait for a third (to confirm the stream's size and to mask against); then one per
    /// frame.
    pub fn push(
        &mut self,
        stamp_ns: i64,
        rgb: ImageF32,
        pose: Option<Pose>,
    ) -> Result<Vec<IngestedFrame>, IngestNodeError> {
        let size = (rgb.width, rgb.height);
        self.take(stamp_ns, size, Pending::Decoded(rgb), pose)
    }

    /// The size rules ([`FrameCheck::observe_size`]) before anything is decoded: a frame
    /// of the stream's size goes on; a stream's first frames are held until their size is
    /// confirmed; a frame of another size is refused until a sustained change is adopted
    /// (then resampled to the stream's size, reported once).
    fn take(
        &mut self,
        stamp_ns: i64,
        (w, h): (usize, usize),
        pending: Pending<'_>,
        pose: Option<Pose>,
    ) -> Result<Vec<IngestedFrame>, IngestNodeError> {
        match self.unconfirmed.step(&mut self.check, w, h) {
            GateStep::Pass => {
                let rgb = self.decode(pending)?;
                self.push_decoded(stamp_ns, rgb, pose)
            }
            GateStep::Hold { dropped } => {
                for stamp in dropped {
                    self.refused += 1;
                    tracing::warn!(
                        "camera {}: frame at {stamp} ns refused: its size was not confirmed by the next frame ({w}x{h})",
                        self.cfg.name
                    );
                }
                self.unconfirmed.hold(stamp_ns, (pending.held(), pose));
                Ok(Vec::new())
            }
            GateStep::Refuse(why) => self.check(Err(why)),
            GateStep::Release { from } => {
                if let Some((fw, fh)) = from {
                    let (sw, sh) = self.check.stream_size().unwrap_or((fw, fh));
                    tracing::warn!(
                        "camera {}: its panoramas changed size from {fw}x{fh} to {w}x{h} ({CONFIRM_FRAMES} frames in a row); adopted, and resampled to the stream's {sw}x{sh}",
                        self.cfg.name
                    );
                }
                let held = self.unconfirmed.release();
                let mut out = Vec::new();
                let last = held.len();
                for (i, (stamp, (p, pose))) in held
                    .into_iter()
                    .chain(std::iter::once((stamp_ns, (pending.held(), pose))))
                    .enumerate()
                {
                    match self
                        .decode(p)
                        .and_then(|rgb| self.push_decoded(stamp, rgb, pose))
                    {
                        Ok(frames) => out.extend(frames),
                        // this frame's refusal is the caller's to report
                        Err(e) if i == last && out.is_empty() => return Err(e),
                        Err(e) => tracing::warn!("{e}"),
                    }
                }
                Ok(out)
            }
        }
    }

    /// Decodes a held or arriving frame and brings it to the stream's size (a camera that
    /// changed resolution).
    fn decode(&mut self, p: Pending<'_>) -> Result<ImageF32, IngestNodeError> {
        let decoded = match p {
            Pending::Decoded(rgb) => Ok(rgb),
            Pending::Raw(m) => image_to_rgb(&m),
            Pending::Compressed(m) => compressed_to_rgb(&m),
        };
        let rgb = self.check(decoded.map_err(|e| e.to_string()))?;
        Ok(match self.check.stream_size() {
            Some((sw, sh)) if (rgb.width, rgb.height) != (sw, sh) => rgb.resample_box(sw, sh),
            _ => rgb,
        })
    }

    /// A decoded panorama of the stream's size: the frame check (stamps also against this
    /// node's clock), then the masks.
    fn push_decoded(
        &mut self,
        stamp_ns: i64,
        rgb: ImageF32,
        pose: Option<Pose>,
    ) -> Result<Vec<IngestedFrame>, IngestNodeError> {
        let received_ns = super::bridge::wall_ns();
        let checked = self
            .check
            .accept_at(stamp_ns, &rgb, pose, Some(received_ns));
        let pose = self.check(checked)?;
        let (masks, f) = match &mut self.masks {
            Some(m) => m,
            None => {
                let f = mask_factor(rgb.width, rgb.height, self.cfg.mask_max_width);
                let params = self.cfg.masks.unwrap_or(DynamicMaskParams {
                    window: Some(9),
                    ..DynamicMaskParams::for_width(rgb.width / f)
                });
                let m = CausalMasks::new(params).map_err(|source| IngestNodeError::Mask {
                    camera: self.cfg.name.clone(),
                    source,
                })?;
                if f > 1 {
                    tracing::info!(
                        "camera {}: dynamic masks at {}x{} (1/{f} of {}x{})",
                        self.cfg.name,
                        rgb.width / f,
                        rgb.height / f,
                        rgb.width,
                        rgb.height
                    );
                }
                self.masks.insert((m, f))
            }
        };
        let f = *f;
        // the frame check has fixed the stream's size, so the factor divides it
        let small = if f > 1 {
            rgb.box_downsample(f).unwrap_or_else(|| rgb.clone())
        } else {
            rgb.clone()
        };
        let ready = masks.push(small).map_err(|source| IngestNodeError::Mask {
            camera: self.cfg.name.clone(),
            source,
        })?;
        self.waiting.push_back((stamp_ns, pose, rgb, received_ns));
        let n = ready.len().min(self.waiting.len());
        Ok(ready
            .into_iter()
            .take(n)
            .filter_map(|mask| {
                let (stamp_ns, pose, rgb, received_ns) = self.waiting.pop_front()?;
                let mask = if f > 1 { mask.block_upsample(f) } else { mask };
                Some(IngestedFrame {
                    camera: self.cfg.index,
                    stamp_ns,
                    pose,
                    rgb,
                    mask,
                    received_ns,
                    published_ns: 0,
                })
            })
            .collect())
    }

    fn check<T>(&mut self, r: Result<T, String>) -> Result<T, IngestNodeError> {
        r.map_err(|detail| {
            self.refused += 1;
            IngestNodeError::BadFrame {
                camera: self.cfg.name.clone(),
                detail,
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::convert::rgb8_image;
    use crate::msgs::std_msgs::Header;
    use glam::{DQuat, DVec3};

    fn cfg() -> IngestConfig {
        IngestConfig {
            name: "cam0".into(),
            index: 0,
            fixed_pose: Some(Pose::new(DQuat::IDENTITY, DVec3::new(1.0, 2.0, 3.0))),
            masks: None,
            mask_max_width: DEFAULT_MASK_MAX_WIDTH,
            max_stamp_jump_s: crate::ingest::DEFAULT_MAX_STAMP_JUMP_S,
        }
    }

    fn frame(v: f32) -> ImageF32 {
        let mut f = ImageF32::new(16, 8, 3);
        f.data.fill(v);
        f
    }

    /// A compressed frame of another size than the stream's is refused from its header,
    /// before its pixels are decoded: a frame whose header is valid and whose pixel data
    /// is not gets the size refusal, not the decoder's error.
    #[test]
    fn a_compressed_frame_of_the_wrong_size_is_refused_from_its_header() {
        use crate::msgs::convert::png_compressed;
        let mut ing = CameraIngest::new(cfg());
        for t in [10, 11, 12] {
            ing.push(t, frame(0.5), None).unwrap();
        }
        let mut big = ImageF32::new(64, 32, 3);
        big.data.fill(0.25);
        let mut msg = png_compressed(Header::default(), &big).unwrap();
        // damage the pixel data (IDAT), keep the header (IHDR) and the IEND chunk whole
        let idat = msg.data.windows(4).position(|w| w == b"IDAT").unwrap();
        msg.data[idat + 8] ^= 0xFF;
        let e = ing.push_compressed(20, &msg, None).unwrap_err().to_string();
        assert!(e.contains("64x32, the stream's is 16x8"), "{e}");
        // of the stream's size, the same damage is the decoder's error
        let mut small = png_compressed(Header::default(), &frame(0.5)).unwrap();
        let idat = small.data.windows(4).position(|w| w == b"IDAT").unwrap();
        small.data[idat + 8] ^= 0xFF;
        let e = ing
            .push_compressed(30, &small, None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("decode"), "{e}");
        assert_eq!(ing.refused(), 2);
    }

    #[test]
    fn frame_ids_that_disagree_are_refused_by_name() {
        let mut ing = CameraIngest::new(cfg());
        ing.check_frame_id("").unwrap();
        ing.check_frame_id("cam0_optical").unwrap();
        ing.check_frame_id("cam0_optical").unwrap();
        let e = ing.check_frame_id("cam1_optical").unwrap_err().to_string();
        assert!(
            e.contains("\"cam1_optical\", this camera's images are \"cam0_optical\""),
            "{e}"
        );
        assert_eq!(ing.refused(), 1);
        assert!(check_pose_frame("world", "world").is_ok());
        assert!(check_pose_frame("/world", "world").is_ok());
        assert!(check_pose_frame("", "world").is_ok());
        let e = check_pose_frame("map", "world").unwrap_err();
        assert!(e.contains("\"map\", not the world frame \"world\""), "{e}");
    }

    #[test]
    fn a_broken_stamp_refuses_its_frame_counted() {
        use crate::msgs::builtin_interfaces::Time;
        let mut ing = CameraIngest::new(cfg());
        assert_eq!(
            ing.stamp_of(&Time { sec: 2, nanosec: 5 }).unwrap(),
            2_000_000_005
        );
        let e = ing
            .stamp_of(&Time {
                sec: 2,
                nanosec: 1_500_000_000,
            })
            .unwrap_err()
            .to_string();
        assert!(e.contains("cam0") && e.contains("not below 1e9"), "{e}");
        assert_eq!(ing.refused(), 1);
    }

    #[test]
    fn first_frames_wait_for_a_third_then_stream() {
        let mut ing = CameraIngest::new(cfg());
        assert!(ing.push(10, frame(0.2), None).unwrap().is_empty());
        assert!(ing.push(20, frame(0.2), None).unwrap().is_empty());
        let out = ing.push(30, frame(0.2), None).unwrap();
        assert_eq!(
            out.iter().map(|f| f.stamp_ns).collect::<Vec<_>>(),
            [10, 20, 30]
        );
        assert!(out.iter().all(|f| f.camera == 0
            && f.pose.translation == DVec3::new(1.0, 2.0, 3.0)
            && f.mask.channels == 1
            && f.mask.data.iter().all(|&m| m == 0.0)));
        let moved = Pose::new(DQuat::IDENTITY, DVec3::new(0.0, 0.0, 9.0));
        let out = ing.push(40, frame(0.2), Some(moved)).unwrap();
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].pose.translation.z, 9.0, "a frame's own pose wins");
    }

    #[test]
    fn bad_frames_are_refused_by_name_and_lose_nothing_else() {
        let mut ing = CameraIngest::new(cfg());
        for t in [10, 20, 30] {
            ing.push(t, frame(0.5), None).unwrap();
        }
        let err = |r: Result<Vec<IngestedFrame>, IngestNodeError>| match r {
            Err(e) => e.to_string(),
            Ok(v) => panic!("accepted {} frames", v.len()),
        };
        let e = err(ing.push(30, frame(0.5), None));
        assert!(e.contains("cam0") && e.contains("duplicate"), "{e}");
        assert!(err(ing.push(25, frame(0.5), None)).contains("out of order"));
        assert!(err(ing.push(40, ImageF32::new(16, 16, 3), None)).contains("equirectangular"));
        assert!(err(ing.push(40, ImageF32::new(32, 16, 3), None)).contains("the stream's is 16x8"));
        let mut nan = frame(0.5);
        nan.data[7] = f32::NAN;
        assert!(err(ing.push(40, nan, None)).contains("non-finite"));
        let bad_q = Pose {
            rotation: DQuat::from_xyzw(0.0, 0.0, 0.0, 2.0),
            translation: DVec3::ZERO,
        };
        assert!(err(ing.push(40, frame(0.5), Some(bad_q))).contains("not unit length"));
        let nan_pose = Pose {
            rotation: DQuat::IDENTITY,
            translation: DVec3::new(f64::NAN, 0.0, 0.0),
        };
        assert!(err(ing.push(40, frame(0.5), Some(nan_pose))).contains("non-finite"));
        let mut grey = Image {
            encoding: "yuv422".into(),
            ..rgb8_image(Header::default(), &frame(0.5)).unwrap()
        };
        assert!(err(ing.push_image(40, &grey, None)).contains("unsupported image encoding"));
        grey.encoding = "rgb8".into();
        grey.data.truncate(5);
        assert!(err(ing.push_image(40, &grey, None)).contains("size mismatch"));
        let junk = CompressedImage {
            header: Header::default(),
            format: "jpeg".into(),
            data: vec![1, 2, 3],
        };
        assert!(err(ing.push_compressed(40, &junk, None)).contains("jpeg"));
        assert_eq!(ing.refused(), 10);
        // the stream goes on where it was
        let ok = rgb8_image(Header::default(), &frame(0.5)).unwrap();
        assert_eq!(ing.push_image(40, &ok, None).unwrap().len(), 1);
        let mut no_pose = CameraIngest::new(IngestConfig {
            fixed_pose: None,
            ..cfg()
        });
        // the first two wait for the size to be confirmed, the third is refused by name
        assert!(no_pose.push(1, frame(0.5), None).unwrap().is_empty());
        assert!(no_pose.push(2, frame(0.5), None).unwrap().is_empty());
        assert!(err(no_pose.push(3, frame(0.5), None)).contains("no pose"));
        assert_eq!(no_pose.refused(), 3, "the held ones are counted too");
    }

    /// One bad frame cannot disable a camera (issue 32, item 6): a first frame of 2×1 does
    /// not fix the stream's size, a frame stamped 2038 does not move the stream, and a
    /// camera that really changed resolution is followed (resampled to its first size).
    #[test]
    fn one_bad_frame_cannot_poison_a_camera() {
        let s = 1_000_000_000i64;
        let t0 = super::super::bridge::wall_ns() - 60 * s;
        let mut ing = CameraIngest::new(cfg());
        let mut out = Vec::new();
        assert!(ing
            .push(t0, ImageF32::new(2, 1, 3), None)
            .unwrap()
            .is_empty());
        for k in 1..=6 {
            out.extend(ing.push(t0 + k * s / 10, frame(0.5), None).unwrap());
        }
        assert_eq!(
            out.len(),
            6,
            "all six good frames after the 2x1 one come out"
        );
        assert!(out.iter().all(|f| (f.rgb.width, f.rgb.height) == (16, 8)));
        assert_eq!(
            ing.refused(),
            1,
            "the 2x1 frame, once its size was not confirmed"
        );
        // 2038: refused, counted, and the stream goes on at its own time
        let e = ing
            .push(2_147_000_000 * s, frame(0.5), None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("ahead of this node's clock"), "{e}");
        assert_eq!(
            ing.push(t0 + 7 * s / 10, frame(0.5), None).unwrap().len(),
            1
        );
        // a sustained change of resolution: refused until confirmed, then resampled
        let mut big = ImageF32::new(32, 16, 3);
        big.data.fill(0.25);
        for k in 8..8 + CONFIRM_FRAMES as i64 - 1 {
            let e = ing
                .push(t0 + k * s / 10, big.clone(), None)
                .unwrap_err()
                .to_string();
            assert!(e.contains("the stream's is 16x8"), "{e}");
        }
        let k = 8 + CONFIRM_FRAMES as i64 - 1;
        let f = ing.push(t0 + k * s / 10, big.clone(), None).unwrap();
        assert_eq!(f.len(), 1);
        assert_eq!(
            (f[0].rgb.width, f[0].rgb.height),
            (16, 8),
            "the stream's size"
        );
        assert!((f[0].rgb.data[0] - 0.25).abs() < 1e-6);
        let f = ing.push(t0 + (k + 1) * s / 10, big, None).unwrap();
        assert_eq!((f[0].rgb.width, f[0].rgb.height), (16, 8));
    }

    /// Masks estimated at the default mask width (`DEFAULT_MASK_MAX_WIDTH`, for cameras
    /// wider than it) find the generator's moving objects at least as well as masks at
    /// full width: IoU with the ground-truth dynamic masks (evaluation only) over a camera's
    /// causal stream, intersection and residential scenes. `STITCH4D_MASK_IOU_WIDTH=1024`
    /// measures at a real camera's width (the default 512 keeps the test short).
    #[test]
    fn reduced_resolution_masks_find_moving_objects_as_well_as_full_resolution() {
        use crate::ingest::mask_iou;
        use crate::scene::{Area, Scene, SceneParams};
        let width: usize = std::env::var("STITCH4D_MASK_IOU_WIDTH")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(512);
        for area in [Area::Intersection, Area::Residential] {
            let params = SceneParams {
                area,
                erp_width: width,
                erp_height: width / 2,
                supersample: 1,
                frames: 12,
                ..SceneParams::default()
            };
            let scene = Scene::new(&params);
            let pose = scene.camera_poses()[0];
            let renders: Vec<_> = (0..params.frames)
                .map(|f| scene.render_erp(&pose, scene.frame_time(f), params.erp(), 1))
                .collect();
            let mut means = Vec::new();
            for max_width in [0, DEFAULT_MASK_MAX_WIDTH] {
                let mut ingest = CameraIngest::new(IngestConfig {
                    mask_max_width: max_width,
                    fixed_pose: Some(pose),
                    ..cfg()
                });
                let mut ious = Vec::new();
                let mut at = 0;
                for (f, r) in renders.iter().enumerate() {
                    let out = ingest
                        .push(f as i64 * 100_000_000, r.rgb.clone(), None)
                        .unwrap();
                    for fr in out {
                        assert_eq!((fr.mask.width, fr.mask.height), (width, width / 2));
                        ious.push(mask_iou(&fr.mask, &renders[at].dynamic_mask).unwrap());
                        at += 1;
                    }
                }
                let mean = ious.iter().sum::<f64>() / ious.len() as f64;
                eprintln!("{area:?} {width}x{}: masks at max width {max_width}: mean IoU {mean:.3} over {} frames", width / 2, ious.len());
                means.push(mean);
            }
            // measured at 512: intersection 0.353 full, 0.431 half; residential 0.165, 0.307
            assert!(
                means[0] > 0.1,
                "{area:?}: full-resolution IoU {:.3}",
                means[0]
            );
            assert!(
                means[1] >= means[0] - 0.03,
                "{area:?}: at the mask width {:.3} vs full {:.3}",
                means[1],
                means[0]
            );
        }
    }

    #[test]
    fn frames_wait_for_the_first_pose_at_most_so_many_oldest_out() {
        let mut w = PoseWait::default();
        for k in 0..MAX_WAITING_FOR_POSE {
            assert_eq!(w.hold(k), None);
        }
        assert_eq!(w.hold(100), Some(0), "the oldest makes room");
        assert_eq!(w.hold(101), Some(1));
        assert_eq!((w.len(), w.dropped()), (MAX_WAITING_FOR_POSE, 2));
        let out: Vec<usize> = w.release().collect();
        assert_eq!(out.first(), Some(&2));
        assert_eq!(out.last(), Some(&101), "in order");
        assert!(w.is_empty());
        w.hold(7);
        assert_eq!(w.give_up(), 1);
        assert_eq!(w.dropped(), 3);
    }
}

//! The ingest node's logic, one instance per camera: a camera's frames in (decoded
//! `sensor_msgs/Image` or `CompressedImage`, a stamp, the camera's pose), validated and
//! given their dynamic mask ([`CausalMasks`]), out as [`CameraFrame`]s for the frame-set
//! stage ([`super::bridge`]). Nothing here knows about DDS or bags.
//!
//! Every refusal names the camera and what was wrong, and leaves the stream as it was: a
//! bad frame is lost on its own, never the frames around it.

use std::collections::VecDeque;

use crate::geometry::Pose;
use crate::img::ImageF32;
use crate::ingest::{CausalMasks, DynamicMaskParams, FrameCheck, IngestError};
use crate::msgs::convert::{compressed_to_rgb, image_to_rgb};
use crate::msgs::sensor_msgs::{CompressedImage, Image};

/// Frames of one camera held while its pose is not yet known, at most (the ingest node and
/// the recording import share this rule).
pub const MAX_WAITING_FOR_POSE: usize = 16;

/// One camera's validated frame with its dynamic mask (1 = dynamic).
#[derive(Clone, Debug)]
pub struct CameraFrame {
    /// Rig index of the camera (launch-config order).
    pub camera: usize,
    pub stamp_ns: i64,
    pub pose: Pose,
    /// ERP RGB in [0, 1].
    pub rgb: ImageF32,
    /// Dynamic mask, 1 channel, the panorama's size.
    pub mask: ImageF32,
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
    /// Dynamic-mask settings (`None`: `DynamicMaskParams::for_width` of the first frame,
    /// with a causal window of 9 frames).
    pub masks: Option<DynamicMaskParams>,
}

/// One camera's ingest: validation, order, masks.
pub struct CameraIngest {
    cfg: IngestConfig,
    masks: Option<CausalMasks>,
    check: FrameCheck,
    /// Frames waiting for their mask (the first two), oldest first.
    waiting: VecDeque<(i64, Pose, ImageF32)>,
    refused: u64,
}

impl CameraIngest {
    pub fn new(cfg: IngestConfig) -> Self {
        Self {
            check: FrameCheck::new(cfg.fixed_pose),
            cfg,
            masks: None,
            waiting: VecDeque::new(),
            refused: 0,
        }
    }

    pub fn name(&self) -> &str {
        &self.cfg.name
    }

    /// Frames refused so far.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// A raw `sensor_msgs/Image` (rgb8, bgr8, rgba8, bgra8, mono8).
    pub fn push_image(
        &mut self,
        stamp_ns: i64,
        msg: &Image,
        pose: Option<Pose>,
    ) -> Result<Vec<CameraFrame>, IngestNodeError> {
        let rgb = self.check(image_to_rgb(msg).map_err(|e| e.to_string()))?;
        self.push(stamp_ns, rgb, pose)
    }

    /// A `sensor_msgs/CompressedImage` (png or jpeg).
    pub fn push_compressed(
        &mut self,
        stamp_ns: i64,
        msg: &CompressedImage,
        pose: Option<Pose>,
    ) -> Result<Vec<CameraFrame>, IngestNodeError> {
        let rgb = self.check(compressed_to_rgb(msg).map_err(|e| e.to_string()))?;
        self.push(stamp_ns, rgb, pose)
    }

    /// A decoded panorama. Returns the frames now ready (none for the first two, which
    /// wait for a third to mask against; then one per frame).
    pub fn push(
        &mut self,
        stamp_ns: i64,
        rgb: ImageF32,
        pose: Option<Pose>,
    ) -> Result<Vec<CameraFrame>, IngestNodeError> {
        let checked = self.check.accept(stamp_ns, &rgb, pose);
        let pose = self.check(checked)?;
        let masks = match &mut self.masks {
            Some(m) => m,
            None => {
                let params = self.cfg.masks.unwrap_or(DynamicMaskParams {
                    window: Some(9),
                    ..DynamicMaskParams::for_width(rgb.width)
                });
                let m = CausalMasks::new(params).map_err(|source| IngestNodeError::Mask {
                    camera: self.cfg.name.clone(),
                    source,
                })?;
                self.masks.insert(m)
            }
        };
        let ready = masks
            .push(rgb.clone())
            .map_err(|source| IngestNodeError::Mask {
                camera: self.cfg.name.clone(),
                source,
            })?;
        self.waiting.push_back((stamp_ns, pose, rgb));
        let n = ready.len().min(self.waiting.len());
        Ok(ready
            .into_iter()
            .take(n)
            .filter_map(|mask| {
                let (stamp_ns, pose, rgb) = self.waiting.pop_front()?;
                Some(CameraFrame {
                    camera: self.cfg.index,
                    stamp_ns,
                    pose,
                    rgb,
                    mask,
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
        }
    }

    fn frame(v: f32) -> ImageF32 {
        let mut f = ImageF32::new(16, 8, 3);
        f.data.fill(v);
        f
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
        let err = |r: Result<Vec<CameraFrame>, IngestNodeError>| match r {
            Err(e) => e.to_string(),
            Ok(v) => panic!("accepted {} frames", v.len()),
        };
        let e = err(ing.push(30, frame(0.5), None));
        assert!(e.contains("cam0") && e.contains("duplicate"), "{e}");
        assert!(err(ing.push(25, frame(0.5), None)).contains("out of order"));
        assert!(err(ing.push(40, ImageF32::new(16, 16, 3), None)).contains("equirectangular"));
        assert!(err(ing.push(40, ImageF32::new(32, 16, 3), None)).contains("first was 16x8"));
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
        assert!(err(no_pose.push(1, frame(0.5), None)).contains("no pose"));
    }
}

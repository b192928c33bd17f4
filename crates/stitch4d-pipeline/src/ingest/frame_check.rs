//! Owns the checks every camera frame passes before use, live (the ingest node), offline
//! (the training reader of scene bags) and in the recording import: one rule set, so a
//! frame refused by one is refused by all.

use crate::geometry::Pose;
use crate::img::ImageF32;

/// The checks every camera frame passes before use, live and offline (the recording
/// import runs the same ones): stamps strictly increasing per camera, a 2:1
/// equirectangular RGB panorama of a fixed size, finite pixels, a finite unit-quaternion
/// pose (or the configured fixed pose).
#[derive(Clone, Debug, Default)]
pub struct FrameCheck {
    /// The pose used when a frame brings none.
    pub fixed_pose: Option<Pose>,
    /// (width, height) of the stream, fixed by its first accepted frame.
    size: Option<(usize, usize)>,
    /// (width, height) and where it was declared (e.g. `/scene/info`), when known up front.
    declared: Option<(usize, usize, String)>,
    last_stamp: Option<i64>,
}

impl FrameCheck {
    pub fn new(fixed_pose: Option<Pose>) -> Self {
        Self {
            fixed_pose,
            size: None,
            declared: None,
            last_stamp: None,
        }
    }

    /// Every frame must be `width` × `height`, as `source` (e.g. `/scene/info`) declares.
    pub fn declared_size(mut self, width: usize, height: usize, source: &str) -> Self {
        self.declared = Some((width, height, source.to_string()));
        self
    }

    /// Checks a frame; an accepted frame becomes the stream's newest (its stamp and size
    /// are what the next frame is held to). Returns the pose to use.
    pub fn accept(
        &mut self,
        stamp_ns: i64,
        rgb: &ImageF32,
        pose: Option<Pose>,
    ) -> Result<Pose, String> {
        let pose = self.validate(stamp_ns, rgb, pose)?;
        self.size = Some((rgb.width, rgb.height));
        self.last_stamp = Some(stamp_ns);
        Ok(pose)
    }

    /// Would a frame of `w` × `h` fit the stream (the limits, 2:1, the declared size, the
    /// stream's size)? The check of [`FrameCheck::accept`] that needs no pixels, for a
    /// caller that can read the size before decoding (a compressed image's header).
    pub fn check_size(&self, w: usize, h: usize) -> Result<(), String> {
        crate::limits::get().check_image(w as u64, h as u64)?;
        if w != 2 * h {
            return Err(format!(
                "panorama {w}x{h} is not equirectangular (width must be twice the height)"
            ));
        }
        if let Some((dw, dh, source)) = &self.declared {
            if (w, h) != (*dw, *dh) {
                return Err(format!("panorama {w}x{h}, {source} declares {dw}x{dh}"));
            }
        }
        if let Some((sw, sh)) = self.size {
            if (w, h) != (sw, sh) {
                return Err(format!(
                    "panorama {w}x{h}, the stream's first was {sw}x{sh} (a camera's size is fixed)"
                ));
            }
        }
        Ok(())
    }

    /// The frame's pose, or why the frame is refused.
    fn validate(&self, stamp_ns: i64, rgb: &ImageF32, pose: Option<Pose>) -> Result<Pose, String> {
        if let Some(last) = self.last_stamp {
            if stamp_ns <= last {
                return Err(format!(
                    "stamp {stamp_ns} ns is not after the previous frame's {last} ns ({})",
                    if stamp_ns == last {
                        "duplicate"
                    } else {
                        "out of order"
                    }
                ));
            }
        }
        let (w, h) = (rgb.width, rgb.height);
        self.check_size(w, h)?;
        if rgb.channels != 3 || rgb.data.len() != w * h * 3 {
            return Err(format!(
                "panorama {w}x{h} has {} channels / {} values (RGB expected)",
                rgb.channels,
                rgb.data.len()
            ));
        }
        if rgb.data.iter().any(|v| !v.is_finite()) {
            return Err("panorama has non-finite pixel values".into());
        }
        let pose = pose.or(self.fixed_pose).ok_or_else(|| {
            "no pose: the frame brings none and the config gives no fixed pose".to_string()
        })?;
        // the one validation of poses from outside (finite, unit quaternion, renormalised)
        let q = pose.rotation;
        let pose = Pose::try_from_parts([q.x, q.y, q.z, q.w], pose.translation.to_array())
            .map_err(|e| format!("pose refused: {e}"))?;
        crate::limits::get()
            .check_position(pose.translation.to_array())
            .map_err(|e| format!("pose refused: {e}"))?;
        Ok(pose)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{DQuat, DVec3};

    fn frame() -> ImageF32 {
        let mut f = ImageF32::new(16, 8, 3);
        f.data.fill(0.5);
        f
    }

    #[test]
    fn a_camera_beyond_the_scene_radius_is_refused_and_the_stream_goes_on() {
        let mut c = FrameCheck::new(None);
        let far = Pose::new(DQuat::IDENTITY, DVec3::new(1e12, 0.0, 0.0));
        let e = c.accept(10, &frame(), Some(far)).unwrap_err();
        assert!(e.contains("beyond the scene radius of 100000 m"), "{e}");
        // the refused frame did not move the stream: the next good one is taken
        let near = Pose::new(DQuat::IDENTITY, DVec3::new(50.0, 2.0, 2.5));
        assert!(c.accept(10, &frame(), Some(near)).is_ok());
    }

    #[test]
    fn the_size_check_needs_no_pixels() {
        let mut c = FrameCheck::new(Some(Pose::new(DQuat::IDENTITY, DVec3::ZERO)));
        assert!(c.check_size(16, 8).is_ok());
        assert!(c
            .check_size(16, 16)
            .unwrap_err()
            .contains("equirectangular"));
        c.accept(1, &frame(), None).unwrap();
        assert!(c
            .check_size(32, 16)
            .unwrap_err()
            .contains("the stream's first was 16x8"));
    }
}

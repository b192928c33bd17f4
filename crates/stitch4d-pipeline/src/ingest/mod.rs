//! Owns the training-side inputs cut from camera panoramas: ERP frame → the 120 perspective
//! views (`PerspectiveObservation`, also for synthetic bridge panoramas), and dynamic-object
//! masks from a static camera's video (`masks`). Does not own decoding or synchronisation of
//! streams (`bag`), depth (`depth`) or view synthesis (`bridge`).
//!
//! Nothing here reads ground truth: masks are estimated from the images alone; `mask_iou`
//! only scores a prediction against a reference someone else supplies (tests, reports).

pub mod frame_check;
pub mod masks;
mod sliding_mode;
#[cfg(test)]
pub(crate) mod test_scene;

pub use frame_check::{
    FrameCheck, GateStep, SizeGate, SizeVerdict, CONFIRM_FRAMES, DEFAULT_MAX_STAMP_JUMP_S,
};
pub use masks::{dynamic_masks, mask_iou, Background, CausalMasks, DynamicMaskParams};

use crate::geometry::{erp_to_pinhole, view_set, PinholeCamera, Pose, ViewSetParams};
use crate::img::ImageF32;
use rayon::prelude::*;

/// Errors from building observations and masks.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum IngestError {
    /// Occurs when an auxiliary image (mask, confidence) does not match the panorama size.
    #[error("{what} is {got_w}x{got_h}x{got_c}, expected {want_w}x{want_h}x{want_c}")]
    SizeMismatch {
        what: String,
        got_w: usize,
        got_h: usize,
        got_c: usize,
        want_w: usize,
        want_h: usize,
        want_c: usize,
    },
    /// Occurs when a panorama is empty or not RGB.
    #[error("invalid panorama: {0}")]
    BadImage(String),
    /// Occurs when mask estimation gets too few frames or bad parameters.
    #[error("invalid mask input: {0}")]
    BadMaskInput(String),
}

/// Checks that `img` is `w`×`h`×`c`.
pub(crate) fn check_size(
    what: &str,
    img: &ImageF32,
    w: usize,
    h: usize,
    c: usize,
) -> Result<(), IngestError> {
    if img.width != w || img.height != h || img.channels != c || img.data.len() != w * h * c {
        return Err(IngestError::SizeMismatch {
            what: what.to_string(),
            got_w: img.width,
            got_h: img.height,
            got_c: img.channels,
            want_w: w,
            want_h: h,
            want_c: c,
        });
    }
    Ok(())
}

/// One panorama as the training path sees it: image, pose and optional per-pixel layers.
#[derive(Clone, Debug)]
pub struct ErpObservation {
    /// `T_world_cam` of the panorama's body frame.
    pub pose: Pose,
    /// Camera location index (real cameras first; bridges get their own indices).
    pub location: usize,
    pub frame: usize,
    /// Scene time in seconds.
    pub time: f64,
    /// RGB in [0, 1].
    pub image: ImageF32,
    /// Dynamic-object mask (1 = dynamic), same size, 1 channel.
    pub mask: Option<ImageF32>,
    /// True for panoramas synthesized by `bridge`.
    pub synthetic: bool,
    /// Per-pixel confidence in [0, 1] (synthesized views), 1 channel.
    pub confidence: Option<ImageF32>,
}

/// One perspective training view cut from a panorama (an engine observation's source).
#[derive(Clone, Debug)]
pub struct PerspectiveObservation {
    pub camera: PinholeCamera,
    pub location: usize,
    pub frame: usize,
    pub time: f64,
    pub image: ImageF32,
    pub mask: Option<ImageF32>,
    pub synthetic: bool,
    pub confidence: Option<ImageF32>,
    /// Index of the view in the 120-view set (`geometry::view_set`).
    pub view_index: usize,
}

/// Cuts a panorama into the 120 perspective views of `params` (colour bilinear; mask and
/// confidence nearest so that mask values stay in {0, 1}).
pub fn perspective_views(
    obs: &ErpObservation,
    params: &ViewSetParams,
) -> Result<Vec<PerspectiveObservation>, IngestError> {
    let (w, h) = (obs.image.width, obs.image.height);
    if w == 0 || h == 0 {
        return Err(IngestError::BadImage("empty panorama".into()));
    }
    if obs.image.channels != 3 || obs.image.data.len() != w * h * 3 {
        return Err(IngestError::BadImage(format!(
            "expected RGB {w}x{h}, got {} channels / {} samples",
            obs.image.channels,
            obs.image.data.len()
        )));
    }
    if let Some(m) = &obs.mask {
        check_size("dynamic mask", m, w, h, 1)?;
    }
    if let Some(c) = &obs.confidence {
        check_size("confidence", c, w, h, 1)?;
    }
    if params.size == 0 {
        return Err(IngestError::BadImage("view size 0".into()));
    }
    let views = view_set(params);
    Ok(views
        .par_iter()
        .map(|v| PerspectiveObservation {
            camera: v.camera(&obs.pose),
            location: obs.location,
            frame: obs.frame,
            time: obs.time,
            image: erp_to_pinhole(&obs.image, v.rotation, &v.intrinsics, false),
            mask: obs
                .mask
                .as_ref()
                .map(|m| erp_to_pinhole(m, v.rotation, &v.intrinsics, true)),
            synthetic: obs.synthetic,
            confidence: obs
                .confidence
                .as_ref()
                .map(|c| erp_to_pinhole(c, v.rotation, &v.intrinsics, true)),
            view_index: v.index,
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::test_scene::TestScene;
    use super::*;
    use crate::geometry::Erp;
    use glam::DVec3;

    #[test]
    fn views_match_direct_pinhole_render() {
        let scene = TestScene::street(true);
        let pose = Pose::look_along(DVec3::new(0.0, 0.0, 2.0), DVec3::X);
        let r = scene.render_erp(&pose, 0.0, Erp::new(512, 256), 1);
        let obs = ErpObservation {
            pose,
            location: 1,
            frame: 3,
            time: 0.3,
            image: r.rgb,
            mask: Some(r.mask.clone()),
            synthetic: false,
            confidence: None,
        };
        let params = ViewSetParams {
            size: 24,
            ..Default::default()
        };
        let views = perspective_views(&obs, &params).unwrap();
        assert_eq!(views.len(), 120);
        assert!(views.iter().all(|v| v.location == 1 && v.frame == 3));
        // The mask in a view equals the mask ray-cast through that view's own pixels.
        let mut agree = 0usize;
        let mut total = 0usize;
        for v in views.iter().step_by(5) {
            let m = v.mask.as_ref().unwrap();
            for y in 0..24 {
                for x in 0..24 {
                    let d = v.camera.world_ray(x as f64 + 0.5, y as f64 + 0.5);
                    let dy = scene.trace(v.camera.centre(), d, 0.0).is_some_and(|h| h.2);
                    total += 1;
                    agree += usize::from((m.get(x, y, 0) > 0.5) == dy);
                }
            }
        }
        // Nearest-neighbour resampling at 512×256 differs only at object borders.
        assert!(agree as f64 / total as f64 > 0.98, "{agree}/{total}");
    }

    #[test]
    fn bad_sizes_are_errors() {
        let obs = ErpObservation {
            pose: Pose::IDENTITY,
            location: 0,
            frame: 0,
            time: 0.0,
            image: ImageF32::new(8, 4, 3),
            mask: Some(ImageF32::new(8, 3, 1)),
            synthetic: false,
            confidence: None,
        };
        let e = perspective_views(&obs, &ViewSetParams::default()).unwrap_err();
        assert!(matches!(e, IngestError::SizeMismatch { .. }), "{e}");
        let obs2 = ErpObservation {
            image: ImageF32::new(8, 4, 1),
            mask: None,
            ..obs
        };
        assert!(matches!(
            perspective_views(&obs2, &ViewSetParams::default()),
            Err(IngestError::BadImage(_))
        ));
    }
}

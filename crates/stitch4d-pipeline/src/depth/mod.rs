//! Owns per-camera depth for one synchronized frame set: the `DepthProvider` trait, the
//! default cross-location spherical plane-sweep stereo with a ground-plane prior
//! (`SphericalSweepStereo`, needs no weights), a user-supplied monocular ONNX model aligned
//! per cube face to that stereo (`OnnxMonoDepth`), the ground-truth provider used only as an
//! upper bound in evaluations (`GroundTruthDepth`), the ground-and-far-sphere prior
//! (`prior`), and depth error metrics (AbsRel, δ<1.25).
//! Does not own images, masks (`ingest`) or view synthesis (`bridge`).
//!
//! All depth maps are ERP *range* maps (metres along the ray), the panorama's size, one
//! channel; confidence maps are in [0, 1].

pub mod background;
pub mod mono;
pub mod prior;
pub mod stereo;

pub use mono::{MonoError, MonoParams, OnnxMonoDepth};
pub use prior::{FilledByPrior, GroundSphereDepth};
pub use stereo::{SphericalSweepStereo, StereoParams};

use crate::geometry::{Erp, Pose};
use crate::img::ImageF32;

/// Errors from depth providers and metrics.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DepthError {
    /// Occurs when an input image or map has the wrong size or channel count.
    #[error("{what}: got {got_w}x{got_h}x{got_c}, expected {want_w}x{want_h}x{want_c}")]
    SizeMismatch {
        what: String,
        got_w: usize,
        got_h: usize,
        got_c: usize,
        want_w: usize,
        want_h: usize,
        want_c: usize,
    },
    /// Occurs when the frame set is unusable (no cameras, bad parameters, …).
    #[error("invalid depth input: {0}")]
    BadInput(String),
    /// Occurs when the ground-truth provider holds a different number of maps than cameras.
    #[error("ground-truth provider has {have} maps for {want} cameras")]
    CountMismatch { have: usize, want: usize },
    /// Occurs when the monocular ONNX provider fails (model contract, inference, alignment).
    #[error(transparent)]
    Mono(Box<mono::MonoError>),
}

pub(crate) fn check_size(
    what: &str,
    img: &ImageF32,
    w: usize,
    h: usize,
    c: usize,
) -> Result<(), DepthError> {
    if img.width != w || img.height != h || img.channels != c || img.data.len() != w * h * c {
        return Err(DepthError::SizeMismatch {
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

/// One camera of a synchronized frame set, as the training path has it (no ground truth).
#[derive(Clone, Debug)]
pub struct DepthCamera {
    /// `T_world_cam` of the panorama body frame.
    pub pose: Pose,
    /// ERP RGB in [0, 1].
    pub image: ImageF32,
    /// Estimated dynamic mask (1 = dynamic) from `ingest::dynamic_masks`; dynamic pixels
    /// take no part in stereo matching (their partner image shows them elsewhere).
    pub dynamic_mask: Option<ImageF32>,
    /// Known height of the camera centre above a flat ground (metres), e.g. from the
    /// mounting survey; enables the ground-plane prior. The ground is the world plane
    /// z = pose.z − height.
    pub height_above_ground: Option<f64>,
}

/// An earlier synchronized frame set of the same cameras at the same poses (the rig is
/// static): one image and optional dynamic mask per camera, in `DepthInputs::cameras`
/// order. Lets a provider aggregate matching cost over time on static pixels.
#[derive(Clone, Debug)]
pub struct EarlierFrame {
    pub images: Vec<ImageF32>,
    pub dynamic_masks: Vec<Option<ImageF32>>,
}

/// The inputs of one frame set: every camera's panorama at the same time.
#[derive(Clone, Debug)]
pub struct DepthInputs {
    pub cameras: Vec<DepthCamera>,
    /// Earlier frame sets of the same cameras, newest first (may be empty; providers
    /// that do not aggregate over time ignore them).
    pub earlier: Vec<EarlierFrame>,
    /// The set's frame index in its clip, when the caller knows it: a per-frame
    /// reference (an evaluation harness's ground-truth upper bound) looks its maps up by
    /// it; estimators ignore it.
    pub frame_index: Option<usize>,
}

impl DepthInputs {
    /// Checks that all cameras share one ERP size and masks match it; returns that size.
    pub fn validate(&self) -> Result<Erp, DepthError> {
        let first = self
            .cameras
            .first()
            .ok_or_else(|| DepthError::BadInput("no cameras".into()))?;
        let (w, h) = (first.image.width, first.image.height);
        if w < 4 || h < 2 {
            return Err(DepthError::BadInput(format!("panorama too small: {w}x{h}")));
        }
        for (i, c) in self.cameras.iter().enumerate() {
            check_size(&format!("camera {i} image"), &c.image, w, h, 3)?;
            if let Some(m) = &c.dynamic_mask {
                check_size(&format!("camera {i} dynamic mask"), m, w, h, 1)?;
            }
            if let Some(hg) = c.height_above_ground {
                if !(hg.is_finite() && hg > 0.0) {
                    return Err(DepthError::BadInput(format!(
                        "camera {i}: height above ground must be > 0, got {hg}"
                    )));
                }
            }
        }
        let ncam = self.cameras.len();
        for (t, e) in self.earlier.iter().enumerate() {
            if e.images.len() != ncam || e.dynamic_masks.len() != ncam {
                return Err(DepthError::BadInput(format!(
                    "earlier frame {t}: {} images and {} masks for {ncam} cameras",
                    e.images.len(),
                    e.dynamic_masks.len()
                )));
            }
            for (i, img) in e.images.iter().enumerate() {
                check_size(&format!("earlier frame {t} camera {i} image"), img, w, h, 3)?;
            }
            for (i, m) in e.dynamic_masks.iter().enumerate() {
                if let Some(m) = m {
                    check_size(&format!("earlier frame {t} camera {i} mask"), m, w, h, 1)?;
                }
            }
        }
        Ok(Erp::new(w, h))
    }
}

/// A range map with its per-pixel confidence in [0, 1] (1 = trusted).
#[derive(Clone, Debug)]
pub struct DepthMap {
    pub range: ImageF32,
    pub confidence: ImageF32,
}

/// Something that turns a frame set into per-camera ERP range maps: the one depth
/// interface of the pipeline, the method's training-set builder, the bridge node and the
/// evaluation (its ground-truth upper bound is a provider too).
pub trait DepthProvider: Send + Sync {
    /// Name for logs and reports.
    fn name(&self) -> String;

    /// How many earlier frame sets `estimate_with_confidence` can use
    /// (`DepthInputs::earlier`); callers keep at most this many.
    fn history_frames(&self) -> usize {
        0
    }

    /// Range maps and confidences, one per camera, in input order.
    fn estimate_with_confidence(&self, inputs: &DepthInputs) -> Result<Vec<DepthMap>, DepthError>;

    /// Range maps only, one per camera, in input order.
    fn estimate(&self, inputs: &DepthInputs) -> Result<Vec<ImageF32>, DepthError> {
        Ok(self
            .estimate_with_confidence(inputs)?
            .into_iter()
            .map(|d| d.range)
            .collect())
    }
}

/// Ground-truth range maps handed in by an evaluation harness (e.g. the scene generator's
/// `/gt/depth`). An **upper bound only**: it must never feed a reported training result,
/// since the method's protocol uses estimated depth for every compared method.
#[derive(Clone, Debug)]
pub struct GroundTruthDepth {
    maps: Vec<ImageF32>,
    /// Range written for non-finite (sky) pixels, so that warping stays finite.
    pub sky_range: f32,
}

impl GroundTruthDepth {
    pub fn new(maps: Vec<ImageF32>, sky_range: f32) -> Self {
        Self { maps, sky_range }
    }
}

impl DepthProvider for GroundTruthDepth {
    fn name(&self) -> String {
        "ground-truth (upper bound)".into()
    }

    fn estimate_with_confidence(&self, inputs: &DepthInputs) -> Result<Vec<DepthMap>, DepthError> {
        let erp = inputs.validate()?;
        if self.maps.len() != inputs.cameras.len() {
            return Err(DepthError::CountMismatch {
                have: self.maps.len(),
                want: inputs.cameras.len(),
            });
        }
        self.maps
            .iter()
            .enumerate()
            .map(|(i, m)| {
                check_size(
                    &format!("ground-truth map {i}"),
                    m,
                    erp.width,
                    erp.height,
                    1,
                )?;
                let mut range = m.clone();
                for v in &mut range.data {
                    if !v.is_finite() || *v <= 0.0 {
                        *v = self.sky_range;
                    }
                }
                Ok(DepthMap {
                    range,
                    confidence: ImageF32 {
                        width: erp.width,
                        height: erp.height,
                        channels: 1,
                        data: vec![1.0; erp.width * erp.height],
                    },
                })
            })
            .collect()
    }
}

/// Range to a flat ground plane z = `ground_z` along the world direction `d_world`
/// (unit) from `origin`; `None` at or above the horizon (d_z ≥ −`min_down`).
/// For a level camera at height h this is h / sin(−θ).
pub fn ground_range(origin_z: f64, ground_z: f64, d_world_z: f64, min_down: f64) -> Option<f64> {
    let h = origin_z - ground_z;
    if h <= 0.0 || d_world_z >= -min_down {
        return None;
    }
    Some(h / -d_world_z)
}

/// The ground-plane range map of one camera (∞ at and above the horizon).
pub fn ground_prior_map(pose: &Pose, erp: Erp, height_above_ground: f64) -> ImageF32 {
    let mut out = ImageF32::new(erp.width, erp.height, 1);
    for v in 0..erp.height {
        for u in 0..erp.width {
            let d = pose.transform_vector(erp.pixel_dir(u, v));
            let z = pose.translation.z;
            let r = ground_range(z, z - height_above_ground, d.z, 1e-6).unwrap_or(f64::INFINITY);
            out.set(u, v, 0, r as f32);
        }
    }
    out
}

/// Depth errors over valid pixels: reference finite, > 0 and ≤ `max_range` (sky and
/// far-away clutter excluded), and `region` (if given) > 0.5.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthErrors {
    /// mean |d̂ − d| / d.
    pub abs_rel: f64,
    /// Fraction with max(d̂/d, d/d̂) < 1.25.
    pub delta1: f64,
    /// Number of pixels scored.
    pub count: usize,
}

/// AbsRel and δ<1.25 of `pred` against `reference` (Eigen et al. 2014 definitions).
pub fn depth_errors(
    pred: &ImageF32,
    reference: &ImageF32,
    region: Option<&ImageF32>,
    max_range: f32,
) -> Result<DepthErrors, DepthError> {
    check_size("reference depth", reference, pred.width, pred.height, 1)?;
    check_size(
        "predicted depth",
        pred,
        reference.width,
        reference.height,
        1,
    )?;
    if let Some(r) = region {
        check_size("region", r, pred.width, pred.height, 1)?;
    }
    let (mut sum, mut good, mut n) = (0.0f64, 0usize, 0usize);
    for i in 0..pred.data.len() {
        let (p, g) = (pred.data[i], reference.data[i]);
        if !(g.is_finite() && g > 0.0 && g <= max_range) {
            continue;
        }
        if region.is_some_and(|r| r.data[i] <= 0.5) {
            continue;
        }
        let p = if p.is_finite() && p > 0.0 {
            p
        } else {
            max_range
        };
        sum += ((p - g).abs() / g) as f64;
        good += usize::from((p / g).max(g / p) < 1.25);
        n += 1;
    }
    if n == 0 {
        return Err(DepthError::BadInput(
            "no valid reference pixels to score".into(),
        ));
    }
    Ok(DepthErrors {
        abs_rel: sum / n as f64,
        delta1: good as f64 / n as f64,
        count: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ingest::test_scene::TestScene;
    use glam::DVec3;

    #[test]
    fn ground_prior_is_exact_on_flat_ground() {
        // Scene with no boxes: only the ground plane z = 0.
        let scene = TestScene {
            statics: vec![],
            car: None,
            car_velocity: DVec3::ZERO,
        };
        let pose = Pose::look_along(DVec3::new(3.0, -1.0, 1.7), DVec3::new(1.0, 0.3, 0.0));
        let erp = Erp::new(64, 32);
        let r = scene.render_erp(&pose, 0.0, erp, 1);
        let prior = ground_prior_map(&pose, erp, 1.7);
        let mut n = 0;
        for i in 0..prior.data.len() {
            let (p, g) = (prior.data[i], r.range.data[i]);
            if g.is_finite() {
                assert!((p - g).abs() / g < 1e-5, "pixel {i}: prior {p} vs {g}");
                n += 1;
            } else {
                assert!(p.is_infinite());
            }
        }
        assert_eq!(n, 32 * 64 / 2);
        let e = depth_errors(&prior, &r.range, None, 1e4).unwrap();
        assert!(e.abs_rel < 1e-5 && e.delta1 == 1.0);
    }

    #[test]
    fn metrics_and_gt_provider() {
        let g = ImageF32::from_vec(4, 1, 1, vec![1.0, 2.0, f32::INFINITY, 4.0]).unwrap();
        let p = ImageF32::from_vec(4, 1, 1, vec![1.5, 2.0, 3.0, 4.0]).unwrap();
        let e = depth_errors(&p, &g, None, 100.0).unwrap();
        assert_eq!(e.count, 3);
        assert!((e.abs_rel - 0.5 / 3.0).abs() < 1e-9);
        assert!((e.delta1 - 2.0 / 3.0).abs() < 1e-9);
        let inputs = DepthInputs {
            frame_index: None,
            earlier: Vec::new(),
            cameras: vec![DepthCamera {
                pose: Pose::IDENTITY,
                image: ImageF32::new(4, 2, 3),
                dynamic_mask: None,
                height_above_ground: None,
            }],
        };
        let gt = GroundTruthDepth::new(vec![ImageF32::new(4, 2, 1)], 500.0);
        let out = gt.estimate(&inputs).unwrap();
        assert!(
            out[0].data.iter().all(|v| *v == 500.0),
            "zeros are replaced"
        );
        let mut bad = inputs.clone();
        bad.cameras[0].dynamic_mask = Some(ImageF32::new(4, 3, 1));
        assert!(matches!(
            bad.validate(),
            Err(DepthError::SizeMismatch { .. })
        ));
        bad.cameras[0].dynamic_mask = None;
        bad.cameras[0].height_above_ground = Some(-1.0);
        assert!(matches!(bad.validate(), Err(DepthError::BadInput(_))));
        assert!(DepthInputs {
            frame_index: None,
            cameras: vec![],
            earlier: vec![]
        }
        .validate()
        .is_err());
        let mut bad = inputs.clone();
        bad.earlier.push(EarlierFrame {
            images: vec![ImageF32::new(4, 2, 3)],
            dynamic_masks: vec![],
        });
        assert!(matches!(bad.validate(), Err(DepthError::BadInput(_))));
        bad.earlier[0]
            .dynamic_masks
            .push(Some(ImageF32::new(2, 2, 1)));
        assert!(matches!(
            bad.validate(),
            Err(DepthError::SizeMismatch { .. })
        ));
        let bad_params = SphericalSweepStereo::new(StereoParams {
            num_paths: 5,
            ..Default::default()
        });
        assert!(bad_params.estimate(&inputs).is_err());
        let two = GroundTruthDepth::new(vec![], 500.0);
        assert!(matches!(
            two.estimate(&inputs),
            Err(DepthError::CountMismatch { .. })
        ));
    }
}

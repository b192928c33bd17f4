//! Owns the geometric depth prior that needs neither images nor ground truth: a flat
//! ground below each camera and a far sphere around it (`GroundSphereDepth`), and the
//! same prior as the fill of another provider's holes (`FilledByPrior`). The fitting
//! benchmark (`eval::fit`) initialises from them; the training set of a method never
//! does unless asked.
//!
//! Rule (per ERP pixel, world direction d of unit length, camera height h above the
//! ground when known): a ray going down (d_z < 0) ends on the ground at range h / (−d_z)
//! unless the far sphere of radius R comes first; every other ray ends on the sphere, at R.

use super::{DepthError, DepthInputs, DepthMap, DepthProvider};
use crate::img::ImageF32;

/// Rays closer to the horizon than this (|d_z|) miss the ground.
const MIN_DOWN: f64 = 1e-6;

/// The ground-and-far-sphere prior (module docs), confidence 1 everywhere.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroundSphereDepth {
    /// Radius R of the far sphere (m).
    pub far_m: f64,
}

impl GroundSphereDepth {
    fn check(&self) -> Result<(), DepthError> {
        if self.far_m.is_finite() && self.far_m > 0.0 {
            Ok(())
        } else {
            Err(DepthError::BadInput(format!(
                "ground-sphere prior: far sphere radius {} m must be > 0",
                self.far_m
            )))
        }
    }
}

impl DepthProvider for GroundSphereDepth {
    fn name(&self) -> String {
        "ground-sphere".into()
    }

    fn estimate_with_confidence(&self, inputs: &DepthInputs) -> Result<Vec<DepthMap>, DepthError> {
        self.check()?;
        let erp = inputs.validate()?;
        Ok(inputs
            .cameras
            .iter()
            .map(|c| {
                let mut range = ImageF32::new(erp.width, erp.height, 1);
                let h = c.height_above_ground.unwrap_or(0.0);
                for v in 0..erp.height {
                    for u in 0..erp.width {
                        let d = c.pose.rotation * erp.pixel_dir(u, v);
                        let r = if h > 0.0 && d.z < -MIN_DOWN {
                            (h / -d.z).min(self.far_m)
                        } else {
                            self.far_m
                        };
                        range.data[v * erp.width + u] = r as f32;
                    }
                }
                let mut confidence = ImageF32::new(erp.width, erp.height, 1);
                confidence.data.fill(1.0);
                DepthMap { range, confidence }
            })
            .collect())
    }
}

/// Another provider's maps with their holes filled by the prior: a pixel with no usable
/// range (not finite, ≤ 0) or one past the prior's (beyond the far sphere, or below the
/// ground) takes the prior's range with confidence 1; every other pixel keeps its range
/// and confidence.
pub struct FilledByPrior<P> {
    pub inner: P,
    pub prior: GroundSphereDepth,
}

impl<P: DepthProvider> DepthProvider for FilledByPrior<P> {
    fn name(&self) -> String {
        format!(
            "{}, holes filled by ground-sphere ({} m)",
            self.inner.name(),
            self.prior.far_m
        )
    }

    fn history_frames(&self) -> usize {
        self.inner.history_frames()
    }

    fn estimate_with_confidence(&self, inputs: &DepthInputs) -> Result<Vec<DepthMap>, DepthError> {
        let mut maps = self.inner.estimate_with_confidence(inputs)?;
        let prior = self.prior.estimate_with_confidence(inputs)?;
        if maps.len() != prior.len() {
            return Err(DepthError::CountMismatch {
                have: maps.len(),
                want: prior.len(),
            });
        }
        for (m, p) in maps.iter_mut().zip(&prior) {
            let n = p.range.data.len();
            if m.range.data.len() != n || m.confidence.data.len() != n {
                return Err(DepthError::BadInput(format!(
                    "{}: a map of {} px for panoramas of {n}",
                    self.inner.name(),
                    m.range.data.len()
                )));
            }
            for ((r, c), &pr) in m
                .range
                .data
                .iter_mut()
                .zip(m.confidence.data.iter_mut())
                .zip(&p.range.data)
            {
                if !(r.is_finite() && *r > 0.0) || *r > pr {
                    *r = pr;
                    *c = 1.0;
                }
            }
        }
        Ok(maps)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::depth::DepthCamera;
    use crate::geometry::{Erp, Pose};
    use glam::DVec3;

    fn inputs(height: Option<f64>) -> DepthInputs {
        DepthInputs {
            frame_index: None,
            earlier: Vec::new(),
            cameras: vec![DepthCamera {
                pose: Pose::look_along(DVec3::new(3.0, -2.0, 2.5), DVec3::X),
                image: ImageF32::new(64, 32, 3),
                dynamic_mask: None,
                height_above_ground: height,
            }],
        }
    }

    /// Every pixel's range ends on the ground plane (z = camera z − h) when its ray goes
    /// down and the ground is nearer than the sphere, else on the sphere; no height, no
    /// ground.
    #[test]
    fn ranges_end_on_the_ground_or_the_far_sphere() {
        let far = 20.0;
        let inp = inputs(Some(2.5));
        let pose = inp.cameras[0].pose;
        let m = GroundSphereDepth { far_m: far }
            .estimate_with_confidence(&inp)
            .unwrap();
        let erp = Erp::new(64, 32);
        let (mut ground, mut sphere) = (0, 0);
        for v in 0..32 {
            for u in 0..64 {
                let r = m[0].range.data[v * 64 + u] as f64;
                let end = pose.translation + pose.rotation * erp.pixel_dir(u, v) * r;
                if (r - far).abs() < 1e-4 {
                    sphere += 1;
                } else {
                    assert!(end.z.abs() < 1e-3, "pixel ({u},{v}) ends at z {}", end.z);
                    assert!(r < far);
                    ground += 1;
                }
                assert_eq!(m[0].confidence.data[v * 64 + u], 1.0);
            }
        }
        assert!(
            ground > 300 && sphere > 900,
            "{ground} ground, {sphere} sphere"
        );
        let flat = GroundSphereDepth { far_m: far }
            .estimate_with_confidence(&inputs(None))
            .unwrap();
        assert!(flat[0].range.data.iter().all(|&r| r == far as f32));
        assert!(GroundSphereDepth { far_m: f64::NAN }
            .estimate_with_confidence(&inp)
            .is_err());
    }

    struct Holes;
    impl DepthProvider for Holes {
        fn name(&self) -> String {
            "holes".into()
        }
        fn estimate_with_confidence(&self, inp: &DepthInputs) -> Result<Vec<DepthMap>, DepthError> {
            let mut range = ImageF32::new(64, 32, 1);
            let mut confidence = ImageF32::new(64, 32, 1);
            for (i, (r, c)) in range
                .data
                .iter_mut()
                .zip(confidence.data.iter_mut())
                .enumerate()
            {
                (*r, *c) = match i % 4 {
                    0 => (f32::NAN, 0.0),
                    1 => (-1.0, 0.3),
                    2 => (1e6, 0.9),
                    _ => (0.5, 0.25),
                };
            }
            Ok(vec![DepthMap { range, confidence }; inp.cameras.len()])
        }
    }

    /// Holes and ranges past the prior take the prior's range at confidence 1; a usable
    /// range keeps its value and its confidence.
    #[test]
    fn holes_take_the_prior_and_usable_ranges_stay() {
        let inp = inputs(Some(2.5));
        let prior = GroundSphereDepth { far_m: 20.0 };
        let want = prior.estimate_with_confidence(&inp).unwrap();
        let got = FilledByPrior {
            inner: Holes,
            prior,
        }
        .estimate_with_confidence(&inp)
        .unwrap();
        for i in 0..64 * 32 {
            let (r, c) = (got[0].range.data[i], got[0].confidence.data[i]);
            if i % 4 == 3 {
                assert_eq!((r, c), (0.5, 0.25), "pixel {i}");
            } else {
                assert_eq!((r, c), (want[0].range.data[i], 1.0), "pixel {i}");
            }
        }
    }
}

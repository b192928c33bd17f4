//! Evaluation viewpoints, following U-S4D's protocol: "trajectory interpolation" views at
//! 1 m intervals strictly between neighbouring cameras (poses never seen in training), and
//! "seen" views at the camera locations. Each gets `headings` evenly spaced yaw angles
//! (default 4: forward along the street, left, backward, right) at camera height.

use super::Scene;
use crate::geometry::{Pinhole, PinholeCamera, Pose};
use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};

/// Which evaluation condition a viewpoint belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EvalCondition {
    /// Between cameras (novel positions).
    Trajectory,
    /// At a camera location (novel views of seen positions).
    Seen,
}

/// Intrinsics and heading count of the evaluation views.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EvalParams {
    /// Square image side in pixels (default 128).
    pub size: usize,
    /// Horizontal field of view in degrees (default 90).
    pub fov_deg: f64,
    /// Headings per viewpoint, evenly spaced in yaw starting along the street (default 4).
    pub headings: usize,
}

impl Default for EvalParams {
    fn default() -> Self {
        Self {
            size: 128,
            fov_deg: 90.0,
            headings: 4,
        }
    }
}

/// One evaluation camera.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalViewpoint {
    pub condition: EvalCondition,
    /// Trajectory: segment index i (between camera i and i + 1). Seen: camera index.
    pub segment: usize,
    /// Metres from camera `segment` along the street (0 for seen views).
    pub offset_m: f64,
    /// Heading index in 0..headings (0 = along the street, counter-clockwise).
    pub heading: usize,
    pub camera: PinholeCamera,
}

/// `forward` turned counter-clockwise by `k / n` of a full turn; quarter turns are exact.
fn yawed(forward: DVec2, k: usize, n: usize) -> DVec2 {
    let left = DVec2::new(-forward.y, forward.x);
    if (4 * k).is_multiple_of(n) {
        return match (4 * k / n) % 4 {
            0 => forward,
            1 => left,
            2 => -forward,
            _ => -left,
        };
    }
    let a = std::f64::consts::TAU * k as f64 / n as f64;
    forward * a.cos() + left * a.sin()
}

pub(crate) fn viewpoints(scene: &Scene, p: &EvalParams) -> Vec<EvalViewpoint> {
    let sp = scene.params();
    let n = p.headings.max(1);
    let size = p.size.max(1);
    let fov = if p.fov_deg.is_finite() {
        p.fov_deg.clamp(1.0, 179.0)
    } else {
        90.0
    };
    let intr = Pinhole::from_fov(size, size, fov);
    let h = sp.camera_height_m;
    let make = |cond, seg, off: f64, s: f64| {
        let (pos, fwd) = scene.street_point(s);
        (0..n).map(move |k| {
            let d = yawed(fwd, k, n);
            EvalViewpoint {
                condition: cond,
                segment: seg,
                offset_m: off,
                heading: k,
                camera: PinholeCamera {
                    intrinsics: intr,
                    pose: Pose::look_along(DVec3::new(pos.x, pos.y, h), DVec3::new(d.x, d.y, 0.0)),
                },
            }
        })
    };
    let mut out = Vec::new();
    for seg in 0..sp.locations.saturating_sub(1) {
        let s0 = seg as f64 * sp.spacing_m;
        let mut k = 1usize;
        while (k as f64) < sp.spacing_m - 1e-9 {
            out.extend(make(
                EvalCondition::Trajectory,
                seg,
                k as f64,
                s0 + k as f64,
            ));
            k += 1;
        }
    }
    for cam in 0..sp.locations {
        out.extend(make(
            EvalCondition::Seen,
            cam,
            0.0,
            cam as f64 * sp.spacing_m,
        ));
    }
    out
}

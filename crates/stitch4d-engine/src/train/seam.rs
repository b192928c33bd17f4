//! Owns Stitch4D's seam-aware loss terms (DESIGN.md, "Seam-aware loss"):
//!
//! - the view weight β(δ) = 1 + λ_seam·exp(−δ²/2τ²), which scales the reconstruction loss
//!   of a view whose camera is δ metres from the nearest boundary between adjacent camera
//!   locations;
//! - the inter-location consistency loss L_inter = γ(δ)·‖∇Î₁ − ∇Î₂‖₁ with
//!   γ(δ) = exp(−δ²/2τ_inter²), between two renders of the same boundary region from
//!   neighbouring viewpoints, and its gradient with respect to both renders.
//!
//! **Boundary choice.** Between locations A and B (consecutive in the trajectory order)
//! the boundary is the plane through the segment midpoint (A + B)/2 with normal (B − A):
//! the plane that bisects the segment, i.e. the Voronoi face between the two cameras. δ of
//! a camera centre c is |(c − m)·n̂|, the distance to that plane, for the segment nearest
//! to c (see [`boundary_distance`]). (The paper names the boundary but not its geometry; this is the choice.)
//!
//! **Gradient operator.** ∇ is the forward finite difference per channel,
//! (∂ₓI)(x, y) = I(x+1, y) − I(x, y) for x < W−1 and (∂ᵧI)(x, y) = I(x, y+1) − I(x, y) for
//! y < H−1. The norm is the mean absolute value over all M = C·[(W−1)·H + W·(H−1)]
//! difference terms (a mean, like the L1 term of the photometric loss, so the weight does
//! not depend on the image size).
//!
//! The constants (λ_seam, τ, λ_inter, τ_inter) are the method's settings
//! (`method::SeamConfig`), the terms' weights in training are the engine's loss list
//! (`recon::LossTerm`).

use crate::img::ImageF32;
use glam::DVec3;

/// β(δ) = 1 + λ_seam·exp(−δ²/2τ²). `tau` ≤ 0 gives β = 1 (term disabled).
pub fn beta(delta: f64, lambda_seam: f64, tau: f64) -> f64 {
    if tau <= 0.0 || lambda_seam == 0.0 {
        return 1.0;
    }
    1.0 + lambda_seam * (-delta * delta / (2.0 * tau * tau)).exp()
}

/// γ(δ) = exp(−δ²/2τ_inter²). `tau_inter` ≤ 0 gives 0 (term disabled).
pub fn gamma(delta: f64, tau_inter: f64) -> f64 {
    if tau_inter <= 0.0 {
        return 0.0;
    }
    (-delta * delta / (2.0 * tau_inter * tau_inter)).exp()
}

/// A boundary between two adjacent locations: the plane bisecting their segment.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Boundary {
    /// Segment index s (between locations s and s + 1).
    pub segment: usize,
    /// Segment midpoint (a point of the plane).
    pub midpoint: DVec3,
    /// Unit segment direction (the plane normal), from location s to s + 1.
    pub normal: DVec3,
    /// Segment length (metres).
    pub length: f64,
}

impl Boundary {
    /// Signed distance of `p` from the plane (positive on the side of location s + 1).
    pub fn signed_distance(&self, p: DVec3) -> f64 {
        (p - self.midpoint).dot(self.normal)
    }
}

/// The boundaries between consecutive `locations` (trajectory order). Coincident
/// neighbours (zero-length segments) have no defined boundary and are skipped.
pub fn boundaries(locations: &[DVec3]) -> Vec<Boundary> {
    locations
        .windows(2)
        .enumerate()
        .filter_map(|(s, w)| {
            let d = w[1] - w[0];
            let len = d.length();
            (len > 1e-9).then(|| Boundary {
                segment: s,
                midpoint: 0.5 * (w[0] + w[1]),
                normal: d / len,
                length: len,
            })
        })
        .collect()
}

impl Boundary {
    /// Distance of `p` from the segment itself (not its line).
    pub fn segment_distance(&self, p: DVec3) -> f64 {
        let a = self.midpoint - self.normal * (0.5 * self.length);
        let t = (p - a).dot(self.normal).clamp(0.0, self.length);
        p.distance(a + self.normal * t)
    }
}

/// δ: distance of `p` from the boundary plane of the segment nearest to `p` (ties: the
/// smaller plane distance). The planes are infinite, so for a bent trajectory a point must
/// only be measured against its own segment's boundary, not a far segment's plane that
/// happens to pass near it. `f64::INFINITY` when there is no boundary (one location), so
/// that β = 1 and γ = 0 there.
pub fn boundary_distance(p: DVec3, bounds: &[Boundary]) -> f64 {
    let near = bounds
        .iter()
        .map(|b| b.segment_distance(p))
        .fold(f64::INFINITY, f64::min);
    bounds
        .iter()
        .filter(|b| b.segment_distance(p) <= near + 1e-9)
        .map(|b| b.signed_distance(p).abs())
        .fold(f64::INFINITY, f64::min)
}

/// Errors from seam-loss inputs.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SeamError {
    /// Occurs when the two renders differ in shape.
    #[error("renders differ in shape: {a:?} vs {b:?} (width, height, channels)")]
    Shape {
        a: (usize, usize, usize),
        b: (usize, usize, usize),
    },
    /// Occurs when a render is smaller than 2×2 (no differences in one direction).
    #[error("render {w}x{h} is too small for image gradients (need at least 2x2)")]
    TooSmall { w: usize, h: usize },
}

/// Value and gradients of one L_inter pair.
#[derive(Clone, Debug)]
pub struct InterLoss {
    /// weight·‖∇Î₁ − ∇Î₂‖₁ (mean form).
    pub value: f64,
    /// ∂L/∂Î₁, Î₁'s layout.
    pub grad1: Vec<f32>,
    /// ∂L/∂Î₂ (= −∂L/∂Î₁, since L depends on Î₁ − Î₂ only).
    pub grad2: Vec<f32>,
}

/// L = weight·(1/M)·Σ|∇Î₁ − ∇Î₂| over the M = C·[(W−1)·H + W·(H−1)] forward differences in
/// x and y (module docs), and its gradients. The subgradient of |·| at 0 is 0. The backward
/// of a forward difference D is Dᵀ: a term (x+1) − x sends +s to pixel x+1 and −s to
/// pixel x. Used by the engine's L_inter term (weight λ_inter·γ(δ)).
pub fn inter_loss(i1: &ImageF32, i2: &ImageF32, weight: f64) -> Result<InterLoss, SeamError> {
    let sh = |i: &ImageF32| (i.width, i.height, i.channels);
    if sh(i1) != sh(i2) || i1.data.len() != i2.data.len() {
        return Err(SeamError::Shape {
            a: sh(i1),
            b: sh(i2),
        });
    }
    let (w, h, c) = sh(i1);
    if w < 2 || h < 2 {
        return Err(SeamError::TooSmall { w, h });
    }
    let m = (c * ((w - 1) * h + w * (h - 1))) as f64;
    let scale = (weight / m) as f32;
    let mut g = vec![0.0f32; i1.data.len()];
    let mut sum = 0.0f64;
    let mut term = |a: usize, b: usize, g: &mut Vec<f32>| {
        // difference of forward differences: (I1[b]−I1[a]) − (I2[b]−I2[a])
        let d = (i1.data[b] - i1.data[a]) - (i2.data[b] - i2.data[a]);
        sum += d.abs() as f64;
        let s = if d > 0.0 {
            scale
        } else if d < 0.0 {
            -scale
        } else {
            0.0
        };
        g[b] += s;
        g[a] -= s;
    };
    for y in 0..h {
        for x in 0..w - 1 {
            for k in 0..c {
                term((y * w + x) * c + k, (y * w + x + 1) * c + k, &mut g);
            }
        }
    }
    for y in 0..h - 1 {
        for x in 0..w {
            for k in 0..c {
                term((y * w + x) * c + k, ((y + 1) * w + x) * c + k, &mut g);
            }
        }
    }
    let grad2 = g.iter().map(|v| -v).collect();
    Ok(InterLoss {
        value: weight * sum / m,
        grad1: g,
        grad2,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::Rng;

    fn img(w: usize, h: usize, rng: &mut Rng) -> ImageF32 {
        ImageF32::from_vec(w, h, 3, (0..w * h * 3).map(|_| rng.f64() as f32).collect()).unwrap()
    }

    #[test]
    fn brightness_offset_costs_nothing_and_values_are_exact() {
        let mut rng = Rng::new(1);
        let a = img(9, 7, &mut rng);
        let mut b = a.clone();
        for v in &mut b.data {
            *v += 0.25;
        }
        let l = inter_loss(&a, &b, 1.0).unwrap();
        assert!(l.value < 1e-6);
        // a horizontal ramp against a flat image: |∇x| = 0.1 on (W−1)·H·C of the terms
        let mut ramp = ImageF32::new(5, 4, 1);
        for y in 0..4 {
            for x in 0..5 {
                ramp.set(x, y, 0, 0.1 * x as f32);
            }
        }
        let flat = ImageF32::new(5, 4, 1);
        let l = inter_loss(&ramp, &flat, 2.0).unwrap();
        let want = 2.0 * (4.0 * 4.0 * 0.1) / (4.0 * 4.0 + 5.0 * 3.0);
        assert!((l.value - want).abs() < 1e-6, "{} vs {want}", l.value);
    }

    #[test]
    fn gradients_match_central_differences() {
        let mut rng = Rng::new(2);
        let a = img(6, 5, &mut rng);
        let b = img(6, 5, &mut rng);
        let l = inter_loss(&a, &b, 0.7).unwrap();
        let eps = 1e-3f32;
        for i in (0..a.data.len()).step_by(7) {
            for (which, g) in [(0, &l.grad1), (1, &l.grad2)] {
                let f = |delta: f32| {
                    let (mut aa, mut bb) = (a.clone(), b.clone());
                    if which == 0 {
                        aa.data[i] += delta;
                    } else {
                        bb.data[i] += delta;
                    }
                    inter_loss(&aa, &bb, 0.7).unwrap().value
                };
                let fd = (f(eps) - f(-eps)) / (2.0 * eps as f64);
                assert!((fd - g[i] as f64).abs() < 1e-4, "{i}: {fd} vs {}", g[i]);
            }
        }
        assert!(matches!(
            inter_loss(&a, &img(5, 5, &mut rng), 1.0),
            Err(SeamError::Shape { .. })
        ));
        assert!(matches!(
            inter_loss(&img(1, 5, &mut rng), &img(1, 5, &mut rng), 1.0),
            Err(SeamError::TooSmall { .. })
        ));
    }
}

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

/// Forward-difference image gradients (∂ₓI, ∂ᵧI), see the module docs; ∂ₓ has (W−1)·H·C
/// entries, ∂ᵧ W·(H−1)·C, row-major interleaved like the image.
pub fn image_gradients(img: &ImageF32) -> (Vec<f32>, Vec<f32>) {
    let (w, h, c) = (img.width, img.height, img.channels);
    let mut gx = Vec::with_capacity(w.saturating_sub(1) * h * c);
    for y in 0..h {
        for x in 0..w.saturating_sub(1) {
            for k in 0..c {
                gx.push(img.data[(y * w + x + 1) * c + k] - img.data[(y * w + x) * c + k]);
            }
        }
    }
    let mut gy = Vec::with_capacity(w * h.saturating_sub(1) * c);
    for y in 0..h.saturating_sub(1) {
        for x in 0..w {
            for k in 0..c {
                gy.push(img.data[((y + 1) * w + x) * c + k] - img.data[(y * w + x) * c + k]);
            }
        }
    }
    (gx, gy)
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

/// Errors of the seam terms.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SeamError {
    #[error("L_inter renders differ in shape: {a:?} vs {b:?} (width, height, channels)")]
    Shape {
        a: (usize, usize, usize),
        b: (usize, usize, usize),
    },
    #[error("L_inter needs images of at least 2×2 pixels, got {0}×{1}")]
    TooSmall(usize, usize),
}

/// L = weight·(1/M)·Σ|∇Î₁ − ∇Î₂| and its gradients (weight = λ_inter·γ(δ)). The
/// subgradient of |·| at 0 is 0. The backward of a forward difference D is Dᵀ: a term
/// (x+1) − x sends +s to pixel x+1 and −s to pixel x.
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
        return Err(SeamError::TooSmall(w, h));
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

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

// L_inter itself (value and gradients) is `train::seam::inter_loss`, shared with the
// plain trainer; re-exported here with its types.
pub use crate::train::seam::{inter_loss, InterLoss, SeamError};

//! Owns the Stitch4D seam-aware loss terms (DESIGN.md, "Seam-aware loss"): the view
//! weight β(δ) that scales a view's reconstruction loss near the boundary between two
//! camera locations, and the inter-location gradient-consistency loss L_inter with its
//! weight γ(δ).
//!
//! - β(δ) = 1 + λ_seam·exp(−δ²/2τ²), δ the distance (metres) from the view's camera to the
//!   nearest boundary between adjacent camera locations. It is passed as
//!   `TrainView::view_weight` (see `train::loss`).
//! - L_inter = γ(δ)·‖∇Î₁ − ∇Î₂‖₁, γ(δ) = exp(−δ²/2τ_inter²), for two renders Î₁, Î₂ of the
//!   same boundary region from neighbouring viewpoints. ∇ is the forward finite
//!   difference in x and y per channel; the ℓ1 norm is averaged over all difference
//!   terms, (W−1)·H·C + W·(H−1)·C, so its scale matches the per-pixel L1 term. Being a
//!   gradient, it ignores a constant brightness offset between the two renders.
//!
//! The paper's constants are not in our sources; the defaults of [`SeamConfig`] are our
//! choice (boundary influence over a few metres) and are meant to be tuned.

use crate::img::ImageF32;
use serde::{Deserialize, Serialize};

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

/// Seam-aware weighting constants.
///
/// YAML example:
/// ```yaml
/// lambda_seam: 1.0
/// tau: 2.0
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SeamConfig {
    /// Extra weight at the boundary: β(0) = 1 + λ_seam.
    pub lambda_seam: f32,
    /// Width τ (metres) of the β falloff.
    pub tau: f32,
    /// Width τ_inter (metres) of the γ falloff.
    pub tau_inter: f32,
    /// Multiplier of L_inter in the total loss.
    pub weight_inter: f32,
}

impl Default for SeamConfig {
    fn default() -> Self {
        Self {
            lambda_seam: 1.0,
            tau: 2.0,
            tau_inter: 2.0,
            weight_inter: 0.1,
        }
    }
}

impl SeamConfig {
    /// β(δ) = 1 + λ_seam·exp(−δ²/2τ²).
    pub fn view_weight(&self, delta: f32) -> f32 {
        1.0 + self.lambda_seam * gaussian_falloff(delta, self.tau)
    }

    /// γ(δ) = exp(−δ²/2τ_inter²), times `weight_inter`.
    pub fn inter_weight(&self, delta: f32) -> f32 {
        self.weight_inter * gaussian_falloff(delta, self.tau_inter)
    }
}

fn gaussian_falloff(delta: f32, tau: f32) -> f32 {
    if tau <= 0.0 {
        return if delta == 0.0 { 1.0 } else { 0.0 };
    }
    (-(delta * delta) / (2.0 * tau * tau)).exp()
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
/// pixel x. Used by the trainer (weight γ(δ)·weight_inter) and by MVJOM (λ_inter·γ(δ)).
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
    fn weights_follow_the_formulas() {
        let c = SeamConfig::default();
        assert_eq!(c.view_weight(0.0), 2.0);
        let d = 2.0f32;
        assert!((c.view_weight(d) - (1.0 + (-0.5f32).exp())).abs() < 1e-6);
        assert!(c.view_weight(100.0) - 1.0 < 1e-6);
        assert!((c.inter_weight(0.0) - 0.1).abs() < 1e-7);
        let parsed: SeamConfig = serde_json::from_str(r#"{"tau": 5.0}"#).unwrap();
        assert_eq!(parsed.tau, 5.0);
        assert_eq!(parsed.lambda_seam, 1.0);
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

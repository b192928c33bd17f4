//! Owns the per-view photometric training loss and its gradient with respect to the
//! rendered image: `(1−λ)·L1 + λ·(1−SSIM)` with λ = 0.2 (3DGS `train.py`, SpacetimeGS,
//! gsplat `simple_trainer.py`), SSIM as in `crate::metrics` (3DGS definition).
//!
//! Two weights extend the plain loss for the Stitch4D method:
//! - a per-pixel **weight map** w (confidence of synthesized bridge views; 1 channel, or
//!   one weight per channel), multiplying both the L1 and the (1−SSIM) map per pixel;
//! - a scalar **view weight** β (seam-aware weighting β(δ), DESIGN.md), multiplying the
//!   whole view's loss.
//!
//! L = β·[(1−λ)·(1/N)·Σ w·|r−t| + λ·(1/N)·Σ w·(1−S)], N = W·H·C. The normalisation is by
//! N, not Σw, so weights below 1 reduce a view's influence (a low-confidence synthetic
//! view counts less than a real one) instead of being renormalised away. With w ≡ 1 and
//! β = 1 this is exactly (1−λ)·L1 + λ·(1−SSIM). The L1 subgradient at r = t is 0 (as
//! PyTorch's `abs` backward).

use crate::img::ImageF32;
use crate::metrics::{self, MetricError};

/// SSIM weight λ of the 3DGS / SpacetimeGS loss.
pub const DEFAULT_LAMBDA_SSIM: f64 = 0.2;

/// Errors from loss inputs.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum LossError {
    /// Occurs when render and target (or the weight map) differ in shape.
    #[error("loss inputs differ in shape: {what}: {a:?} vs {b:?} (width, height, channels)")]
    Shape {
        what: &'static str,
        a: (usize, usize, usize),
        b: (usize, usize, usize),
    },
    /// Occurs when λ is outside [0, 1] or a weight is negative or non-finite.
    #[error("invalid loss weight: {0}")]
    BadWeight(String),
    /// Occurs when the SSIM evaluation rejects its input.
    #[error(transparent)]
    Metric(#[from] MetricError),
}

/// The value of one view's loss, its parts and the gradient w.r.t. the render.
#[derive(Clone, Debug)]
pub struct ViewLoss {
    /// The weighted total L.
    pub value: f64,
    /// Unweighted mean L1 (for logs).
    pub l1: f64,
    /// Unweighted mean SSIM (for logs).
    pub ssim: f64,
    /// ∂L/∂render, the render's shape.
    pub grad: ImageF32,
}

fn shp(i: &ImageF32) -> (usize, usize, usize) {
    (i.width, i.height, i.channels)
}

/// Evaluates the loss of `render` against `target` (both in [0, 1], same shape).
/// `weight_map` has the render's width and height and 1 or `channels` channels.
/// SSIM runs in f32 (the training path); sums are accumulated in f64.
pub fn view_loss(
    render: &ImageF32,
    target: &ImageF32,
    weight_map: Option<&ImageF32>,
    view_weight: f32,
    lambda: f64,
) -> Result<ViewLoss, LossError> {
    view_loss_in::<f32>(render, target, weight_map, view_weight, lambda)
}

/// [`view_loss`] with SSIM in f64 (reference for tests; about 2× slower).
pub fn view_loss_f64(
    render: &ImageF32,
    target: &ImageF32,
    weight_map: Option<&ImageF32>,
    view_weight: f32,
    lambda: f64,
) -> Result<ViewLoss, LossError> {
    view_loss_in::<f64>(render, target, weight_map, view_weight, lambda)
}

fn view_loss_in<T: metrics::SsimFloat>(
    render: &ImageF32,
    target: &ImageF32,
    weight_map: Option<&ImageF32>,
    view_weight: f32,
    lambda: f64,
) -> Result<ViewLoss, LossError> {
    if shp(render) != shp(target) {
        return Err(LossError::Shape {
            what: "render vs target",
            a: shp(render),
            b: shp(target),
        });
    }
    if !(0.0..=1.0).contains(&lambda) {
        return Err(LossError::BadWeight(format!(
            "lambda {lambda} not in [0, 1]"
        )));
    }
    if !view_weight.is_finite() || view_weight < 0.0 {
        return Err(LossError::BadWeight(format!("view weight {view_weight}")));
    }
    let (w, h, c) = shp(render);
    if let Some(m) = weight_map {
        if m.width != w || m.height != h || (m.channels != 1 && m.channels != c) {
            return Err(LossError::Shape {
                what: "weight map vs render",
                a: shp(m),
                b: shp(render),
            });
        }
        if let Some(bad) = m.data.iter().find(|v| !v.is_finite() || **v < 0.0) {
            return Err(LossError::BadWeight(format!("weight map value {bad}")));
        }
    }
    let n = (w * h * c) as f64;
    // per-sample weight w·β/N
    let weight_at = |i: usize| -> f64 {
        let wm = match weight_map {
            None => 1.0,
            Some(m) if m.channels == 1 => m.data[i / c] as f64,
            Some(m) => m.data[i] as f64,
        };
        wm * view_weight as f64 / n
    };

    // ∂L/∂S = −λ·w·β/N per sample
    let mut upstream = ImageF32::new(w, h, c);
    for (i, u) in upstream.data.iter_mut().enumerate() {
        *u = (-lambda * weight_at(i)) as f32;
    }
    let (ssim_mean, ssim_map, mut grad) = metrics::ssim_with_grad::<T>(render, target, &upstream)?;
    let mut value = 0.0f64;
    let mut l1 = 0.0f64;
    for i in 0..render.data.len() {
        let d = render.data[i] as f64 - target.data[i] as f64;
        let wi = weight_at(i);
        l1 += d.abs();
        value += wi * ((1.0 - lambda) * d.abs() + lambda * (1.0 - ssim_map.data[i] as f64));
        grad.data[i] += (wi * (1.0 - lambda) * sign(d)) as f32;
    }
    Ok(ViewLoss {
        value,
        l1: l1 / n,
        ssim: ssim_mean,
        grad,
    })
}

fn sign(d: f64) -> f64 {
    if d > 0.0 {
        1.0
    } else if d < 0.0 {
        -1.0
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::Rng;

    fn img(w: usize, h: usize, c: usize, rng: &mut Rng) -> ImageF32 {
        ImageF32::from_vec(w, h, c, (0..w * h * c).map(|_| rng.f64() as f32).collect()).unwrap()
    }

    #[test]
    fn plain_loss_is_the_3dgs_formula() {
        let mut rng = Rng::new(1);
        let r = img(20, 14, 3, &mut rng);
        let t = img(20, 14, 3, &mut rng);
        let l = view_loss_f64(&r, &t, None, 1.0, 0.2).unwrap();
        let l32 = view_loss(&r, &t, None, 1.0, 0.2).unwrap();
        assert!((l.value - l32.value).abs() < 1e-6);
        let l1 = r
            .data
            .iter()
            .zip(&t.data)
            .map(|(a, b)| (*a as f64 - *b as f64).abs())
            .sum::<f64>()
            / r.data.len() as f64;
        let s = metrics::ssim(&r, &t).unwrap();
        assert!((l.value - (0.8 * l1 + 0.2 * (1.0 - s))).abs() < 1e-9);
        assert!((l.l1 - l1).abs() < 1e-12 && (l.ssim - s).abs() < 1e-12);
        let same = view_loss(&r, &r, None, 1.0, 0.2).unwrap();
        assert!(same.value.abs() < 1e-9);
        assert!(same.grad.data.iter().all(|g| g.abs() < 1e-9));
    }

    /// Central differences of the f64 loss against the f32 training gradient (f32 images).
    /// Render and target differ by ≥ 0.05 everywhere so the L1 kink is not crossed.
    #[test]
    fn gradient_matches_central_differences() {
        let mut rng = Rng::new(2);
        let (w, h, c) = (12, 11, 3);
        let t = img(w, h, c, &mut rng);
        let mut r = t.clone();
        for v in &mut r.data {
            let off = 0.05 + 0.2 * rng.f64() as f32;
            *v += if rng.chance(0.5) { off } else { -off };
        }
        let wm =
            ImageF32::from_vec(w, h, 1, (0..w * h).map(|_| rng.f64() as f32).collect()).unwrap();
        for (map, beta) in [(None, 1.0f32), (Some(&wm), 1.7f32)] {
            let l = view_loss(&r, &t, map, beta, 0.2).unwrap();
            let eps = 1e-3f32;
            let mut worst: f64 = 0.0;
            for i in (0..r.data.len()).step_by(5) {
                let mut rp = r.clone();
                rp.data[i] += eps;
                let mut rm = r.clone();
                rm.data[i] -= eps;
                let fp = view_loss_f64(&rp, &t, map, beta, 0.2).unwrap().value;
                let fm = view_loss_f64(&rm, &t, map, beta, 0.2).unwrap().value;
                let fd = (fp - fm) / (rp.data[i] as f64 - rm.data[i] as f64);
                let g = l.grad.data[i] as f64;
                worst = worst.max((fd - g).abs() / (fd.abs() + 1e-7));
            }
            assert!(worst < 2e-3, "relative error {worst}");
        }
    }

    #[test]
    fn weights_scale_the_loss() {
        let mut rng = Rng::new(3);
        let r = img(16, 16, 3, &mut rng);
        let t = img(16, 16, 3, &mut rng);
        let base = view_loss(&r, &t, None, 1.0, 0.2).unwrap().value;
        let half = ImageF32::from_vec(16, 16, 1, vec![0.5; 256]).unwrap();
        let lw = view_loss(&r, &t, Some(&half), 2.0, 0.2).unwrap().value;
        assert!(
            (lw - base).abs() < 1e-9,
            "0.5 map × β 2 = plain: {lw} vs {base}"
        );
        let zero = ImageF32::new(16, 16, 1);
        let lz = view_loss(&r, &t, Some(&zero), 1.0, 0.2).unwrap();
        assert_eq!(lz.value, 0.0);
        assert!(lz.grad.data.iter().all(|g| *g == 0.0));
    }

    #[test]
    fn bad_inputs_are_errors() {
        let mut rng = Rng::new(4);
        let r = img(16, 16, 3, &mut rng);
        let t = img(15, 16, 3, &mut rng);
        assert!(matches!(
            view_loss(&r, &t, None, 1.0, 0.2),
            Err(LossError::Shape { .. })
        ));
        let wm = ImageF32::new(16, 16, 2);
        assert!(matches!(
            view_loss(&r, &r, Some(&wm), 1.0, 0.2),
            Err(LossError::Shape { .. })
        ));
        assert!(matches!(
            view_loss(&r, &r, None, -1.0, 0.2),
            Err(LossError::BadWeight(_))
        ));
        assert!(matches!(
            view_loss(&r, &r, None, 1.0, 1.5),
            Err(LossError::BadWeight(_))
        ));
    }
}

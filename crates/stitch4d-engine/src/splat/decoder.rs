//! Owns the Full-appearance per-pixel decoder (SpacetimeGS "Sandwich" MLP) and its
//! backward pass: `rgb = sigmoid(F[0..3] + W2·ReLU(W1·x))` with
//! `x = [F[3..6], F[6..9], ray direction (world, unit), (camera centre)]`, no biases.
//! Weight layout in `Gaussians::mlp`: W1 row-major (6 × n_in), then W2 row-major (3 × 6).

use super::model::MLP_HIDDEN;
use super::Real;

/// Builds the MLP input vector for one pixel; returns n_in (9 or 12).
#[inline]
fn input<F: Real>(feat: &[F], dir: &[F; 3], origin: Option<&[F; 3]>, x: &mut [F; 12]) -> usize {
    x[..6].copy_from_slice(&feat[3..9]);
    x[6..9].copy_from_slice(dir);
    match origin {
        Some(o) => {
            x[9..12].copy_from_slice(o);
            12
        }
        None => 9,
    }
}

#[inline(always)]
fn sigmoid<F: Real>(x: F) -> F {
    F::one() / (F::one() + (-x).exp())
}

/// Decodes the blended 9-vector `feat` of one pixel into RGB.
pub fn decode<F: Real>(w: &[F], feat: &[F], dir: &[F; 3], origin: Option<&[F; 3]>, rgb: &mut [F]) {
    let mut x = [F::zero(); 12];
    let n_in = input(feat, dir, origin, &mut x);
    let (w1, w2) = w.split_at(MLP_HIDDEN * n_in);
    let mut a = [F::zero(); MLP_HIDDEN];
    for (h, ah) in a.iter_mut().enumerate() {
        let s = (0..n_in).map(|k| w1[h * n_in + k] * x[k]).sum::<F>();
        *ah = s.max(F::zero());
    }
    for c in 0..3 {
        let s = (0..MLP_HIDDEN)
            .map(|h| w2[c * MLP_HIDDEN + h] * a[h])
            .sum::<F>();
        rgb[c] = sigmoid(feat[c] + s);
    }
}

/// Backward of `decode` for one pixel: writes ∂L/∂feat (9 values) into `v_feat` and adds
/// ∂L/∂weights into `v_w`, given ∂L/∂rgb.
pub fn decode_backward<F: Real>(
    w: &[F],
    feat: &[F],
    dir: &[F; 3],
    origin: Option<&[F; 3]>,
    v_rgb: &[F],
    v_feat: &mut [F],
    v_w: &mut [F],
) {
    let mut x = [F::zero(); 12];
    let n_in = input(feat, dir, origin, &mut x);
    let (w1, w2) = w.split_at(MLP_HIDDEN * n_in);
    let nw1 = MLP_HIDDEN * n_in;
    let mut hpre = [F::zero(); MLP_HIDDEN];
    let mut a = [F::zero(); MLP_HIDDEN];
    for h in 0..MLP_HIDDEN {
        hpre[h] = (0..n_in).map(|k| w1[h * n_in + k] * x[k]).sum::<F>();
        a[h] = hpre[h].max(F::zero());
    }
    let mut v_a = [F::zero(); MLP_HIDDEN];
    for c in 0..3 {
        let s = (0..MLP_HIDDEN)
            .map(|h| w2[c * MLP_HIDDEN + h] * a[h])
            .sum::<F>();
        let r = sigmoid(feat[c] + s);
        let vz = v_rgb[c] * r * (F::one() - r);
        v_feat[c] = vz;
        for h in 0..MLP_HIDDEN {
            v_w[nw1 + c * MLP_HIDDEN + h] += vz * a[h];
            v_a[h] += vz * w2[c * MLP_HIDDEN + h];
        }
    }
    let mut v_x = [F::zero(); 12];
    for h in 0..MLP_HIDDEN {
        if hpre[h] > F::zero() {
            let vh = v_a[h];
            for k in 0..n_in {
                v_w[h * n_in + k] += vh * x[k];
                v_x[k] += vh * w1[h * n_in + k];
            }
        }
    }
    v_feat[3..9].copy_from_slice(&v_x[..6]);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::Rng;

    #[test]
    fn decoder_backward_matches_finite_differences() {
        for (seed, with_origin) in [(1u64, false), (2, true), (3, false), (4, true)] {
            let mut rng = Rng::new(seed);
            let n_in = if with_origin { 12 } else { 9 };
            let nw = MLP_HIDDEN * n_in + 3 * MLP_HIDDEN;
            let w: Vec<f64> = (0..nw).map(|_| rng.range(-0.8, 0.8)).collect();
            let feat: Vec<f64> = (0..9).map(|_| rng.range(-1.0, 1.0)).collect();
            let dir = [0.6, -0.48, 0.64];
            let org = [0.3, 1.5, -0.7];
            let o = with_origin.then_some(&org);
            let v_rgb = [0.7, -1.3, 0.4];
            let loss = |w: &[f64], f: &[f64]| {
                let mut rgb = [0.0; 3];
                decode(w, f, &dir, o, &mut rgb);
                (0..3).map(|c| v_rgb[c] * rgb[c]).sum::<f64>()
            };
            let mut v_feat = [0.0; 9];
            let mut v_w = vec![0.0; nw];
            decode_backward(&w, &feat, &dir, o, &v_rgb, &mut v_feat, &mut v_w);
            let h = 1e-6;
            for k in 0..9 {
                let (mut fp, mut fm) = (feat.clone(), feat.clone());
                fp[k] += h;
                fm[k] -= h;
                let fd = (loss(&w, &fp) - loss(&w, &fm)) / (2.0 * h);
                assert!(
                    (fd - v_feat[k]).abs() < 1e-8,
                    "feat {k}: {fd} vs {}",
                    v_feat[k]
                );
            }
            for k in 0..nw {
                let (mut wp, mut wm) = (w.clone(), w.clone());
                wp[k] += h;
                wm[k] -= h;
                let fd = (loss(&wp, &feat) - loss(&wm, &feat)) / (2.0 * h);
                assert!((fd - v_w[k]).abs() < 1e-8, "w {k}: {fd} vs {}", v_w[k]);
            }
        }
    }

    #[test]
    fn zero_weights_decode_to_sigmoid_of_albedo() {
        let w = vec![0.0f64; MLP_HIDDEN * 9 + 18];
        let feat = [0.0, 2.0, -1.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0];
        let mut rgb = [0.0; 3];
        decode(&w, &feat, &[0.0, 0.0, 1.0], None, &mut rgb);
        assert!((rgb[0] - 0.5).abs() < 1e-15);
        assert!((rgb[1] - 1.0 / (1.0 + (-2.0f64).exp())).abs() < 1e-15);
    }
}

//! Owns the pixel metrics PSNR and SSIM, defined exactly as in 3D Gaussian Splatting
//! (`utils/image_utils.py::psnr`, `utils/loss_utils.py::ssim`), plus the analytic SSIM
//! gradient that the training loss (`train::loss`) back-propagates.
//!
//! Definitions (see `../shared/notes/synthesis.md` §4):
//! - **PSNR**: images in [0, 1]; MSE over all pixels and channels;
//!   PSNR = 20·log10(1/√MSE). MSE = 0 (identical images) would give +∞; we clamp MSE at
//!   [`PSNR_MIN_MSE`] = 1e-10, so the value is capped at [`PSNR_CAP_DB`] = 100 dB. Averages over
//!   image sets stay finite that way; 100 dB is far above any real reconstruction.
//! - **SSIM** (Wang et al. 2004 as implemented by 3DGS): 1-D Gaussian
//!   g\[k\] = exp(−(k−5)²/(2·1.5²)), k = 0..10, normalised to sum 1; the 11×11 window is g gᵀ.
//!   Each channel is filtered separately with **zero padding 5** ("same" size), so border
//!   windows see zeros. μ = G∗x, σ² = G∗x² − μ² (population variance), σxy = G∗(xy) − μxμy,
//!   C1 = 0.01², C2 = 0.03², and
//!   S = (2μxμy + C1)(2σxy + C2) / ((μx² + μy² + C1)(σx² + σy² + C2)),
//!   averaged over **all pixels and channels, borders included**.
//!   scikit-image's `structural_similarity` differs (reflect padding, 5-px border crop), so
//!   the tests check a direct O(n·121) window sum instead.
//!
//! The separable filter is exact for zero padding: padding the image with zeros and
//! filtering rows then columns equals the 2-D zero-padded correlation with g gᵀ.
//! All accumulation is in f64.

use crate::img::ImageF32;
use rayon::prelude::*;

/// Lower clamp on MSE in [`psnr`]; identical images report [`PSNR_CAP_DB`].
pub const PSNR_MIN_MSE: f64 = 1e-10;
/// PSNR of identical images: 20·log10(1/√1e-10) = 100 dB.
pub const PSNR_CAP_DB: f64 = 100.0;
/// SSIM window radius (11×11 window).
pub const SSIM_RADIUS: usize = 5;
/// SSIM Gaussian window standard deviation (pixels).
pub const SSIM_SIGMA: f64 = 1.5;
/// SSIM stabiliser C1 = (0.01·L)², data range L = 1.
pub const SSIM_C1: f64 = 0.01 * 0.01;
/// SSIM stabiliser C2 = (0.03·L)², data range L = 1.
pub const SSIM_C2: f64 = 0.03 * 0.03;

/// Errors from metric inputs.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MetricError {
    /// Occurs when the two images (or an image and a weight map) differ in size or channels.
    #[error("image shapes differ: {a:?} vs {b:?} (width, height, channels)")]
    ShapeMismatch {
        a: (usize, usize, usize),
        b: (usize, usize, usize),
    },
    /// Occurs when an image has no samples.
    #[error("image is empty ({0:?})")]
    Empty((usize, usize, usize)),
    /// Occurs when a buffer's length does not match the shape it was given with.
    #[error("buffer has {got} samples, shape needs {expected}")]
    BadLength { expected: usize, got: usize },
}

fn shape(i: &ImageF32) -> (usize, usize, usize) {
    (i.width, i.height, i.channels)
}

fn check_pair(a: &ImageF32, b: &ImageF32) -> Result<(), MetricError> {
    if shape(a) != shape(b) {
        return Err(MetricError::ShapeMismatch {
            a: shape(a),
            b: shape(b),
        });
    }
    if a.data.is_empty() {
        return Err(MetricError::Empty(shape(a)));
    }
    for i in [a, b] {
        let expected = i.width * i.height * i.channels;
        if i.data.len() != expected {
            return Err(MetricError::BadLength {
                expected,
                got: i.data.len(),
            });
        }
    }
    Ok(())
}

/// Mean squared error over all pixels and channels.
pub fn mse(a: &ImageF32, b: &ImageF32) -> Result<f64, MetricError> {
    check_pair(a, b)?;
    let s: f64 = a
        .data
        .iter()
        .zip(&b.data)
        .map(|(&x, &y)| {
            let d = x as f64 - y as f64;
            d * d
        })
        .sum();
    Ok(s / a.data.len() as f64)
}

/// PSNR in dB of `a` against `b` (3DGS definition; capped at [`PSNR_CAP_DB`]).
pub fn psnr(a: &ImageF32, b: &ImageF32) -> Result<f64, MetricError> {
    Ok(psnr_from_mse(mse(a, b)?))
}

/// PSNR from an MSE: 20·log10(1/√max(MSE, 1e-10)).
pub fn psnr_from_mse(mse: f64) -> f64 {
    -10.0 * mse.max(PSNR_MIN_MSE).log10()
}

/// The normalised 1-D Gaussian taps g[0..11] of the SSIM window.
pub fn ssim_taps() -> [f64; 2 * SSIM_RADIUS + 1] {
    let mut g = [0.0; 2 * SSIM_RADIUS + 1];
    for (k, v) in g.iter_mut().enumerate() {
        let d = k as f64 - SSIM_RADIUS as f64;
        *v = (-d * d / (2.0 * SSIM_SIGMA * SSIM_SIGMA)).exp();
    }
    let s: f64 = g.iter().sum();
    for v in &mut g {
        *v /= s;
    }
    g
}

/// Zero-padded separable Gaussian filter of one planar `w`×`h` channel ("same" output).
/// The window is symmetric, so this is also its own adjoint (used by the backward pass).
pub fn gaussian_filter(src: &[f64], w: usize, h: usize, g: &[f64]) -> Vec<f64> {
    let r = g.len() / 2;
    let mut tmp = vec![0.0; w * h];
    // rows
    for y in 0..h {
        let row = &src[y * w..(y + 1) * w];
        let out = &mut tmp[y * w..(y + 1) * w];
        for (x, o) in out.iter_mut().enumerate() {
            let k0 = r.saturating_sub(x);
            let k1 = (w + r - x).min(g.len());
            *o = g[k0..k1]
                .iter()
                .zip(&row[x + k0 - r..x + k1 - r])
                .map(|(a, b)| a * b)
                .sum();
        }
    }
    // columns, row-at-a-time so the inner loop runs over contiguous memory
    let mut dst = vec![0.0; w * h];
    for y in 0..h {
        let k0 = r.saturating_sub(y);
        let k1 = (h + r - y).min(g.len());
        let out = &mut dst[y * w..(y + 1) * w];
        for (k, &gk) in g.iter().enumerate().take(k1).skip(k0) {
            let yy = y + k - r;
            let row = &tmp[yy * w..(yy + 1) * w];
            for (o, &v) in out.iter_mut().zip(row) {
                *o += gk * v;
            }
        }
    }
    dst
}

/// Planar (channel-major) f64 copy of an interleaved image.
fn planar(img: &ImageF32) -> Vec<Vec<f64>> {
    let n = img.width * img.height;
    (0..img.channels)
        .map(|c| {
            (0..n)
                .map(|p| img.data[p * img.channels + c] as f64)
                .collect()
        })
        .collect()
}

/// Per-channel local statistics of one SSIM evaluation, kept for the backward pass.
struct ChannelStats {
    mu_x: Vec<f64>,
    mu_y: Vec<f64>,
    /// σx² + σy² + C2 and the other three factors of S, per pixel.
    a1: Vec<f64>,
    a2: Vec<f64>,
    b1: Vec<f64>,
    b2: Vec<f64>,
}

fn channel_stats(x: &[f64], y: &[f64], w: usize, h: usize, g: &[f64]) -> ChannelStats {
    let xx: Vec<f64> = x.iter().map(|v| v * v).collect();
    let yy: Vec<f64> = y.iter().map(|v| v * v).collect();
    let xy: Vec<f64> = x.iter().zip(y).map(|(a, b)| a * b).collect();
    let mu_x = gaussian_filter(x, w, h, g);
    let mu_y = gaussian_filter(y, w, h, g);
    let sxx = gaussian_filter(&xx, w, h, g);
    let syy = gaussian_filter(&yy, w, h, g);
    let sxy = gaussian_filter(&xy, w, h, g);
    let n = w * h;
    let (mut a1, mut a2, mut b1, mut b2) = (
        Vec::with_capacity(n),
        Vec::with_capacity(n),
        Vec::with_capacity(n),
        Vec::with_capacity(n),
    );
    for p in 0..n {
        let (mx, my) = (mu_x[p], mu_y[p]);
        let var_x = sxx[p] - mx * mx;
        let var_y = syy[p] - my * my;
        let cov = sxy[p] - mx * my;
        a1.push(2.0 * mx * my + SSIM_C1);
        a2.push(2.0 * cov + SSIM_C2);
        b1.push(mx * mx + my * my + SSIM_C1);
        b2.push(var_x + var_y + SSIM_C2);
    }
    ChannelStats {
        mu_x,
        mu_y,
        a1,
        a2,
        b1,
        b2,
    }
}

/// Planar f64 SSIM of `x` against `y` (`channels` planes of `w`×`h`); returns the mean
/// and the SSIM map (same planar layout). The core that [`ssim`] and the gradient
/// tests share.
pub fn ssim_planar(
    x: &[Vec<f64>],
    y: &[Vec<f64>],
    w: usize,
    h: usize,
) -> Result<(f64, Vec<Vec<f64>>), MetricError> {
    check_planar(x, y, w, h)?;
    let g = ssim_taps();
    let maps: Vec<Vec<f64>> = x
        .par_iter()
        .zip(y)
        .map(|(xc, yc)| channel_map(&channel_stats(xc, yc, w, h, &g)))
        .collect();
    let total: f64 = maps.iter().map(|m| m.iter().sum::<f64>()).sum();
    Ok((total / (w * h * x.len()) as f64, maps))
}

fn check_planar(x: &[Vec<f64>], y: &[Vec<f64>], w: usize, h: usize) -> Result<(), MetricError> {
    if x.len() != y.len() {
        return Err(MetricError::ShapeMismatch {
            a: (w, h, x.len()),
            b: (w, h, y.len()),
        });
    }
    if x.is_empty() || w * h == 0 {
        return Err(MetricError::Empty((w, h, x.len())));
    }
    for p in x.iter().chain(y) {
        if p.len() != w * h {
            return Err(MetricError::BadLength {
                expected: w * h,
                got: p.len(),
            });
        }
    }
    Ok(())
}

/// Gradient of Σ_p,c u_cp·S_cp w.r.t. `x` (the first, rendered image), planar f64.
/// `upstream` is ∂L/∂S per pixel and channel (e.g. −λ/N for a mean-SSIM loss term).
///
/// Derivation: with Σxx = G∗x², Σxy = G∗(xy), and μy, Σyy held fixed (y is the target),
/// ∂S/∂μx = S·(2μy/A1 − 2μy/A2 − 2μx/B1 + 2μx/B2), ∂S/∂Σxx = −S/B2, ∂S/∂Σxy = 2S/A2,
/// where A1 = 2μxμy + C1, A2 = 2σxy + C2, B1 = μx² + μy² + C1, B2 = σx² + σy² + C2.
/// The chain rule through the (self-adjoint) zero-padded Gaussian filter gives
/// ∂L/∂x = G∗(u·∂S/∂μx) + 2x·G∗(u·∂S/∂Σxx) + y·G∗(u·∂S/∂Σxy).
pub fn ssim_backward_planar(
    x: &[Vec<f64>],
    y: &[Vec<f64>],
    upstream: &[Vec<f64>],
    w: usize,
    h: usize,
) -> Result<Vec<Vec<f64>>, MetricError> {
    check_planar(x, y, w, h)?;
    check_planar(x, upstream, w, h)?;
    let g = ssim_taps();
    Ok(x.par_iter()
        .zip(y)
        .zip(upstream)
        .map(|((xc, yc), uc)| channel_grad(&channel_stats(xc, yc, w, h, &g), xc, yc, uc, w, h, &g))
        .collect())
}

/// ∂(Σ u·S)/∂x of one channel from its statistics (see [`ssim_backward_planar`]).
fn channel_grad(
    st: &ChannelStats,
    xc: &[f64],
    yc: &[f64],
    uc: &[f64],
    w: usize,
    h: usize,
    g: &[f64],
) -> Vec<f64> {
    let n = w * h;
    let mut d_mu = vec![0.0; n];
    let mut d_sxx = vec![0.0; n];
    let mut d_sxy = vec![0.0; n];
    for p in 0..n {
        let s = st.a1[p] * st.a2[p] / (st.b1[p] * st.b2[p]);
        let (mx, my) = (st.mu_x[p], st.mu_y[p]);
        let u = uc[p];
        d_mu[p] = u
            * s
            * (2.0 * my / st.a1[p] - 2.0 * my / st.a2[p] - 2.0 * mx / st.b1[p]
                + 2.0 * mx / st.b2[p]);
        d_sxx[p] = -u * s / st.b2[p];
        d_sxy[p] = 2.0 * u * s / st.a2[p];
    }
    let f_mu = gaussian_filter(&d_mu, w, h, g);
    let f_sxx = gaussian_filter(&d_sxx, w, h, g);
    let f_sxy = gaussian_filter(&d_sxy, w, h, g);
    (0..n)
        .map(|p| f_mu[p] + 2.0 * xc[p] * f_sxx[p] + yc[p] * f_sxy[p])
        .collect()
}

fn channel_map(st: &ChannelStats) -> Vec<f64> {
    (0..st.a1.len())
        .map(|p| st.a1[p] * st.a2[p] / (st.b1[p] * st.b2[p]))
        .collect()
}

/// SSIM mean, map and the gradient of Σ upstream·S w.r.t. `a` in one pass (the local
/// statistics are computed once). This is what the training loss calls.
pub fn ssim_with_grad(
    a: &ImageF32,
    b: &ImageF32,
    upstream: &ImageF32,
) -> Result<(f64, ImageF32, ImageF32), MetricError> {
    check_pair(a, b)?;
    check_pair(a, upstream)?;
    let (w, h) = (a.width, a.height);
    let (x, y, u) = (planar(a), planar(b), planar(upstream));
    let g = ssim_taps();
    let per: Vec<(Vec<f64>, Vec<f64>)> = x
        .par_iter()
        .zip(&y)
        .zip(&u)
        .map(|((xc, yc), uc)| {
            let st = channel_stats(xc, yc, w, h, &g);
            (channel_map(&st), channel_grad(&st, xc, yc, uc, w, h, &g))
        })
        .collect();
    let (maps, grads): (Vec<Vec<f64>>, Vec<Vec<f64>>) = per.into_iter().unzip();
    let mean = maps.iter().map(|m| m.iter().sum::<f64>()).sum::<f64>() / (w * h * x.len()) as f64;
    Ok((mean, interleave(&maps, w, h), interleave(&grads, w, h)))
}

/// Mean SSIM of `a` (rendered) against `b` (target), 3DGS definition.
pub fn ssim(a: &ImageF32, b: &ImageF32) -> Result<f64, MetricError> {
    check_pair(a, b)?;
    Ok(ssim_planar(&planar(a), &planar(b), a.width, a.height)?.0)
}

/// SSIM map (per pixel and channel, interleaved like the inputs) and its mean.
pub fn ssim_map(a: &ImageF32, b: &ImageF32) -> Result<(f64, ImageF32), MetricError> {
    check_pair(a, b)?;
    let (mean, maps) = ssim_planar(&planar(a), &planar(b), a.width, a.height)?;
    Ok((mean, interleave(&maps, a.width, a.height)))
}

/// Gradient of Σ upstream·S_map w.r.t. `a` (interleaved like the inputs). `upstream`
/// must have the image's shape; for the plain mean SSIM it is 1/(W·H·C) everywhere.
pub fn ssim_backward(
    a: &ImageF32,
    b: &ImageF32,
    upstream: &ImageF32,
) -> Result<ImageF32, MetricError> {
    check_pair(a, b)?;
    check_pair(a, upstream)?;
    let g = ssim_backward_planar(&planar(a), &planar(b), &planar(upstream), a.width, a.height)?;
    Ok(interleave(&g, a.width, a.height))
}

fn interleave(planes: &[Vec<f64>], w: usize, h: usize) -> ImageF32 {
    let c = planes.len();
    let mut out = ImageF32::new(w, h, c);
    for (ci, plane) in planes.iter().enumerate() {
        for (p, &v) in plane.iter().enumerate() {
            out.data[p * c + ci] = v as f32;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::Rng;

    fn random_image(w: usize, h: usize, c: usize, rng: &mut Rng) -> ImageF32 {
        let data = (0..w * h * c).map(|_| rng.f64() as f32).collect();
        ImageF32::from_vec(w, h, c, data).unwrap()
    }

    /// Direct 11×11 window sums with zero padding: the definition, O(n·121).
    fn ssim_brute(a: &ImageF32, b: &ImageF32) -> f64 {
        let g = ssim_taps();
        let (w, h, ch) = (a.width as i64, a.height as i64, a.channels);
        let r = SSIM_RADIUS as i64;
        let mut total = 0.0;
        for c in 0..ch {
            for y in 0..h {
                for x in 0..w {
                    let (mut mx, mut my, mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
                    for dy in -r..=r {
                        for dx in -r..=r {
                            let (xx, yy) = (x + dx, y + dy);
                            if xx < 0 || yy < 0 || xx >= w || yy >= h {
                                continue; // zero padding
                            }
                            let wgt = g[(dy + r) as usize] * g[(dx + r) as usize];
                            let va = a.get(xx as usize, yy as usize, c) as f64;
                            let vb = b.get(xx as usize, yy as usize, c) as f64;
                            mx += wgt * va;
                            my += wgt * vb;
                            sxx += wgt * va * va;
                            syy += wgt * vb * vb;
                            sxy += wgt * va * vb;
                        }
                    }
                    let (vx, vy, cv) = (sxx - mx * mx, syy - my * my, sxy - mx * my);
                    total += (2.0 * mx * my + SSIM_C1) * (2.0 * cv + SSIM_C2)
                        / ((mx * mx + my * my + SSIM_C1) * (vx + vy + SSIM_C2));
                }
            }
        }
        total / (w * h) as f64 / ch as f64
    }

    #[test]
    fn taps_are_normalised_gaussian() {
        let g = ssim_taps();
        assert!((g.iter().sum::<f64>() - 1.0).abs() < 1e-15);
        // g[5] / g[4] = exp(1/(2·1.5²))
        assert!((g[5] / g[4] - (1.0 / 4.5f64).exp()).abs() < 1e-12);
        assert_eq!(g[0], g[10]);
    }

    #[test]
    fn psnr_known_values_and_cap() {
        let a = ImageF32::from_vec(2, 1, 1, vec![0.0, 0.0]).unwrap();
        let b = ImageF32::from_vec(2, 1, 1, vec![0.1, 0.1]).unwrap();
        // MSE = 0.01 → 20 dB
        assert!((psnr(&a, &b).unwrap() - 20.0).abs() < 1e-5);
        assert_eq!(psnr(&a, &a).unwrap(), PSNR_CAP_DB);
        let c = ImageF32::new(3, 1, 1);
        assert!(matches!(
            psnr(&a, &c),
            Err(MetricError::ShapeMismatch { .. })
        ));
    }

    #[test]
    fn ssim_matches_brute_force_window_sums() {
        let mut rng = Rng::new(7);
        // odd sizes smaller and larger than the window, 1 and 3 channels
        for &(w, h, c) in &[(13, 9, 3), (7, 4, 1), (24, 17, 3)] {
            let a = random_image(w, h, c, &mut rng);
            let mut b = a.clone();
            for v in &mut b.data {
                *v = (*v + 0.2 * (rng.f64() as f32 - 0.5)).clamp(0.0, 1.0);
            }
            let fast = ssim(&a, &b).unwrap();
            let brute = ssim_brute(&a, &b);
            assert!(
                (fast - brute).abs() < 1e-12,
                "{w}x{h}x{c}: {fast} vs {brute}"
            );
            assert!(fast < 0.999 && fast > 0.0);
        }
    }

    #[test]
    fn ssim_known_values() {
        let mut rng = Rng::new(3);
        let a = random_image(16, 12, 3, &mut rng);
        assert!((ssim(&a, &a).unwrap() - 1.0).abs() < 1e-12);
        // Two constant images c and d = c + 0.1: away from the borders σ = 0, so S is the
        // luminance term (2cd + C1)/(c² + d² + C1). Near the borders the zero padding makes
        // σ ≠ 0, which the brute-force comparison covers.
        let (c, d) = (0.5f32, 0.6f32);
        let ca = ImageF32::from_vec(32, 32, 1, vec![c; 32 * 32]).unwrap();
        let cb = ImageF32::from_vec(32, 32, 1, vec![d; 32 * 32]).unwrap();
        let (_, map) = ssim_map(&ca, &cb).unwrap();
        let (c, d) = (c as f64, d as f64);
        let lum = (2.0 * c * d + SSIM_C1) / (c * c + d * d + SSIM_C1);
        let centre = map.get(16, 16, 0) as f64;
        assert!((centre - lum).abs() < 1e-6, "{centre} vs {lum}");
        assert!((ssim(&ca, &cb).unwrap() - ssim_brute(&ca, &cb)).abs() < 1e-12);
        // zero image against a constant image: luminance term C1/(d²+C1) in the interior
        let z = ImageF32::new(32, 32, 1);
        let (_, mz) = ssim_map(&z, &cb).unwrap();
        let want = SSIM_C1 / (d * d + SSIM_C1);
        assert!((mz.get(16, 16, 0) as f64 - want).abs() < 1e-6);
    }

    #[test]
    fn fused_value_and_gradient_agree_with_separate_calls() {
        let mut rng = Rng::new(5);
        let a = random_image(19, 13, 3, &mut rng);
        let b = random_image(19, 13, 3, &mut rng);
        let u = random_image(19, 13, 3, &mut rng);
        let (mean, map, grad) = ssim_with_grad(&a, &b, &u).unwrap();
        let (mean2, map2) = ssim_map(&a, &b).unwrap();
        assert_eq!(mean, mean2);
        assert_eq!(map, map2);
        assert_eq!(grad, ssim_backward(&a, &b, &u).unwrap());
    }

    #[test]
    fn ssim_gradient_matches_central_differences() {
        let mut rng = Rng::new(11);
        let (w, h, c) = (9usize, 8usize, 2usize);
        let x: Vec<Vec<f64>> = (0..c)
            .map(|_| (0..w * h).map(|_| rng.f64()).collect())
            .collect();
        let y: Vec<Vec<f64>> = (0..c)
            .map(|_| (0..w * h).map(|_| rng.f64()).collect())
            .collect();
        let u: Vec<Vec<f64>> = (0..c)
            .map(|_| (0..w * h).map(|_| rng.f64() - 0.3).collect())
            .collect();
        let objective = |xx: &[Vec<f64>]| -> f64 {
            let (_, maps) = ssim_planar(xx, &y, w, h).unwrap();
            maps.iter()
                .zip(&u)
                .map(|(m, uc)| m.iter().zip(uc).map(|(a, b)| a * b).sum::<f64>())
                .sum()
        };
        let grad = ssim_backward_planar(&x, &y, &u, w, h).unwrap();
        let eps = 1e-6;
        let mut max_err: f64 = 0.0;
        for ci in 0..c {
            for p in 0..w * h {
                let mut xp = x.clone();
                xp[ci][p] += eps;
                let mut xm = x.clone();
                xm[ci][p] -= eps;
                let fd = (objective(&xp) - objective(&xm)) / (2.0 * eps);
                max_err = max_err.max((fd - grad[ci][p]).abs() / (1e-6 + fd.abs()));
            }
        }
        assert!(max_err < 1e-5, "max relative error {max_err}");
    }
}

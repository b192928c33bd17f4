//! Owns the pixel metrics PSNR and SSIM, defined exactly as in 3D Gaussian Splatting
//! (`utils/image_utils.py::psnr`, `utils/loss_utils.py::ssim`), plus the analytic SSIM
//! gradient that the training loss (`train::loss`) back-propagates.
//!
//! Definitions (those of the 3DGS code named above):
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
//! The metric functions compute in f64; the core is generic ([`SsimFloat`]) so the training
//! loss can run it in f32.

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

/// Float types the SSIM core runs in: f64 for metrics and gradient checks, f32 for the
/// training loss (half the memory traffic, twice the SIMD width).
pub trait SsimFloat:
    num_traits::Float + Send + Sync + std::iter::Sum + std::ops::AddAssign + 'static
{
    fn from_f64(x: f64) -> Self;
    fn from_f32(x: f32) -> Self;
    fn widen(self) -> f64;
}

impl SsimFloat for f32 {
    fn from_f64(x: f64) -> Self {
        x as f32
    }
    fn from_f32(x: f32) -> Self {
        x
    }
    fn widen(self) -> f64 {
        self as f64
    }
}

impl SsimFloat for f64 {
    fn from_f64(x: f64) -> Self {
        x
    }
    fn from_f32(x: f32) -> Self {
        x as f64
    }
    fn widen(self) -> f64 {
        self
    }
}

fn taps_as<T: SsimFloat>() -> Vec<T> {
    ssim_taps().iter().map(|&v| T::from_f64(v)).collect()
}

/// Zero-padded separable Gaussian filter of one planar `w`×`h` channel ("same" output).
/// The window is symmetric, so this is also its own adjoint (used by the backward pass).
pub fn gaussian_filter<T: SsimFloat>(src: &[T], w: usize, h: usize, g: &[T]) -> Vec<T> {
    let r = g.len() / 2;
    let mut tmp = vec![T::zero(); w * h];
    // rows: one shifted axpy per tap (out[x] += g[k]·row[x + k − r] over the x range
    // where the source index is inside the row), which vectorises
    for y in 0..h {
        let row = &src[y * w..(y + 1) * w];
        let out = &mut tmp[y * w..(y + 1) * w];
        for (k, &gk) in g.iter().enumerate() {
            let x0 = r.saturating_sub(k);
            let x1 = (w + r).saturating_sub(k).min(w);
            if x0 >= x1 {
                continue;
            }
            let src_row = &row[x0 + k - r..x1 + k - r];
            for (o, &v) in out[x0..x1].iter_mut().zip(src_row) {
                *o += gk * v;
            }
        }
    }
    // columns, row-at-a-time so the inner loop runs over contiguous memory
    let mut dst = vec![T::zero(); w * h];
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

/// Planar (channel-major) copy of an interleaved image.
fn planar<T: SsimFloat>(img: &ImageF32) -> Vec<Vec<T>> {
    let n = img.width * img.height;
    (0..img.channels)
        .map(|c| {
            (0..n)
                .map(|p| T::from_f32(img.data[p * img.channels + c]))
                .collect()
        })
        .collect()
}

/// Per-channel local statistics of one SSIM evaluation, kept for the backward pass:
/// μx, μy and the four factors of S = A1·A2/(B1·B2) per pixel.
struct ChannelStats<T> {
    mu_x: Vec<T>,
    mu_y: Vec<T>,
    a1: Vec<T>,
    a2: Vec<T>,
    b1: Vec<T>,
    b2: Vec<T>,
}

fn channel_stats<T: SsimFloat>(x: &[T], y: &[T], w: usize, h: usize, g: &[T]) -> ChannelStats<T> {
    let xx: Vec<T> = x.iter().map(|&v| v * v).collect();
    let yy: Vec<T> = y.iter().map(|&v| v * v).collect();
    let xy: Vec<T> = x.iter().zip(y).map(|(&a, &b)| a * b).collect();
    let mu_x = gaussian_filter(x, w, h, g);
    let mu_y = gaussian_filter(y, w, h, g);
    let sxx = gaussian_filter(&xx, w, h, g);
    let syy = gaussian_filter(&yy, w, h, g);
    let sxy = gaussian_filter(&xy, w, h, g);
    let (c1, c2) = (T::from_f64(SSIM_C1), T::from_f64(SSIM_C2));
    let two = T::from_f64(2.0);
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
        a1.push(two * mx * my + c1);
        a2.push(two * cov + c2);
        b1.push(mx * mx + my * my + c1);
        b2.push(var_x + var_y + c2);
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

fn channel_map<T: SsimFloat>(st: &ChannelStats<T>) -> Vec<T> {
    (0..st.a1.len())
        .map(|p| st.a1[p] * st.a2[p] / (st.b1[p] * st.b2[p]))
        .collect()
}

/// ∂(Σ u·S)/∂x of one channel from its statistics (see [`ssim_backward_planar`]).
fn channel_grad<T: SsimFloat>(
    st: &ChannelStats<T>,
    xc: &[T],
    yc: &[T],
    uc: &[T],
    w: usize,
    h: usize,
    g: &[T],
) -> Vec<T> {
    let n = w * h;
    let two = T::from_f64(2.0);
    let mut d_mu = vec![T::zero(); n];
    let mut d_sxx = vec![T::zero(); n];
    let mut d_sxy = vec![T::zero(); n];
    for p in 0..n {
        let s = st.a1[p] * st.a2[p] / (st.b1[p] * st.b2[p]);
        let (mx, my) = (st.mu_x[p], st.mu_y[p]);
        let us = uc[p] * s;
        d_mu[p] = us * two * (my / st.a1[p] - my / st.a2[p] - mx / st.b1[p] + mx / st.b2[p]);
        d_sxx[p] = -us / st.b2[p];
        d_sxy[p] = two * us / st.a2[p];
    }
    let f_mu = gaussian_filter(&d_mu, w, h, g);
    let f_sxx = gaussian_filter(&d_sxx, w, h, g);
    let f_sxy = gaussian_filter(&d_sxy, w, h, g);
    (0..n)
        .map(|p| f_mu[p] + two * xc[p] * f_sxx[p] + yc[p] * f_sxy[p])
        .collect()
}

/// Planar SSIM of `x` against `y` (`channels` planes of `w`×`h`); returns the mean
/// (accumulated in f64) and the SSIM map (same planar layout). The core that [`ssim`]
/// and the gradient tests share.
pub fn ssim_planar<T: SsimFloat>(
    x: &[Vec<T>],
    y: &[Vec<T>],
    w: usize,
    h: usize,
) -> Result<(f64, Vec<Vec<T>>), MetricError> {
    check_planar(x, y, w, h)?;
    let g = taps_as::<T>();
    let maps: Vec<Vec<T>> = x
        .par_iter()
        .zip(y)
        .map(|(xc, yc)| channel_map(&channel_stats(xc, yc, w, h, &g)))
        .collect();
    Ok((mean_of(&maps, w * h), maps))
}

fn mean_of<T: SsimFloat>(maps: &[Vec<T>], n: usize) -> f64 {
    let total: f64 = maps
        .iter()
        .map(|m| m.iter().map(|v| v.widen()).sum::<f64>())
        .sum();
    total / (n * maps.len()) as f64
}

fn check_planar<T>(x: &[Vec<T>], y: &[Vec<T>], w: usize, h: usize) -> Result<(), MetricError> {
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

/// Gradient of Σ_p,c u_cp·S_cp w.r.t. `x` (the first, rendered image), planar.
/// `upstream` is ∂L/∂S per pixel and channel (e.g. −λ/N for a mean-SSIM loss term).
///
/// Derivation: with Σxx = G∗x², Σxy = G∗(xy), and μy, Σyy held fixed (y is the target),
/// ∂S/∂μx = S·(2μy/A1 − 2μy/A2 − 2μx/B1 + 2μx/B2), ∂S/∂Σxx = −S/B2, ∂S/∂Σxy = 2S/A2,
/// where A1 = 2μxμy + C1, A2 = 2σxy + C2, B1 = μx² + μy² + C1, B2 = σx² + σy² + C2.
/// The chain rule through the (self-adjoint) zero-padded Gaussian filter gives
/// ∂L/∂x = G∗(u·∂S/∂μx) + 2x·G∗(u·∂S/∂Σxx) + y·G∗(u·∂S/∂Σxy).
pub fn ssim_backward_planar<T: SsimFloat>(
    x: &[Vec<T>],
    y: &[Vec<T>],
    upstream: &[Vec<T>],
    w: usize,
    h: usize,
) -> Result<Vec<Vec<T>>, MetricError> {
    check_planar(x, y, w, h)?;
    check_planar(x, upstream, w, h)?;
    let g = taps_as::<T>();
    Ok(x.par_iter()
        .zip(y)
        .zip(upstream)
        .map(|((xc, yc), uc)| channel_grad(&channel_stats(xc, yc, w, h, &g), xc, yc, uc, w, h, &g))
        .collect())
}

/// SSIM mean, map and the gradient of Σ upstream·S w.r.t. `a` in one pass (the local
/// statistics are computed once), in float type `T`. The training loss calls it with
/// f32; the metric functions use f64.
pub fn ssim_with_grad<T: SsimFloat>(
    a: &ImageF32,
    b: &ImageF32,
    upstream: &ImageF32,
) -> Result<(f64, ImageF32, ImageF32), MetricError> {
    check_pair(a, b)?;
    check_pair(a, upstream)?;
    let (w, h) = (a.width, a.height);
    let (x, y, u) = (planar::<T>(a), planar::<T>(b), planar::<T>(upstream));
    let g = taps_as::<T>();
    let per: Vec<(Vec<T>, Vec<T>)> = x
        .par_iter()
        .zip(&y)
        .zip(&u)
        .map(|((xc, yc), uc)| {
            let st = channel_stats(xc, yc, w, h, &g);
            (channel_map(&st), channel_grad(&st, xc, yc, uc, w, h, &g))
        })
        .collect();
    let (maps, grads): (Vec<Vec<T>>, Vec<Vec<T>>) = per.into_iter().unzip();
    Ok((
        mean_of(&maps, w * h),
        interleave(&maps, w, h),
        interleave(&grads, w, h),
    ))
}

/// Mean SSIM of `a` (rendered) against `b` (target), 3DGS definition, in f64.
pub fn ssim(a: &ImageF32, b: &ImageF32) -> Result<f64, MetricError> {
    check_pair(a, b)?;
    Ok(ssim_planar::<f64>(&planar(a), &planar(b), a.width, a.height)?.0)
}

/// SSIM map (per pixel and channel, interleaved like the inputs) and its mean, in f64.
pub fn ssim_map(a: &ImageF32, b: &ImageF32) -> Result<(f64, ImageF32), MetricError> {
    check_pair(a, b)?;
    let (mean, maps) = ssim_planar::<f64>(&planar(a), &planar(b), a.width, a.height)?;
    Ok((mean, interleave(&maps, a.width, a.height)))
}

/// Gradient of Σ upstream·S_map w.r.t. `a` (interleaved like the inputs), in f64.
/// `upstream` must have the image's shape; for the plain mean SSIM it is 1/(W·H·C).
pub fn ssim_backward(
    a: &ImageF32,
    b: &ImageF32,
    upstream: &ImageF32,
) -> Result<ImageF32, MetricError> {
    check_pair(a, b)?;
    check_pair(a, upstream)?;
    let g =
        ssim_backward_planar::<f64>(&planar(a), &planar(b), &planar(upstream), a.width, a.height)?;
    Ok(interleave(&g, a.width, a.height))
}

fn interleave<T: SsimFloat>(planes: &[Vec<T>], w: usize, h: usize) -> ImageF32 {
    let c = planes.len();
    let mut out = ImageF32::new(w, h, c);
    for (ci, plane) in planes.iter().enumerate() {
        for (p, &v) in plane.iter().enumerate() {
            out.data[p * c + ci] = v.widen() as f32;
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

    /// The planar entry points (SSIM loss and its gradient) refuse every bad shape with
    /// the right error: channel counts that differ, no channels, a zero width or height,
    /// planes of the wrong length (the cases cargo-mutants found untested).
    #[test]
    fn planar_shapes_are_checked() {
        let planes = |c: usize, n: usize| vec![vec![0.5f32; n]; c];
        let ok = planes(3, 8);
        assert!(ssim_planar(&ok, &ok, 4, 2).is_ok());
        assert!(matches!(
            ssim_planar(&ok, &planes(2, 8), 4, 2),
            Err(MetricError::ShapeMismatch {
                a: (4, 2, 3),
                b: (4, 2, 2)
            })
        ));
        let none: Vec<Vec<f32>> = Vec::new();
        assert!(matches!(
            ssim_planar(&none, &none, 4, 2),
            Err(MetricError::Empty((4, 2, 0)))
        ));
        for (w, h) in [(0, 4), (4, 0)] {
            let e = planes(3, 0);
            assert!(
                matches!(ssim_planar(&e, &e, w, h), Err(MetricError::Empty(_))),
                "{w}x{h}"
            );
        }
        // 6 = 4 + 2 and 2 = 4 / 2 samples: both wrong for 4×2
        for n in [6, 2] {
            let bad = planes(3, n);
            assert!(
                matches!(
                    ssim_planar(&bad, &bad, 4, 2),
                    Err(MetricError::BadLength { expected: 8, got }) if got == n
                ),
                "{n} samples"
            );
        }
        let up = planes(3, 8);
        assert!(ssim_backward_planar(&ok, &ok, &up, 4, 2).is_ok());
        assert!(matches!(
            ssim_backward_planar(&ok, &ok, &planes(3, 6), 4, 2),
            Err(MetricError::BadLength {
                expected: 8,
                got: 6
            })
        ));
        assert!(matches!(
            ssim_backward_planar(&ok, &ok, &planes(1, 8), 4, 2),
            Err(MetricError::ShapeMismatch { .. })
        ));
    }

    /// The interleaved map and gradient of a 3-channel image are the planar results put
    /// back pixel by pixel (with one channel any index mix-up would be invisible).
    #[test]
    fn interleaved_results_match_the_planar_core_channel_by_channel() {
        let mut rng = Rng::new(41);
        let (a, b, u) = (
            random_image(13, 7, 3, &mut rng),
            random_image(13, 7, 3, &mut rng),
            random_image(13, 7, 3, &mut rng),
        );
        let (pa, pb, pu) = (planar::<f64>(&a), planar::<f64>(&b), planar::<f64>(&u));
        let (_, map) = ssim_map(&a, &b).unwrap();
        let (_, pmap) = ssim_planar(&pa, &pb, 13, 7).unwrap();
        let grad = ssim_backward(&a, &b, &u).unwrap();
        let pgrad = ssim_backward_planar(&pa, &pb, &pu, 13, 7).unwrap();
        for p in 0..13 * 7 {
            for c in 0..3 {
                assert_eq!(
                    map.data[p * 3 + c],
                    pmap[c][p] as f32,
                    "map pixel {p} channel {c}"
                );
                assert_eq!(
                    grad.data[p * 3 + c],
                    pgrad[c][p] as f32,
                    "grad pixel {p} channel {c}"
                );
            }
        }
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
        // Neither image black (a sum in place of the difference would pass the case
        // above; found by cargo-mutants): 0.25 vs 0.75 → MSE 0.25 → 10·log10 4 dB, and
        // a non-black image against itself is capped too.
        let g = ImageF32::from_vec(2, 1, 1, vec![0.25, 0.25]).unwrap();
        let h = ImageF32::from_vec(2, 1, 1, vec![0.75, 0.75]).unwrap();
        assert!((psnr(&g, &h).unwrap() - 10.0 * 4f64.log10()).abs() < 1e-9);
        assert_eq!(psnr(&h, &h).unwrap(), PSNR_CAP_DB);
        assert!((mse(&h, &g).unwrap() - 0.25).abs() < 1e-12);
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
        let (mean, map, grad) = ssim_with_grad::<f64>(&a, &b, &u).unwrap();
        let (mean2, map2) = ssim_map(&a, &b).unwrap();
        assert_eq!(mean, mean2);
        assert_eq!(map, map2);
        assert_eq!(grad, ssim_backward(&a, &b, &u).unwrap());
        // the f32 path (training) agrees to f32 precision
        let (m32, map32, g32) = ssim_with_grad::<f32>(&a, &b, &u).unwrap();
        assert!((m32 - mean).abs() < 1e-5);
        let close = |x: &ImageF32, y: &ImageF32, tol: f32| {
            x.data
                .iter()
                .zip(&y.data)
                .all(|(p, q)| (p - q).abs() <= tol * (1.0 + q.abs()))
        };
        assert!(close(&map32, &map, 1e-4));
        assert!(close(&g32, &grad, 1e-3));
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

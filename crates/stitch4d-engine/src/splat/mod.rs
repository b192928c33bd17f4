//! Owns the SpacetimeGS 4D Gaussian model (`model`) and the differentiable CPU reference
//! rasterizer: EWA projection, 16×16 tile binning, per-tile depth sort, front-to-back
//! blending, the Full-appearance MLP decoder, and the analytic backward pass. The CPU
//! backend is the reference a GPU backend is tested against (same `Backend` trait).
//!
//! The core is generic over the float type (`Real`: `f32` for speed, `f64` for the
//! finite-difference gradient checks), so the test path runs the same code as training.
//!
//! Files: `model` (parameters, layout, formulas), `consts` (pinned constants with
//! sources), `project` (time functions + EWA projection, forward and backward per
//! Gaussian), `raster_fwd` / `raster_bwd` (tiles), `decoder` (Full MLP), `backend`
//! (`Backend` trait, `CpuBackend` workspace, output semantics), `bench` (`stitch4d bench`).
//!
//! Typical use (one training step on one view):
//! ```no_run
//! # use stitch4d_engine::splat::*;
//! # fn step(model: &Gaussians, cam: &stitch4d_core::geometry::PinholeCamera, d_color: &[f32])
//! # -> Result<(), SplatError> {
//! let mut backend = CpuBackend::<f32>::new(); // keep it: buffers are reused
//! let mut grads = model.zeros_like();
//! let out = backend.forward(model, cam, 0.25, &RenderOptions::default())?;
//! let _ = &out.color; // compute the loss and dL/dcolor from it
//! let up = PixelGrads { color: d_color, alpha: None, depth: None };
//! let stats = backend.backward(model, &up, &mut grads)?; // grads += dL/dθ
//! let _ = stats.mean2d_grad_norm; // densification statistic
//! # Ok(()) }
//! ```
//!
//! CPU design: projection is parallel over Gaussians; binning is a counting sort into
//! tiles (parallel per chunk of Gaussians, see `raster_fwd::bin_intersections`) followed
//! by a parallel per-tile depth sort, and the splat data is then gathered
//! into intersection order so tile loops stream memory; forward runs one rayon task per
//! tile row, backward one per tile. Each tile walks its splats front to back and each
//! splat visits only the pixels of its α ≥ 1/255 ellipse (exact, see `raster_fwd`).
//! Backward writes one gradient row per (tile, splat) intersection and reduces them per
//! Gaussian in a fixed order: no atomics, and results do not depend on the thread count.

pub mod backend;
pub mod bench;
pub mod consts;
pub mod decoder;
pub mod model;
pub mod project;
mod raster_bwd;
mod raster_fwd;
#[cfg(test)]
mod tests;

pub use backend::{
    render, Backend, BackwardTimings, CpuBackend, PixelGrads, RenderOptions, RenderOutput,
    RenderStats, StageTotals, ViewStats,
};
pub use model::{Appearance, Gaussian, Gaussians, Gradients, ParamGroup, MLP_HIDDEN};

use crate::geometry::{padded_cubemap_to_erp, CubeFace, Cubemap, Erp, PinholeCamera, Pose};
use crate::img::ImageF32;

/// Accumulated opacity from which a rendered pixel counts as showing a surface: its depth
/// is reported there and NaN ("no measurement", REP 118) below it.
pub const MIN_SURFACE_ALPHA: f32 = 0.5;

/// An equirectangular render: colour (3 channels), alpha (1 channel) and range (1 channel:
/// metres along each pixel's ray from the panorama centre, NaN where alpha is below
/// [`MIN_SURFACE_ALPHA`]).
#[derive(Clone, Debug)]
pub struct ErpRender {
    pub color: ImageF32,
    pub alpha: ImageF32,
    pub range: ImageF32,
}

/// Pixels beyond each edge of a cube face of `face_size` px that `render_erp` renders
/// and blends across (1/16 of the face, at least 2: ~27 % more pixels per face). Chosen
/// on `splat::tests::erp_render_has_no_steps_at_the_cube_face_edges` (256 × 128): with
/// splats 3–8 m away the mean column step at the face edges fell from 0.016 (above every
/// other column) to 0.0076 (below 90 % of them); 1/32 gave 0.0070, 1/8 0.0086. Splats
/// 1.2–2.5 m away, large against their distance, still leave a step (0.134 unpadded →
/// 0.028 at 1/16, 0.014 at 1/8): the faces' EWA linearisations disagree by more than a
/// blend can hide.
pub fn erp_face_pad(face_size: usize) -> usize {
    (face_size / 16).max(2)
}

/// Renders a 360° panorama at `pano_pose` (body frame, as for cameras): the six cube faces
/// (`CubeFace`, 90° pinholes of `face_size` px, each with `erp_face_pad(face_size)` more
/// pixels beyond every edge) are rasterized, then resampled to `erp` with
/// `geometry::padded_cubemap_to_erp`, which blends neighbouring faces across each edge:
/// the EWA projection linearises a splat about each face's own view direction, so faces
/// cut at their edges disagree there, and the panorama showed steps of up to 6.5 levels
/// exactly at ±45° and ±135°. Choose `face_size ≈ erp.width / 4` for about one face pixel
/// per panorama pixel at the equator.
/// The range is the blended `Σ w·z` times each face pixel's ray length, resampled, then
/// divided by the resampled alpha (so partly covered pixels are not pulled towards 0).
pub fn render_erp<B: Backend<f32>>(
    backend: &mut B,
    model: &Gaussians<f32>,
    pano_pose: &Pose,
    erp: Erp,
    face_size: usize,
    t: f64,
    opts: &RenderOptions<f32>,
) -> Result<ErpRender, SplatError> {
    let pad = erp_face_pad(face_size);
    let intr = CubeFace::padded_intrinsics(face_size, pad);
    let n = intr.width;
    let ray_len: Vec<f32> = (0..n * n)
        .map(|i| {
            let (x, y) = (i % n, i / n);
            intr.ray(x as f64 + 0.5, y as f64 + 0.5).length() as f32
        })
        .collect();
    let mut colors = Vec::with_capacity(6);
    let mut alphas = Vec::with_capacity(6);
    let mut ranges = Vec::with_capacity(6);
    for face in CubeFace::ALL {
        let cam = PinholeCamera {
            intrinsics: intr,
            pose: Pose::new(pano_pose.rotation * face.rotation(), pano_pose.translation),
        };
        let out = backend.forward(model, &cam, t, opts)?;
        colors.push(out.color_image());
        alphas.push(out.alpha_image());
        let mut r = out.depth_image();
        r.data.iter_mut().zip(&ray_len).for_each(|(d, k)| *d *= k);
        ranges.push(r);
    }
    let resample = |faces: Vec<ImageF32>| {
        padded_cubemap_to_erp(
            &Cubemap {
                size: face_size,
                faces,
            },
            pad,
            erp,
        )
    };
    let color = resample(colors);
    let alpha = resample(alphas);
    let mut range = resample(ranges);
    for (r, a) in range.data.iter_mut().zip(&alpha.data) {
        *r = if *a >= MIN_SURFACE_ALPHA {
            *r / *a
        } else {
            f32::NAN
        };
    }
    Ok(ErpRender {
        color,
        alpha,
        range,
    })
}

/// The input checks every backend makes before rendering: valid intrinsics, a finite
/// time, consistent parameter shapes, finite MLP weights, a background of the model's
/// feature dimension (or none).
pub fn check_render_inputs<F: Real>(
    model: &Gaussians<F>,
    camera: &PinholeCamera,
    t: f64,
    opts: &RenderOptions<F>,
) -> Result<(), SplatError> {
    camera
        .intrinsics
        .validate()
        .map_err(|e| SplatError::Camera(e.to_string()))?;
    if !t.is_finite() {
        return Err(SplatError::Camera(format!("time {t} is not finite")));
    }
    model.validate_shape()?;
    if let Some(k) = model.mlp.iter().position(|v| !v.is_finite()) {
        return Err(SplatError::NonFinite {
            what: "mlp".into(),
            index: k,
        });
    }
    let fd = model.appearance.feature_dim();
    if !opts.background.is_empty() && opts.background.len() != fd {
        return Err(SplatError::Shape {
            what: "background".into(),
            expected: fd,
            got: opts.background.len(),
        });
    }
    Ok(())
}

/// The input checks every backend makes in `backward` once its saved forward matches the
/// model: gradients of the model's appearance and shape, upstream images of the rendered
/// `np` pixels.
pub fn check_backward_inputs<F: Real>(
    model: &Gaussians<F>,
    up: &PixelGrads<F>,
    grads: &Gradients<F>,
    np: usize,
) -> Result<(), SplatError> {
    let check_len = |what: &str, got: usize, expected: usize| {
        if got == expected {
            Ok(())
        } else {
            Err(SplatError::Shape {
                what: what.into(),
                expected,
                got,
            })
        }
    };
    if grads.appearance != model.appearance {
        return Err(SplatError::Appearance);
    }
    grads.validate_shape()?;
    check_len("gradient model", grads.len(), model.len())?;
    check_len("gradient MLP", grads.mlp.len(), model.mlp.len())?;
    check_len("dL/dcolor", up.color.len(), np * 3)?;
    if let Some(a) = up.alpha {
        check_len("dL/dalpha", a.len(), np)?;
    }
    if let Some(d) = up.depth {
        check_len("dL/ddepth", d.len(), np)?;
    }
    Ok(())
}

/// Errors from model validation and rendering.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SplatError {
    /// Occurs when a buffer (parameter group, gradient image, mask) has the wrong length.
    #[error("{what}: expected {expected} values, got {got}")]
    Shape {
        what: String,
        expected: usize,
        got: usize,
    },
    /// Occurs when a parameter is NaN or infinite.
    #[error("{what}: non-finite value at flat index {index}")]
    NonFinite { what: String, index: usize },
    /// Occurs when an index (gather) is out of range.
    #[error("index {index} out of range for {len} Gaussians")]
    Index { index: usize, len: usize },
    /// Occurs when two models with different appearance are combined.
    #[error("appearance mismatch between models")]
    Appearance,
    /// Occurs when camera intrinsics are invalid.
    #[error("bad camera: {0}")]
    Camera(String),
    /// Occurs when `backward` is called without a matching `forward` before it.
    #[error("backward called without a matching forward pass: {0}")]
    NoForward(String),
    /// Occurs when a backend cannot run the request (GPU errors, missing features).
    #[error("render backend: {0}")]
    Backend(String),
}

/// The float type the rasterizer is generic over (`f32` and `f64`).
pub trait Real:
    num_traits::Float
    + Send
    + Sync
    + Copy
    + Default
    + std::fmt::Debug
    + std::ops::AddAssign
    + std::ops::SubAssign
    + std::ops::MulAssign
    + std::iter::Sum
    + 'static
{
    /// Converts a literal / f64 value (rounds for f32).
    fn lit(x: f64) -> Self;
    /// Widens to f64.
    fn as_f64(self) -> f64;
    /// Converts a pixel index (one instruction, unlike going through f64).
    fn from_i32(x: i32) -> Self;
    /// `e^{−σ}` for the rasterizer's σ ∈ [0, ~6] (σ ≤ ln 255 + 1e-3 after the cut). f64:
    /// the exact `exp`; f32: a branch-free polynomial (`fast_exp_neg_f32`).
    fn exp_neg_sigma(self) -> Self;
    /// `e^x` for |x| ≤ 87 (f64: exact `exp`; f32: `fast_exp_f32`).
    fn exp_fast(self) -> Self;
    /// Rows the blend's `RowWalker` steps between exact starts: f32 8 (its drift stays
    /// below the polynomial exp's error), f64 2 (the finite-difference checks resolve
    /// ~1e-14 of the loss; the walk's code path is still exercised).
    const WALK_RESYNC_ROWS: u8;
}

/// `e^{−x}` for x ∈ [0, 87] in f32 without libm (x is clamped into that range); see
/// `fast_exp_f32`.
#[inline(always)]
pub fn fast_exp_neg_f32(x: f32) -> f32 {
    fast_exp_f32(-x.clamp(0.0, 87.0))
}

/// `e^y` for y ∈ [−87, 87] in f32 without libm (y is clamped into that range):
/// `e^y = 2^k·e^r` with `k = round(y·log2 e)`, `r = y − k·ln 2` (Cody–Waite split of ln 2,
/// |r| ≤ 0.35) and a degree-6 Taylor polynomial for `e^r` (truncation ≤ r⁷/7! ≈ 1.3e-7
/// relative, about one f32 ulp). About 3× cheaper than glibc `expf` in the blend loops.
#[inline(always)]
pub fn fast_exp_f32(y: f32) -> f32 {
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    let y = y.clamp(-87.0, 87.0);
    // Round y·log2(e) to the nearest integer with the 1.5·2²³ trick (no saturating
    // float→int conversion): adding it leaves k in the low mantissa bits.
    const MAGIC: f32 = 12_582_912.0;
    let tk = y * std::f32::consts::LOG2_E + MAGIC;
    let k = tk - MAGIC;
    // Wrapping integer ops: no overflow-check branches in the dev profile, so LLVM can
    // vectorise callers that evaluate several lanes (k ∈ [−126, 126], nothing wraps).
    let ki = (tk.to_bits() as i32).wrapping_sub(MAGIC.to_bits() as i32);
    let r = y - k * LN2_HI - k * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    let scale = f32::from_bits((ki.wrapping_add(127) as u32) << 23);
    p * scale
}

impl Real for f32 {
    const WALK_RESYNC_ROWS: u8 = 8;
    #[inline(always)]
    fn lit(x: f64) -> Self {
        x as f32
    }
    #[inline(always)]
    fn as_f64(self) -> f64 {
        self as f64
    }
    #[inline(always)]
    fn exp_neg_sigma(self) -> Self {
        fast_exp_neg_f32(self)
    }
    #[inline(always)]
    fn exp_fast(self) -> Self {
        fast_exp_f32(self)
    }
    #[inline(always)]
    fn from_i32(x: i32) -> Self {
        x as f32
    }
}

impl Real for f64 {
    const WALK_RESYNC_ROWS: u8 = 2;
    #[inline(always)]
    fn lit(x: f64) -> Self {
        x
    }
    #[inline(always)]
    fn as_f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn exp_neg_sigma(self) -> Self {
        (-self).exp()
    }
    #[inline(always)]
    fn exp_fast(self) -> Self {
        self.exp()
    }
    #[inline(always)]
    fn from_i32(x: i32) -> Self {
        x as f64
    }
}

#[cfg(test)]
mod exp_tests {
    #[test]
    fn fast_exp_is_accurate_to_about_an_ulp() {
        let mut worst = 0.0f64;
        for i in 0..=20000 {
            let x = i as f32 * 6.0 / 20000.0;
            let e = (-(x as f64)).exp();
            let rel = ((super::fast_exp_neg_f32(x) as f64) - e).abs() / e;
            worst = worst.max(rel);
        }
        assert!(worst < 3e-7, "{worst}");
        assert_eq!(super::fast_exp_neg_f32(0.0), 1.0);
        for i in -8000..=8000 {
            let y = i as f32 * 0.01;
            let e = (y as f64).exp();
            let rel = ((super::fast_exp_f32(y) as f64) - e).abs() / e;
            assert!(rel < 3e-7, "{y}: {rel}");
        }
    }
}

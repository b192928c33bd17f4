//! Owns the monocular depth provider: a user-supplied ONNX model (e.g. Depth Anything V2
//! Small, Yang et al. 2024) run with `tract-onnx` on the six cube faces of each panorama,
//! each face aligned to metric scale by a reference depth (the cross-location stereo with
//! its ground-plane prior), resampled back to an ERP range map with a confidence.
//! Does not own the reference stereo (`depth::stereo`) or model files (the user's).
//!
//! # Model contract
//! - exactly one input, `f32`, NCHW `[1, 3, H, W]`, RGB normalised per channel as
//!   `(x − mean_c) / std_c` with x in [0, 1] (ImageNet mean/std by default, see
//!   [`MonoParams`]);
//! - first output `f32` of shape `[1, h, w]` or `[1, 1, h, w]`: *relative inverse depth*
//!   (disparity: affine-invariant, larger = nearer), the Depth Anything / MiDaS convention
//!   (Ranftl et al. 2020). (h, w) may differ from (H, W); it is resampled bilinearly.
//! - H, W: taken from the model's input fact when fixed, else
//!   `MonoParams::input_size` rounded to a multiple of 14 (the ViT patch size), square.
//!
//! # Panoramas
//! The model runs on the six cube faces (`geometry::CubeFace`, 90° each by default;
//! `face_fov_deg` > 90 gives each face a margin of context across the seams, the output
//! is always taken from the face a direction falls on). A face's disparity d is affine in
//! the inverse *z-depth* of that face, so the alignment is per face, in z:
//! the reference range r along a ray with optical-frame direction (x, y, 1) is
//! z = r / ‖(x, y, 1)‖, and
//!     s·d + t ≈ 1/z_ref
//! is solved by weighted least squares on the *relative* residual e = (s·d + t)·z_ref − 1
//! (so near and far pixels count alike, as in AbsRel), started from a robust line through
//! the medians of 8 disparity bins and refined by IRLS with Tukey's biweight
//! (c = 4.685·σ, σ = 1.4826·MAD of e; Holland & Welsch 1977). Range is then
//! r = ‖(x, y, 1)‖ / (s·d + t); values at or beyond `sky_range` (or non-positive) become
//! `sky_range`.
//!
//! Reference pixels: the reference provider's range where its confidence is at least
//! `min_reference_confidence` and the range at most `max_reference_range`, weighted by the
//! confidence; where it is not confident and the camera height is known, the ground-plane
//! range below the horizon with weight `ground_weight` (an upper bound of the true range:
//! objects on the road are outliers the robust fit discards).
//!
//! A face with too few reference pixels, no disparity contrast or a fit with s ≤ 0 is
//! *degenerate* (so is a face whose disparity has no contrast, e.g. a level camera's Down
//! face over flat road: one fronto-parallel plane has constant d and no identifiable
//! scale): with [`FitFallback::Reference`] (default) its pixels take the combined
//! reference (stereo where confident, else the ground plane, else the stereo fill, with
//! their confidences), with [`FitFallback::Error`] estimation fails with
//! [`MonoError::Degenerate`]. [`FaceFit`] records what happened per face
//! ([`OnnxMonoDepth::estimate_aligned`]).
//!
//! Confidence per pixel = face quality q × reference agreement, q = inlier fraction ×
//! exp(−σ / 0.1), agreement = exp(−(e/0.15)²) where a confident reference exists, else 1;
//! sky pixels get at most `SKY_CONFIDENCE`.

use super::{ground_prior_map, DepthError, DepthInputs, DepthMap, DepthProvider};
use crate::geometry::{erp_to_pinhole, optical_to_body_rotation, CubeFace, Erp, Pinhole};
use crate::img::ImageF32;
use glam::{DQuat, DVec2};
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The ONNX runtime (tract-onnx), behind the `onnx` feature: without it, loading a model
/// is an error that says how to build with one.
mod onnx;

/// Confidence cap of pixels set to the sky range.
pub const SKY_CONFIDENCE: f32 = 0.05;
/// ViT patch size of Depth Anything; dynamic input sizes are rounded to a multiple of it.
pub const PATCH: usize = 14;

/// Errors of the monocular provider (wrapped in `DepthError::Mono`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MonoError {
    /// Occurs when the file is missing or is not a loadable ONNX model.
    #[error("cannot load ONNX model {path}: {reason}")]
    Load { path: String, reason: String },
    /// Occurs when the model's input breaks the contract (count, rank, channels, type).
    #[error("ONNX model {path}: input {detail}")]
    Input { path: String, detail: String },
    /// Occurs when the model's output breaks the contract (rank, channels, type).
    #[error("ONNX model {path}: output {detail}")]
    Output { path: String, detail: String },
    /// Occurs when tract fails to run the model.
    #[error("ONNX model {path}: inference failed on camera {camera} face {face:?}: {reason}")]
    Run {
        path: String,
        camera: usize,
        face: CubeFace,
        reason: String,
    },
    /// Occurs when the model outputs NaN or ±∞.
    #[error(
        "ONNX model {path}: {count} non-finite output values on camera {camera} face {face:?}"
    )]
    NonFiniteOutput {
        path: String,
        camera: usize,
        face: CubeFace,
        count: usize,
    },
    /// Occurs (with `FitFallback::Error`) when a face cannot be aligned.
    #[error("camera {camera} face {face:?}: degenerate alignment: {reason}")]
    Degenerate {
        camera: usize,
        face: CubeFace,
        reason: DegenerateFit,
    },
    /// Occurs when `MonoParams` are unusable.
    #[error("invalid mono-depth parameters: {0}")]
    Params(String),
}

impl From<MonoError> for DepthError {
    fn from(e: MonoError) -> Self {
        DepthError::Mono(Box::new(e))
    }
}

/// Why a face's scale/shift fit was rejected.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum DegenerateFit {
    #[error("{have} reference pixels, need {need}")]
    TooFewReference { have: usize, need: usize },
    #[error("model disparity has no contrast over the reference pixels")]
    NoContrast,
    #[error("fitted scale {scale} ≤ 0 (disparity must grow toward the camera)")]
    NonPositiveScale { scale: f64 },
    #[error("fit is not finite")]
    NonFinite,
}

/// What to do with a face whose alignment is degenerate.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FitFallback {
    /// Use the reference range and confidence for that face's pixels.
    Reference,
    /// Fail with `MonoError::Degenerate`.
    Error,
}

/// Parameters of [`OnnxMonoDepth`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MonoParams {
    /// Face size when the model's input H, W are not fixed (rounded to a multiple of 14;
    /// 518 is Depth Anything V2's training size). Read at load time.
    pub input_size: usize,
    /// Per-channel RGB normalisation (x − mean)/std, x in [0, 1].
    pub mean: [f32; 3],
    pub std: [f32; 3],
    /// Field of view of each cube face, in [90, 150) degrees.
    pub face_fov_deg: f64,
    /// Reference pixels below this confidence are not used as stereo references.
    pub min_reference_confidence: f32,
    /// Reference ranges beyond this (far fill, sky) are not used.
    pub max_reference_range: f32,
    /// Weight of ground-plane reference pixels (0 disables the ground prior).
    pub ground_weight: f32,
    /// A face needs at least this many reference pixels …
    pub min_reference_pixels: usize,
    /// … and at least this fraction of its pixels.
    pub min_reference_fraction: f64,
    /// IRLS iterations after the robust start.
    pub irls_iterations: usize,
    /// Range written where the aligned inverse depth is ≤ 1/sky_range (sky).
    pub sky_range: f32,
    /// Smallest range written.
    pub min_range: f32,
    pub fallback: FitFallback,
}

impl Default for MonoParams {
    fn default() -> Self {
        Self {
            input_size: 518,
            mean: [0.485, 0.456, 0.406],
            std: [0.229, 0.224, 0.225],
            face_fov_deg: 90.0,
            min_reference_confidence: 0.3,
            max_reference_range: 120.0,
            ground_weight: 0.3,
            min_reference_pixels: 32,
            min_reference_fraction: 0.01,
            irls_iterations: 10,
            sky_range: 200.0,
            min_range: 0.1,
            fallback: FitFallback::Reference,
        }
    }
}

impl MonoParams {
    pub fn validate(&self) -> Result<(), MonoError> {
        let bad = |m: &str| Err(MonoError::Params(m.to_string()));
        if self.input_size < PATCH || self.input_size > 4096 {
            return bad("input_size must be in [14, 4096]");
        }
        if !(self.face_fov_deg >= 90.0 && self.face_fov_deg < 150.0) {
            return bad("face_fov_deg must be in [90, 150)");
        }
        if self.std.iter().any(|s| !(s.is_finite() && *s > 0.0))
            || self.mean.iter().any(|m| !m.is_finite())
        {
            return bad("mean must be finite and std > 0");
        }
        if !(self.sky_range.is_finite() && self.min_range > 0.0 && self.sky_range > self.min_range)
        {
            return bad("need 0 < min_range < sky_range < ∞");
        }
        if !(self.ground_weight >= 0.0 && self.ground_weight.is_finite()) {
            return bad("ground_weight must be ≥ 0");
        }
        if !(0.0..1.0).contains(&self.min_reference_fraction) || self.min_reference_pixels < 3 {
            return bad("min_reference_fraction must be in [0, 1) and min_reference_pixels ≥ 3");
        }
        Ok(())
    }

    /// The face size used for a model without fixed input size.
    pub fn rounded_input_size(&self) -> usize {
        (((self.input_size + PATCH / 2) / PATCH) * PATCH).max(PATCH)
    }
}

/// The alignment of one cube face of one camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FaceFit {
    pub face: CubeFace,
    /// s and t of s·d + t ≈ 1/z (NaN when degenerate).
    pub scale: f64,
    pub shift: f64,
    /// Reference pixels (stereo + ground) offered to the fit.
    pub reference_pixels: usize,
    /// Weighted fraction of reference pixels inside the Tukey cut-off.
    pub inlier_fraction: f64,
    /// Robust scale σ of the relative residual.
    pub residual_sigma: f64,
    /// `Some` when the face fell back to the reference.
    pub degenerate: Option<DegenerateFit>,
}

/// Which layout the output has.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum OutputRank {
    Three,
    Four,
}

/// The monocular provider: see the module docs.
pub struct OnnxMonoDepth {
    model: onnx::Model,
    model_path: PathBuf,
    name: String,
    /// Model input (H, W).
    input_hw: (usize, usize),
    params: MonoParams,
    reference: Arc<dyn DepthProvider>,
}

impl std::fmt::Debug for OnnxMonoDepth {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxMonoDepth")
            .field("model_path", &self.model_path)
            .field("input_hw", &self.input_hw)
            .field("params", &self.params)
            .field("reference", &self.reference.name())
            .finish()
    }
}

impl OnnxMonoDepth {
    /// Loads and optimises the model, checking the contract; the reference provider is
    /// `SphericalSweepStereo::default()` until replaced by `with_reference`.
    pub fn load(path: &Path, params: MonoParams) -> Result<Self, DepthError> {
        params.validate()?;
        let p = path.display().to_string();
        if !path.is_file() {
            return Err(MonoError::Load {
                path: p.clone(),
                reason: "no such file".into(),
            }
            .into());
        }
        let (model, hw) = onnx::Model::load(path, params.rounded_input_size())?;
        let file = path
            .file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| p.clone());
        Ok(Self {
            model,
            model_path: path.to_path_buf(),
            name: format!("onnx-mono ({file})"),
            input_hw: hw,
            params,
            reference: Arc::new(super::SphericalSweepStereo::default()),
        })
    }

    /// Replaces the reference provider (metric scale source).
    pub fn with_reference(mut self, reference: Arc<dyn DepthProvider>) -> Self {
        self.reference = reference;
        self
    }

    /// Changes the run-time parameters (`input_size` only takes effect at load).
    pub fn with_params(mut self, params: MonoParams) -> Result<Self, DepthError> {
        params.validate()?;
        self.params = params;
        Ok(self)
    }

    pub fn params(&self) -> &MonoParams {
        &self.params
    }

    pub fn model_path(&self) -> &Path {
        &self.model_path
    }

    /// The model's input (H, W) as used per face.
    pub fn input_size(&self) -> (usize, usize) {
        self.input_hw
    }

    pub fn reference_name(&self) -> String {
        self.reference.name()
    }

    /// Face intrinsics: square pixels, `face_fov_deg` across the smaller side.
    fn face_intrinsics(&self) -> Pinhole {
        let (h, w) = self.input_hw;
        let f = 0.5 * w.min(h) as f64 / (0.5 * self.params.face_fov_deg.to_radians()).tan();
        Pinhole {
            width: w,
            height: h,
            fx: f,
            fy: f,
            cx: 0.5 * w as f64,
            cy: 0.5 * h as f64,
        }
    }

    /// Runs the model on one face image; returns disparity at the face's (H, W).
    fn infer(&self, rgb: &ImageF32, camera: usize, face: CubeFace) -> Result<Vec<f32>, MonoError> {
        let (h, w) = self.input_hw;
        let p = self.model_path.display().to_string();
        let mut data = vec![0.0f32; 3 * h * w];
        for c in 0..3 {
            let (m, s) = (self.params.mean[c], self.params.std[c]);
            for i in 0..h * w {
                data[c * h * w + i] = (rgb.data[i * 3 + c] - m) / s;
            }
        }
        let run_err = |reason: String| MonoError::Run {
            path: p.clone(),
            camera,
            face,
            reason,
        };
        let output_err = |detail: String| MonoError::Output {
            path: p.clone(),
            detail,
        };
        let (vals, shape) = self.model.run(&data, h, w).map_err(|e| match e {
            onnx::Failure::Run(reason) => run_err(reason),
            onnx::Failure::Output(detail) => output_err(detail),
        })?;
        let (oh, ow) = match output_rank(&shape).map_err(output_err)? {
            OutputRank::Three => (shape[1], shape[2]),
            OutputRank::Four => (shape[2], shape[3]),
        };
        let bad = vals.iter().filter(|v| !v.is_finite()).count();
        if bad > 0 {
            return Err(MonoError::NonFiniteOutput {
                path: p,
                camera,
                face,
                count: bad,
            });
        }
        if (oh, ow) == (h, w) {
            return Ok(vals);
        }
        // Resample the model's output grid to the face grid (bilinear, centres aligned).
        let img = ImageF32 {
            width: ow,
            height: oh,
            channels: 1,
            data: vals,
        };
        let mut out = vec![0.0f32; h * w];
        let mut px = [0.0f32];
        for y in 0..h {
            for x in 0..w {
                let sx = (x as f64 + 0.5) * ow as f64 / w as f64;
                let sy = (y as f64 + 0.5) * oh as f64 / h as f64;
                img.sample_bilinear(sx, sy, false, &mut px);
                out[y * w + x] = px[0];
            }
        }
        Ok(out)
    }

    /// Aligns the model's per-face disparity to the given reference maps (one per camera,
    /// ERP size); returns the maps and every face's fit (`CubeFace::ALL` order).
    pub fn estimate_aligned(
        &self,
        inputs: &DepthInputs,
        reference: &[DepthMap],
    ) -> Result<(Vec<DepthMap>, Vec<Vec<FaceFit>>), DepthError> {
        let erp = inputs.validate()?;
        if reference.len() != inputs.cameras.len() {
            return Err(DepthError::CountMismatch {
                have: reference.len(),
                want: inputs.cameras.len(),
            });
        }
        for (i, r) in reference.iter().enumerate() {
            super::check_size(
                &format!("reference range {i}"),
                &r.range,
                erp.width,
                erp.height,
                1,
            )?;
            super::check_size(
                &format!("reference confidence {i}"),
                &r.confidence,
                erp.width,
                erp.height,
                1,
            )?;
        }
        let jobs: Vec<(usize, usize)> = (0..inputs.cameras.len())
            .flat_map(|c| (0..CubeFace::ALL.len()).map(move |f| (c, f)))
            .collect();
        let combined: Vec<DepthMap> = inputs
            .cameras
            .par_iter()
            .zip(reference)
            .map(|(cam, r)| self.combined_reference(cam, erp, r))
            .collect();
        let faces: Vec<FaceResult> = jobs
            .par_iter()
            .map(|&(c, f)| self.face(inputs, &combined[c], c, CubeFace::ALL[f]))
            .collect::<Result<_, MonoError>>()?;
        let mut maps = Vec::with_capacity(inputs.cameras.len());
        let mut fits = Vec::with_capacity(inputs.cameras.len());
        for (c, chunk) in faces.chunks(CubeFace::ALL.len()).enumerate() {
            maps.push(self.to_erp(chunk, erp, &combined[c]));
            fits.push(chunk.iter().map(|r| r.fit).collect());
        }
        Ok((maps, fits))
    }

    /// The reference the fit uses, as an ERP map: the stereo range where it is confident
    /// (confidence ≥ `min_reference_confidence`, range ≤ `max_reference_range`), else the
    /// ground-plane range (camera height known, below the horizon) flagged by the
    /// *negative* confidence −`ground_weight`, else the stereo range with its own (low)
    /// confidence. `face` and `to_erp` read the flag.
    fn combined_reference(
        &self,
        cam: &super::DepthCamera,
        erp: Erp,
        stereo: &DepthMap,
    ) -> DepthMap {
        let prm = &self.params;
        let mut out = stereo.clone();
        let ground = match cam.height_above_ground {
            Some(h) if prm.ground_weight > 0.0 => ground_prior_map(&cam.pose, erp, h),
            _ => return out,
        };
        for i in 0..out.range.data.len() {
            if self.stereo_usable(stereo.range.data[i], stereo.confidence.data[i]) {
                continue;
            }
            let g = ground.data[i];
            if g.is_finite() && g > 0.0 && g <= prm.max_reference_range {
                out.range.data[i] = g;
                out.confidence.data[i] = -prm.ground_weight;
            }
        }
        out
    }

    fn stereo_usable(&self, r: f32, c: f32) -> bool {
        r.is_finite()
            && r > 0.0
            && r <= self.params.max_reference_range
            && c >= self.params.min_reference_confidence
    }

    /// Infers, aligns and scores one face against the combined reference.
    fn face(
        &self,
        inputs: &DepthInputs,
        reference: &DepthMap,
        camera: usize,
        face: CubeFace,
    ) -> Result<FaceResult, MonoError> {
        let cam = &inputs.cameras[camera];
        let intr = self.face_intrinsics();
        let rot = face.rotation();
        let rgb = erp_to_pinhole(&cam.image, rot, &intr, false);
        let disp = self.infer(&rgb, camera, face)?;
        let ref_r = erp_to_pinhole(&reference.range, rot, &intr, true);
        let ref_c = erp_to_pinhole(&reference.confidence, rot, &intr, true);
        let (w, h) = (intr.width, intr.height);
        // ‖(x, y, 1)‖ per pixel: range = z · norm.
        let norm: Vec<f64> = (0..h * w)
            .map(|i| {
                intr.ray((i % w) as f64 + 0.5, (i / w) as f64 + 0.5)
                    .length()
            })
            .collect();
        let prm = &self.params;
        let mut samples = Vec::new();
        // Per pixel: index into `samples` of its confident stereo reference, if any.
        let mut stereo_ref = vec![usize::MAX; h * w];
        for i in 0..h * w {
            let (r, c) = (ref_r.data[i], ref_c.data[i]);
            if self.stereo_usable(r, c) {
                stereo_ref[i] = samples.len();
                samples.push(Sample {
                    d: disp[i] as f64,
                    y: norm[i] / r as f64,
                    w: c as f64,
                });
            } else if c < 0.0 {
                // Ground-plane pixel (see `combined_reference`).
                samples.push(Sample {
                    d: disp[i] as f64,
                    y: norm[i] / r as f64,
                    w: -c as f64,
                });
            }
        }
        let need = prm
            .min_reference_pixels
            .max((prm.min_reference_fraction * (h * w) as f64).ceil() as usize);
        let fit = robust_affine_fit(&samples, need, prm.irls_iterations);
        let (s, t, sigma, inliers) = match fit {
            Ok(f) => f,
            Err(reason) => {
                if prm.fallback == FitFallback::Error {
                    return Err(MonoError::Degenerate {
                        camera,
                        face,
                        reason,
                    });
                }
                tracing::debug!(
                    "mono depth camera {camera} face {face:?}: {reason}; using the reference"
                );
                return Ok(FaceResult {
                    inv_range: Vec::new(),
                    confidence: Vec::new(),
                    fit: FaceFit {
                        face,
                        scale: f64::NAN,
                        shift: f64::NAN,
                        reference_pixels: samples.len(),
                        inlier_fraction: 0.0,
                        residual_sigma: f64::NAN,
                        degenerate: Some(reason),
                    },
                });
            }
        };
        let quality = (inliers * (-sigma / 0.1).exp()).clamp(0.0, 1.0) as f32;
        let mut inv_range = vec![0.0f32; h * w];
        let mut confidence = vec![quality; h * w];
        for i in 0..h * w {
            let inv_z = s * disp[i] as f64 + t;
            inv_range[i] = (inv_z / norm[i]) as f32;
            if stereo_ref[i] != usize::MAX {
                let smp = &samples[stereo_ref[i]];
                let e = inv_z / smp.y - 1.0;
                confidence[i] = quality * (-(e / 0.15).powi(2)).exp() as f32;
            }
        }
        Ok(FaceResult {
            inv_range,
            confidence,
            fit: FaceFit {
                face,
                scale: s,
                shift: t,
                reference_pixels: samples.len(),
                inlier_fraction: inliers,
                residual_sigma: sigma,
                degenerate: None,
            },
        })
    }

    /// Resamples one camera's six faces into an ERP range + confidence map.
    /// Degenerate faces take the combined reference (stereo, else ground plane).
    fn to_erp(&self, faces: &[FaceResult], erp: Erp, reference: &DepthMap) -> DepthMap {
        let intr = self.face_intrinsics();
        let inv_rot: Vec<DQuat> = CubeFace::ALL
            .iter()
            .map(|f| (f.rotation() * optical_to_body_rotation()).conjugate())
            .collect();
        let (fw, fh) = (intr.width, intr.height);
        let mut range = ImageF32::new(erp.width, erp.height, 1);
        let mut conf = ImageF32::new(erp.width, erp.height, 1);
        let prm = &self.params;
        let inv_sky = 1.0 / prm.sky_range;
        for v in 0..erp.height {
            for u in 0..erp.width {
                let d = erp.pixel_dir(u, v);
                let fi = CubeFace::ALL
                    .iter()
                    .position(|f| *f == CubeFace::of_dir(d))
                    .unwrap_or(0);
                let fr = &faces[fi];
                if fr.fit.degenerate.is_some() {
                    range.set(u, v, 0, reference.range.get(u, v, 0));
                    conf.set(u, v, 0, reference.confidence.get(u, v, 0).abs());
                    continue;
                }
                let uv = intr
                    .project(inv_rot[fi] * d)
                    .unwrap_or(DVec2::new(0.5 * fw as f64, 0.5 * fh as f64));
                let q = bilinear(&fr.inv_range, fw, fh, uv);
                let c = bilinear(&fr.confidence, fw, fh, uv);
                let (r, c) = if q.is_finite() && q > inv_sky {
                    ((1.0 / q).max(prm.min_range), c)
                } else {
                    (prm.sky_range, c.min(SKY_CONFIDENCE))
                };
                range.set(u, v, 0, r);
                conf.set(u, v, 0, c.clamp(0.0, 1.0));
            }
        }
        DepthMap {
            range,
            confidence: conf,
        }
    }
}

impl DepthProvider for OnnxMonoDepth {
    /// The model's file and the reference that sets its metric scale.
    fn name(&self) -> String {
        format!(
            "{} aligned per cube face by {}",
            self.name,
            self.reference.name()
        )
    }

    fn history_frames(&self) -> usize {
        self.reference.history_frames()
    }

    /// Runs the reference provider, then aligns the model to it.
    fn estimate_with_confidence(&self, inputs: &DepthInputs) -> Result<Vec<DepthMap>, DepthError> {
        let reference = self.reference.estimate_with_confidence(inputs)?;
        let (maps, fits) = self.estimate_aligned(inputs, &reference)?;
        let faces = fits.iter().map(Vec::len).sum::<usize>();
        let fell_back = fits
            .iter()
            .flatten()
            .filter(|x| x.degenerate.is_some())
            .count();
        if fell_back > 0 {
            tracing::debug!(
                "frame {:?}: {fell_back} of {faces} cube faces use the reference depth",
                inputs.frame_index
            );
        }
        Ok(maps)
    }
}

/// Checks an output shape against the contract.
fn output_rank(shape: &[usize]) -> Result<OutputRank, String> {
    let rank = match shape.len() {
        3 => OutputRank::Three,
        4 => OutputRank::Four,
        r => {
            return Err(format!(
                "rank is {r} (shape {shape:?}), expected [1,H,W] or [1,1,H,W]"
            ))
        }
    };
    if shape[0] != 1 {
        return Err(format!(
            "batch is {} (shape {shape:?}), expected 1",
            shape[0]
        ));
    }
    if rank == OutputRank::Four && shape[1] != 1 {
        return Err(format!(
            "has {} channels (shape {shape:?}), expected 1",
            shape[1]
        ));
    }
    if shape.contains(&0) {
        return Err(format!("is empty (shape {shape:?})"));
    }
    Ok(rank)
}

/// One face's aligned inverse range and confidence at face resolution (empty if the face
/// fell back to the reference).
struct FaceResult {
    inv_range: Vec<f32>,
    confidence: Vec<f32>,
    fit: FaceFit,
}

/// A reference pixel: model disparity d, reference inverse z y, weight w.
#[derive(Clone, Copy, Debug)]
struct Sample {
    d: f64,
    y: f64,
    w: f64,
}

/// Bilinear sample of a row-major (w×h) map at continuous pixel coordinates (clamped).
fn bilinear(map: &[f32], w: usize, h: usize, p: DVec2) -> f32 {
    let x = (p.x - 0.5).clamp(0.0, (w - 1) as f64);
    let y = (p.y - 0.5).clamp(0.0, (h - 1) as f64);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
    let a = map[y0 * w + x0] * (1.0 - fx) + map[y0 * w + x1] * fx;
    let b = map[y1 * w + x0] * (1.0 - fx) + map[y1 * w + x1] * fx;
    a * (1.0 - fy) + b * fy
}

/// Weighted LS of s·d + t ≈ y on the relative residual (s·d + t)/y − 1, i.e. weights
/// w/y²; `None` when singular.
fn weighted_ls(samples: &[Sample], weights: &[f64]) -> Option<(f64, f64)> {
    let (mut sw, mut sd, mut sy, mut sdd, mut sdy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for (s, &w) in samples.iter().zip(weights) {
        let w = w / (s.y * s.y);
        sw += w;
        sd += w * s.d;
        sy += w * s.y;
        sdd += w * s.d * s.d;
        sdy += w * s.d * s.y;
    }
    if sw <= 0.0 {
        return None;
    }
    let (md, my) = (sd / sw, sy / sw);
    let var = sdd / sw - md * md;
    if var.is_nan() || var <= 1e-12 * (md * md).max(1e-12) {
        return None;
    }
    let s = (sdy / sw - md * my) / var;
    Some((s, my - s * md))
}

/// Weighted median of (value, weight) pairs.
fn weighted_median(mut v: Vec<(f64, f64)>) -> f64 {
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
    let total: f64 = v.iter().map(|x| x.1).sum();
    let mut acc = 0.0;
    for (x, w) in &v {
        acc += w;
        if acc >= 0.5 * total {
            return *x;
        }
    }
    v.last().map_or(f64::NAN, |x| x.0)
}

/// Robust s, t with s·d + t ≈ y: returns (s, t, σ, inlier fraction).
///
/// Start: sort by d, split into 8 equal-count bins, take each bin's median d and weighted
/// median y (robust to < 50 % outliers per bin), fit a line through the bin medians.
/// Then IRLS with Tukey's biweight on the relative residual.
fn robust_affine_fit(
    samples: &[Sample],
    need: usize,
    iterations: usize,
) -> Result<(f64, f64, f64, f64), DegenerateFit> {
    let samples: Vec<Sample> = samples
        .iter()
        .copied()
        .filter(|s| s.d.is_finite() && s.y.is_finite() && s.y > 0.0 && s.w > 0.0)
        .collect();
    if samples.len() < need {
        return Err(DegenerateFit::TooFewReference {
            have: samples.len(),
            need,
        });
    }
    let mut order: Vec<usize> = (0..samples.len()).collect();
    order.sort_by(|&a, &b| samples[a].d.total_cmp(&samples[b].d));
    // Contrast: the interquartile range of d must exceed float32 noise (a face seeing one
    // fronto-parallel plane, e.g. flat road below a level camera, has constant d and no
    // identifiable scale; a few mixed pixels at its edges must not make it fit).
    let (q1, q3) = (
        samples[order[order.len() / 4]].d,
        samples[order[(3 * order.len()) / 4]].d,
    );
    if q3 - q1 <= 1e-6 * q1.abs().max(q3.abs()).max(1e-12) {
        return Err(DegenerateFit::NoContrast);
    }
    const BINS: usize = 8;
    let mut bin_pts = Vec::with_capacity(BINS);
    for b in 0..BINS {
        let idx = &order[b * order.len() / BINS..(b + 1) * order.len() / BINS];
        if idx.is_empty() {
            continue;
        }
        let d = samples[idx[idx.len() / 2]].d;
        let y = weighted_median(idx.iter().map(|&i| (samples[i].y, samples[i].w)).collect());
        let w: f64 = idx.iter().map(|&i| samples[i].w).sum();
        bin_pts.push(Sample { d, y, w });
    }
    let bin_w: Vec<f64> = bin_pts.iter().map(|s| s.w).collect();
    let (mut s, mut t) = match weighted_ls(&bin_pts, &bin_w) {
        Some(st) => st,
        None => weighted_ls(&samples, &samples.iter().map(|s| s.w).collect::<Vec<_>>())
            .ok_or(DegenerateFit::NoContrast)?,
    };
    let mut weights = vec![0.0; samples.len()];
    let mut sigma = f64::NAN;
    let mut cut = f64::INFINITY;
    for _ in 0..=iterations {
        let res: Vec<f64> = samples.iter().map(|p| (s * p.d + t) / p.y - 1.0).collect();
        let mad = weighted_median(
            res.iter()
                .zip(&samples)
                .map(|(e, p)| (e.abs(), p.w))
                .collect(),
        );
        // Floor: 0.2 % relative error is below any depth model's accuracy.
        sigma = (1.4826 * mad).max(2e-3);
        cut = 4.685 * sigma;
        for ((w, e), p) in weights.iter_mut().zip(&res).zip(&samples) {
            let u = e / cut;
            *w = if u.abs() < 1.0 {
                p.w * (1.0 - u * u).powi(2)
            } else {
                0.0
            };
        }
        match weighted_ls(&samples, &weights) {
            Some((s2, t2)) => {
                let done = (s2 - s).abs() <= 1e-9 * s.abs() && (t2 - t).abs() <= 1e-9 * t.abs();
                s = s2;
                t = t2;
                if done {
                    break;
                }
            }
            None => return Err(DegenerateFit::NoContrast),
        }
    }
    if !(s.is_finite() && t.is_finite() && sigma.is_finite()) {
        return Err(DegenerateFit::NonFinite);
    }
    if s <= 0.0 {
        return Err(DegenerateFit::NonPositiveScale { scale: s });
    }
    let (mut w_in, mut w_all) = (0.0, 0.0);
    for p in &samples {
        let e = (s * p.d + t) / p.y - 1.0;
        w_all += p.w;
        if e.abs() < cut {
            w_in += p.w;
        }
    }
    Ok((s, t, sigma, w_in / w_all.max(f64::MIN_POSITIVE)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(n: usize, s: f64, t: f64) -> Vec<Sample> {
        (0..n)
            .map(|i| {
                let d = 0.1 + i as f64 / n as f64;
                Sample {
                    d,
                    y: s * d + t,
                    w: 1.0,
                }
            })
            .collect()
    }

    #[test]
    fn robust_fit_recovers_line_with_outliers() {
        let mut pts = line(400, 0.5, 0.02);
        // 30 % gross outliers (×3 and ×0.2 of the true inverse depth).
        for (i, p) in pts.iter_mut().enumerate() {
            if i % 10 < 3 {
                p.y *= if i % 2 == 0 { 3.0 } else { 0.2 };
            }
        }
        let (s, t, sigma, inl) = robust_affine_fit(&pts, 10, 10).unwrap();
        assert!((s - 0.5).abs() < 1e-6 && (t - 0.02).abs() < 1e-6, "{s} {t}");
        assert!(sigma <= 2.1e-3, "{sigma}");
        assert!((inl - 0.7).abs() < 0.01, "{inl}");
    }

    #[test]
    fn degenerate_fits_are_typed() {
        assert_eq!(
            robust_affine_fit(&line(5, 1.0, 0.1), 10, 5),
            Err(DegenerateFit::TooFewReference { have: 5, need: 10 })
        );
        let flat: Vec<Sample> = (0..50)
            .map(|i| Sample {
                d: 0.3,
                y: 0.1 + i as f64 * 1e-3,
                w: 1.0,
            })
            .collect();
        assert_eq!(
            robust_affine_fit(&flat, 10, 5),
            Err(DegenerateFit::NoContrast)
        );
        // Constant d with a few mixed edge pixels is still no contrast.
        let mut edges = flat.clone();
        for p in edges.iter_mut().take(5) {
            p.d = 0.9;
        }
        assert_eq!(
            robust_affine_fit(&edges, 10, 5),
            Err(DegenerateFit::NoContrast)
        );
        let reversed = line(100, -0.5, 1.0);
        assert!(matches!(
            robust_affine_fit(&reversed, 10, 5),
            Err(DegenerateFit::NonPositiveScale { .. })
        ));
    }

    #[test]
    fn params_validate_and_round() {
        let p = MonoParams {
            input_size: 500,
            ..Default::default()
        };
        assert_eq!(p.rounded_input_size(), 504);
        assert_eq!(MonoParams::default().rounded_input_size(), 518);
        for bad in [
            MonoParams {
                face_fov_deg: 60.0,
                ..Default::default()
            },
            MonoParams {
                std: [0.0, 1.0, 1.0],
                ..Default::default()
            },
            MonoParams {
                input_size: 3,
                ..Default::default()
            },
        ] {
            assert!(matches!(bad.validate(), Err(MonoError::Params(_))));
        }
        assert!(matches!(
            OnnxMonoDepth::load(Path::new("/nonexistent/model.onnx"), MonoParams::default()),
            Err(DepthError::Mono(e)) if matches!(*e, MonoError::Load { .. })
        ));
    }
}

//! Owns the contract of a training step whose model and optimiser live on the backend's
//! device (`ResidentStep`), so one engine loop drives both the CPU reference and a GPU.
//!
//! The CPU reference keeps everything on the host: it takes the defaults (no resident
//! step), and the engine zeroes the host gradients, lets `backward` accumulate into them
//! and runs `Adam::step`. A device backend (the wgpu one) instead:
//! 1. `begin_step` — uploads the model's parameters, Adam moments and densification
//!    statistics only when it does not hold them already (first step, or after
//!    `release`), and zeroes its device gradient accumulator. Until the step ends,
//!    `forward` renders the device's copy (the host model passed in supplies only
//!    shapes, it may be stale) and `backward` accumulates into the device accumulator,
//!    leaving the host `Gradients` untouched;
//! 2. `view_step` — one batch view: render, loss against the view's target, backward,
//!    densification statistics. On the device the loss runs there too (targets are
//!    cached on the device by identity), so neither the render nor its pixel gradients
//!    cross; its value is summed on the device and returned by `finish_step`;
//! 3. `finish_step` — one Adam update of every group on the device, with the host
//!    `Adam`'s rates and step counts (which it advances); the host copies of the
//!    parameters, moments and statistics are now stale;
//! 4. `pull` — copies parameters, moments and statistics back to the host, only when
//!    they are stale: the engine calls it before anything reads or edits the host model
//!    (densification, window pruning, new Gaussians, snapshots, checkpoints);
//! 5. `release` — forgets the device copy after the host edited the model or the
//!    optimiser (so the next `begin_step` uploads them again).

use super::adam::Adam;
use super::densify::{DensifyError, DensifyStats};
use super::loss::{view_loss, LossError};
use super::seam::{inter_loss, SeamError};
use crate::geometry::PinholeCamera;
use crate::img::ImageF32;
use crate::splat::{
    Backend, CpuBackend, Gaussians, Gradients, PixelGrads, RenderOptions, SplatError,
};
use std::sync::Arc;

/// What supervises one training view: its target image and optional per-pixel weights
/// (shared with the pool, so a device can cache them by identity), and its scalar loss
/// weight β. The loss is `train::loss::view_loss`.
#[derive(Clone, Copy, Debug)]
pub struct ViewTarget<'a> {
    pub image: &'a Arc<ImageF32>,
    pub weight_map: Option<&'a Arc<ImageF32>>,
    pub view_weight: f32,
    /// SSIM weight λ.
    pub lambda: f64,
    /// Whether the view's gradient norms count towards the densification statistics.
    pub densify: bool,
}

/// Errors of one view step.
#[derive(Debug, thiserror::Error)]
pub enum ViewStepError {
    #[error(transparent)]
    Splat(#[from] SplatError),
    #[error(transparent)]
    Loss(#[from] LossError),
    #[error(transparent)]
    Densify(#[from] DensifyError),
    #[error(transparent)]
    Seam(#[from] SeamError),
}

/// The losses a resident step left on the device (`finish_step`): the batch views' sum
/// (each already divided by the batch) and the inter-location term.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DeviceLosses {
    pub views: f64,
    pub inter: f64,
}

/// The host inter-location step (`train::seam::inter_loss` of the renders at `c1` and
/// `c2`, weight `weight`): both rendered and read back, the loss's gradients backward
/// into `grads`, c2's first, then c1's — from c1's forward set aside
/// (`Backend::swap_saved_forward`), or rendered again where the backend keeps one
/// forward only (same gradients either way). Returns the value.
#[allow(clippy::too_many_arguments)]
pub fn host_inter_step<B: Backend<f32> + ?Sized>(
    backend: &mut B,
    model: &Gaussians,
    grads: &mut Gradients,
    c1: &PinholeCamera,
    c2: &PinholeCamera,
    t: f64,
    opts: &RenderOptions<f32>,
    weight: f64,
) -> Result<f64, ViewStepError> {
    let i1 = backend.forward(model, c1, t, opts)?.color_image();
    let kept = backend.swap_saved_forward();
    let i2 = backend.forward(model, c2, t, opts)?.color_image();
    let il = inter_loss(&i1, &i2, weight)?;
    backend.backward(model, &PixelGrads::color_only(&il.grad2), grads)?;
    if kept {
        backend.swap_saved_forward();
    } else {
        backend.forward(model, c1, t, opts)?;
    }
    backend.backward(model, &PixelGrads::color_only(&il.grad1), grads)?;
    Ok(il.value)
}

/// The host view step (what the CPU reference runs, and a device backend outside a
/// resident step): forward, `view_loss`, backward of the loss scaled by 1/`batch` into
/// `grads`, the view's gradient norms (unscaled) into `stats`. Returns the view's loss
/// divided by `batch`.
#[allow(clippy::too_many_arguments)]
pub fn host_view_step<B: Backend<f32> + ?Sized>(
    backend: &mut B,
    model: &Gaussians,
    grads: &mut Gradients,
    stats: &mut DensifyStats,
    camera: &PinholeCamera,
    t: f64,
    opts: &RenderOptions<f32>,
    target: &ViewTarget,
    batch: usize,
) -> Result<f64, ViewStepError> {
    let b = batch.max(1);
    let inv_b = 1.0 / b as f32;
    let out = backend.forward(model, camera, t, opts)?;
    let render = out.color_image();
    let radii = out.radii.clone();
    let l = view_loss(
        &render,
        target.image,
        target.weight_map.map(|m| &**m),
        target.view_weight,
        target.lambda,
    )?;
    let up: Vec<f32> = l.grad.data.iter().map(|g| g * inv_b).collect();
    let vs = backend.backward(model, &PixelGrads::color_only(&up), grads)?;
    if target.densify {
        let norms: Vec<f32> = vs.mean2d_grad_norm.iter().map(|g| g * b as f32).collect();
        stats.add_view_norms(
            &norms,
            &radii,
            camera.intrinsics.width,
            camera.intrinsics.height,
        )?;
    }
    Ok(l.value / b as f64)
}

/// A backend that can keep one model and its Adam state resident on its device.
/// Every method has the host default, which is what the CPU reference uses.
pub trait ResidentStep: Backend<f32> {
    /// Starts a step. `true`: the step is resident (see the module docs) and must end with
    /// `finish_step`; `false`: the caller runs the host step.
    fn begin_step(
        &mut self,
        _model: &Gaussians,
        _adam: &Adam,
        _stats: &DensifyStats,
    ) -> Result<bool, SplatError> {
        Ok(false)
    }

    /// One batch view of a step (see the module docs): `Some(loss / batch)` when the
    /// loss was evaluated on the host, `None` when the device keeps it for
    /// `finish_step`. Outside a resident step this is `host_view_step`.
    #[allow(clippy::too_many_arguments)]
    fn view_step(
        &mut self,
        model: &Gaussians,
        grads: &mut Gradients,
        stats: &mut DensifyStats,
        camera: &PinholeCamera,
        t: f64,
        opts: &RenderOptions<f32>,
        target: &ViewTarget,
        batch: usize,
    ) -> Result<Option<f64>, ViewStepError> {
        host_view_step(self, model, grads, stats, camera, t, opts, target, batch).map(Some)
    }

    /// The inter-location term of a step (`host_inter_step`): `Some(value)` when it ran
    /// on the host, `None` when the device keeps the value for `finish_step` (inside a
    /// resident step on a device backend: renders and gradients stay there).
    #[allow(clippy::too_many_arguments)]
    fn inter_step(
        &mut self,
        model: &Gaussians,
        grads: &mut Gradients,
        c1: &PinholeCamera,
        c2: &PinholeCamera,
        t: f64,
        opts: &RenderOptions<f32>,
        weight: f64,
    ) -> Result<Option<f64>, ViewStepError> {
        host_inter_step(self, model, grads, c1, c2, t, opts, weight).map(Some)
    }

    /// Ends a resident step with one Adam update on the device; returns the losses its
    /// `view_step`s and `inter_step`s left on the device (zero when there were none).
    fn finish_step(
        &mut self,
        _model: &Gaussians,
        _adam: &mut Adam,
    ) -> Result<DeviceLosses, SplatError> {
        Err(SplatError::Backend(
            "finish_step without a resident step (this backend steps on the host)".into(),
        ))
    }

    /// Abandons an open resident step after an error (its accumulated gradients are
    /// dropped; parameters and moments stay as the last finished step left them).
    fn abort_step(&mut self) {}

    /// Makes the host model, Adam moments and statistics current (no-op when they are).
    fn pull(
        &mut self,
        _model: &mut Gaussians,
        _adam: &mut Adam,
        _stats: &mut DensifyStats,
    ) -> Result<(), SplatError> {
        Ok(())
    }

    /// Forgets the device copy (after a `pull`, when the host is about to change the
    /// model or the optimiser).
    fn release(&mut self) {}
}

impl ResidentStep for CpuBackend<f32> {}

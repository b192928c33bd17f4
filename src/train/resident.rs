//! Owns the contract of a training step whose model and optimiser live on the backend's
//! device (`ResidentStep`), so one engine loop drives both the CPU reference and a GPU.
//!
//! The CPU reference keeps everything on the host: it takes the defaults (no resident
//! step), and the engine zeroes the host gradients, lets `backward` accumulate into them
//! and runs `Adam::step`. A device backend (the wgpu one) instead:
//! 1. `begin_step` — uploads the model's parameters and Adam moments only when it does
//!    not hold them already (first step, or after `release`), and zeroes its device
//!    gradient accumulator. Until the step ends, `forward` renders the device's copy
//!    (the host model passed in supplies only shapes, it may be stale) and `backward`
//!    accumulates into the device accumulator, leaving the host `Gradients` untouched;
//! 2. `finish_step` — one Adam update of every group on the device, with the host
//!    `Adam`'s rates and step counts (which it advances); the host copies of the
//!    parameters and moments are now stale;
//! 3. `pull` — copies parameters and moments back to the host, only when they are stale:
//!    the engine calls it before anything reads or edits the host model (densification,
//!    window pruning, new Gaussians, snapshots, checkpoints);
//! 4. `release` — forgets the device copy after the host edited the model or the
//!    optimiser (so the next `begin_step` uploads them again).

use super::adam::Adam;
use crate::splat::{CpuBackend, Gaussians, SplatError};

/// A backend that can keep one model and its Adam state resident on its device.
/// Every method has the host default, which is what the CPU reference uses.
pub trait ResidentStep {
    /// Starts a step. `true`: the step is resident (see the module docs) and must end with
    /// `finish_step`; `false`: the caller runs the host step.
    fn begin_step(&mut self, _model: &Gaussians, _adam: &Adam) -> Result<bool, SplatError> {
        Ok(false)
    }

    /// Ends a resident step with one Adam update on the device.
    fn finish_step(&mut self, _model: &Gaussians, _adam: &mut Adam) -> Result<(), SplatError> {
        Err(SplatError::Backend(
            "finish_step without a resident step (this backend steps on the host)".into(),
        ))
    }

    /// Abandons an open resident step after an error (its accumulated gradients are
    /// dropped; parameters and moments stay as the last finished step left them).
    fn abort_step(&mut self) {}

    /// Makes the host model and Adam moments current (no-op when they are).
    fn pull(&mut self, _model: &mut Gaussians, _adam: &mut Adam) -> Result<(), SplatError> {
        Ok(())
    }

    /// Forgets the device copy (after a `pull`, when the host is about to change the
    /// model or the optimiser).
    fn release(&mut self) {}
}

impl ResidentStep for CpuBackend<f32> {}

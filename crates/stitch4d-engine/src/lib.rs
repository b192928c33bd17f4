//! The model layer of stitch4d: the SpacetimeGS Gaussian set and its CPU reference
//! rasterizer with analytic gradients ([`splat`]), the WGSL compute backend on wgpu that
//! is tested against it ([`gpu`]), the optimiser — losses, Adam, densification,
//! initialisation, checkpoints, PLY ([`train`]) — and the one reconstruction engine every
//! training loop and node drives ([`recon`]). Stands on `stitch4d-core` only; knows
//! nothing of cameras, bags, ROS or the Stitch4D method. See ARCHITECTURE.md, "Crates".
//!
//! Known wrong-way edge inside this crate: `gpu` (the renderer) imports `train::adam`,
//! `train::densify` and `train::resident` for the GPU-resident training step; the split
//! of renderer and optimiser into crates of their own waits on moving that step to `train`.
#![cfg_attr(test, allow(clippy::unwrap_used))]

// the core modules under their usual paths (`crate::geometry`, ...), as in every crate
pub(crate) use stitch4d_core::{geometry, img, metrics, util};

pub mod gpu;
pub mod recon;
pub mod splat;
pub mod train;

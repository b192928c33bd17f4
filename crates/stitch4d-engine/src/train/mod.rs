//! Owns the optimisation building blocks the engine (`recon`) is made of: losses, Adam,
//! densification, initial points, seam terms, checkpoints, export.
//!
//! - [`loss`]: per-view (1−λ)·L1 + λ·(1−SSIM) with confidence map and view weight.
//! - [`adam`]: Adam with SpacetimeGS learning rates per parameter group.
//! - [`densify`]: clone / split / prune / opacity reset, Adam kept row-aligned.
//! - [`init`]: initial Gaussians from depth-unprojected points over time.
//! - [`checkpoint`]: atomic safetensors checkpoints (model + optimiser + config).
//! - [`ply`]: 3DGS-layout PLY export (4D parameters, or baked at one time).
//! - [`seam`]: Stitch4D seam-aware view weight β(δ) and inter-location loss L_inter.
//! - [`resident`]: the contract of a step whose model and optimiser stay on a device.

pub mod adam;
pub mod checkpoint;
pub mod densify;
pub mod init;
pub mod loss;
pub mod ply;
pub mod resident;
pub mod seam;

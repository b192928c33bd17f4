//! Owns optimisation: losses, Adam, densification, checkpoints, export, the trainer loop.
//!
//! - [`loss`]: per-view (1−λ)·L1 + λ·(1−SSIM) with confidence map and view weight.
//! - [`adam`]: Adam with SpacetimeGS learning rates per parameter group.
//! - [`densify`]: clone / split / prune / opacity reset, Adam kept row-aligned.
//! - [`fit_scene`]: fit real views of bag locations, learning curve, seen-view evaluation.
//! - [`init`]: initial Gaussians from depth-unprojected points over time.
//! - [`checkpoint`]: atomic safetensors checkpoints (model + optimiser + config).
//! - [`ply`]: 3DGS-layout PLY export (4D parameters, or baked at one time).
//! - [`seam`]: Stitch4D seam-aware view weight β(δ) and inter-location loss L_inter.
//! - [`trainer`]: the loop over `TrainView`s (real and synthesized views).

pub mod adam;
pub mod checkpoint;
pub mod densify;
pub mod fit_scene;
pub mod init;
pub mod loss;
pub mod ply;
pub mod seam;
pub mod trainer;

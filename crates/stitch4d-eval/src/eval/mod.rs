//! Owns the U-S4D evaluation protocol, LPIPS, the fitting benchmark and reports (PSNR and
//! SSIM are `crate::metrics`, below `train`, whose loss needs the SSIM gradient).
//!
//! - [`fit`]: fitting the real views of bag locations with the engine, learning curve and
//!   seen / held-out metrics (`stitch4d train`, `bench-learn`).
//! - [`online`]: a bag replayed into the engine at a frame rate, scored at clock
//!   checkpoints (anytime curves; `stitch4d eval --online`).
//! - [`live`]: a running reconstruction node scored from outside over its render
//!   requests at clock checkpoints (the demo's client, `stitch4d live-eval`).
//! - [`regions`]: metrics restricted to the ground-truth dynamic pixels of a view.
//! - [`lpips`]: LPIPS v0.1 AlexNet loaded from a safetensors weights file whose path the
//!   caller supplies (see that module for how to obtain the file).

pub mod fit;
pub mod live;
pub mod lpips;
pub mod online;
pub mod protocol;
pub mod regions;
pub mod report;

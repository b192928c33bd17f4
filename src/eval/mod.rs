//! Owns image metrics (PSNR, SSIM, LPIPS) and the U-S4D evaluation protocol and reports.
//!
//! - [`metrics`]: PSNR and SSIM exactly as 3D Gaussian Splatting defines them, plus the
//!   analytic SSIM gradient used by `train::loss`.
//! - [`lpips`]: LPIPS v0.1 AlexNet loaded from a safetensors weights file whose path the
//!   caller supplies (see that module for how to obtain the file).

pub mod lpips;
pub mod metrics;

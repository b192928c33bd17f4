//! Owns image metrics (PSNR, SSIM, LPIPS) and the U-S4D evaluation protocol and reports.

pub mod lpips;
pub mod metrics;

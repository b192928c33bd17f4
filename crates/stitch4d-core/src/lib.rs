//! The lowest layer of stitch4d: what every other crate stands on and that stands on
//! nothing of ours — images ([`img`]), camera geometry and poses ([`geometry`]), the
//! image metrics PSNR and SSIM ([`metrics`]; LPIPS lives with evaluation, it needs
//! weights), PNG plots ([`plot`]), the stated input limits ([`limits`]) and small
//! utilities ([`util`]). See ARCHITECTURE.md, "Crates".
#![cfg_attr(test, allow(clippy::unwrap_used))]

pub mod geometry;
pub mod img;
pub mod limits;
pub mod metrics;
pub mod plot;
pub mod util;

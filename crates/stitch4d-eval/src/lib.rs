//! The evaluation layer of stitch4d ([`eval`]): LPIPS v0.1 AlexNet, the U-S4D protocol
//! (each method × full / temporal setting × trajectory / seen views; PSNR, SSIM, LPIPS;
//! dynamic regions; per camera-to-camera segment), online (anytime) and live evaluation,
//! the fitting benchmark behind `train`, and the reports. The only layer that reads
//! ground truth (`bag::ground_truth`) besides the generator. Stands on every layer below
//! the nodes. See ARCHITECTURE.md, "Crates".
#![cfg_attr(test, allow(clippy::unwrap_used))]

// the lower modules under their usual paths (`crate::geometry`, `crate::method`, ...)
pub(crate) use stitch4d_bag::bag;
pub(crate) use stitch4d_core::{geometry, img, limits, metrics, plot, util};
pub(crate) use stitch4d_engine::{gpu, recon, splat, train};
pub(crate) use stitch4d_method::method;
pub(crate) use stitch4d_msgs::msgs;
pub(crate) use stitch4d_pipeline::{bridge, depth, ingest};

pub mod eval;

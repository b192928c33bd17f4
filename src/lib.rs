//! stitch4d: sparse multi-location 4D reconstruction from far-apart 360° cameras.
//!
//! Data flows one way: camera streams → ingest (decode, validate, sync, views, depth, masks)
//! → bridge (synthesized panoramas between neighbouring cameras) → reconstruction (one shared
//! set of time-varying Gaussians) → render responses. See ARCHITECTURE.md.
#![cfg_attr(test, allow(clippy::unwrap_used))]

// The lower layers, split into crates of their own (ARCHITECTURE.md, "Crates"), under the
// paths they always had here (`stitch4d::geometry`, `crate::msgs`, ...).
pub use stitch4d_bag::bag;
pub use stitch4d_core::{geometry, img, limits, metrics, plot, util};
pub use stitch4d_engine::{gpu, recon, splat, train};
pub use stitch4d_eval::eval;
pub use stitch4d_method::{method, training_reader};
pub use stitch4d_msgs::{msgs, tf};
pub use stitch4d_pipeline::{bridge, depth, ingest, sync};
pub use stitch4d_scene::{generate, scene};

pub mod bridge_bench;
pub mod cli;
pub mod fuzz;
#[cfg(test)]
mod generate_tests;
pub mod launch;
pub mod nodes;
pub mod recording;
pub mod ros;
pub mod settings;
pub mod web;

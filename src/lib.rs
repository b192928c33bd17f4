//! stitch4d: sparse multi-location 4D reconstruction from far-apart 360° cameras.
//!
//! Data flows one way: camera streams → ingest (decode, validate, sync, views, depth, masks)
//! → bridge (synthesized panoramas between neighbouring cameras) → reconstruction (one shared
//! set of time-varying Gaussians) → render responses. See README.md, "Architecture".
#![cfg_attr(test, allow(clippy::unwrap_used))]

pub mod bag;
pub mod bridge;
pub mod cli;
pub mod depth;
pub mod eval;
pub mod fuzz;
pub mod geometry;
pub mod gpu;
pub mod img;
pub mod ingest;
pub mod launch;
pub mod limits;
pub mod method;
pub mod metrics;
pub mod msgs;
pub mod nodes;
pub mod plot;
pub mod recon;
pub mod recording;
pub mod ros;
pub mod scene;
pub mod splat;
pub mod sync;
pub mod synth;
pub mod tf;
pub mod train;
pub mod util;

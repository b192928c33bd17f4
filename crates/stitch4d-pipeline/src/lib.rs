//! The camera pipeline of stitch4d, from a decoded frame to what the model trains on:
//! frame checks and causal dynamic masks ([`ingest`]), ApproximateTime sync of the
//! cameras into frame sets ([`sync`]), depth — spherical sweep stereo, a monocular ONNX
//! provider, static backgrounds ([`depth`]) — and MVBM bridge views between distant
//! cameras ([`bridge`]). Stands on `stitch4d-core`; knows nothing of bags, ROS or the
//! engine. See ARCHITECTURE.md, "Crates".
#![cfg_attr(test, allow(clippy::unwrap_used))]

// the core modules under their usual paths (`crate::geometry`, ...), as in every crate
pub(crate) use stitch4d_core::{geometry, img, limits};
// for tests only: the seeded generator of test data, and the scene generator (a
// dev-dependency)
#[cfg(test)]
pub(crate) use stitch4d_core::util;
#[cfg(test)]
pub(crate) use stitch4d_scene::scene;

pub mod bridge;
pub mod depth;
pub mod ingest;
pub mod sync;

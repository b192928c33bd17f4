//! Owns the logic of the ROS 2 nodes, independent of transport: the same code runs behind
//! ros2-client topics (`ros`), behind channels in the offline commands, and in tests.
//!
//! | module | node logic |
//! |---|---|
//! | [`render`] | validating, queueing and rendering `RenderRequest`s from engine snapshots |
//! | [`recon`] | the reconstruction node's training side: frames in, engine steps, snapshots out |
//!
//! Synchronisation of camera streams is [`crate::sync`]; the reconstruction loop is
//! [`crate::recon::Engine`].

pub mod recon;
pub mod render;
#[cfg(test)]
mod render_tests;

pub use render::{parse_request, RenderCounts, RenderLimits, RenderServer, RenderView};

//! Owns the logic of the ROS 2 nodes, independent of transport: the same code runs behind
//! ros2-client topics (`ros`), behind channels in the offline commands, and in tests.
//!
//! | module | node logic |
//! |---|---|
//! | [`ingest`] | one camera's frames: decoding, validation, order, causal dynamic masks |
//! | [`bridge`] | camera frames → synchronised frame sets → depth and bridge panoramas (MVBM) |
//! | [`cloud`] | the model's Gaussians at the newest time as a `sensor_msgs/PointCloud2` |
//! | [`static_scene`] | the rig's static scene (backgrounds, their depth, bridge warps) computed once and refreshed |
//! | [`latest`] | the newest-wins hand-over between a producer and a busy stage |
//! | [`latency`] | each set's latency from ingest's receipt to its first step and first render |
//! | [`frame_msgs`] | node frames ↔ `stitch4d/msg/CameraFrame`, `FrameSet`, `BridgeView` |
//! | [`recon`] | the reconstruction node's training side: prepared sets in, engine steps, snapshots out |
//! | [`render`] | validating, queueing and rendering `RenderRequest`s from engine snapshots |
//! | [`runtime`] | the one event loop of every node process: inputs, ticks, outputs, stop |
//! | [`viewer`] | the browser viewer's pages: their messages checked, their renders paced and routed |
//!
//! Synchronisation of camera streams is [`crate::sync`]; the reconstruction loop is
//! [`crate::recon::Engine`].

pub mod bridge;
#[cfg(test)]
mod chain_tests;
pub mod cloud;
pub mod frame_msgs;
pub mod ingest;
pub mod latency;
pub mod latest;
pub mod recon;
pub mod render;
#[cfg(test)]
mod render_tests;
pub mod runtime;
pub mod static_scene;
pub mod synth_msgs;
pub mod viewer;

pub use render::{
    fixed_time_map, parse_request, RenderCounts, RenderLimits, RenderServer, RenderView,
    TimeMapCell,
};
